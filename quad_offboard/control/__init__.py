"""Controllers: the LDS-MRAC of eq. 28-46 (presets ``paper``, ``recommended``, ``fixed``) and a PX4-style
PID cascade (``pid``), all behind the :class:`~quad_offboard.control.base.Controller` interface.

The names below are resolved on first use (PEP 562): importing the PX4-like library
:mod:`quad_offboard.control.px4`, which the SITL flies with, then does not load the design and the
adaptive law, and the modules ``build_controller`` itself needs can import ``control.base``.
"""

from __future__ import annotations

from quad_offboard.lazy import lazy_exports

_EXPORTS = {
    "Controller": "quad_offboard.control.base",
    "ControlOutput": "quad_offboard.control.base",
    "ReferenceSample": "quad_offboard.trajectories.base",
    "build_controller": "quad_offboard.control.factory",
}

__all__ = ["ControlOutput", "Controller", "ReferenceSample", "build_controller"]


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
