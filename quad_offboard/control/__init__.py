"""Controllers: the LDS-MRAC of eq. 28-46 (presets ``paper``, ``recommended``, ``fixed``) and a PX4-style
PID cascade (``pid``), all behind the :class:`~quad_offboard.control.base.Controller` interface."""

from quad_offboard.control.base import ControlOutput, Controller, ReferenceSample

__all__ = ["ControlOutput", "Controller", "ReferenceSample"]
