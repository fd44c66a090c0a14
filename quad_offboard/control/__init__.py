"""Controllers: the LDS-MRAC of eq. 28-46 (presets ``paper``, ``recommended``, ``fixed``) and a PX4-style
PID cascade (``pid``), all behind the :class:`~quad_offboard.control.base.Controller` interface.

``build_controller(preset, estimated, ...)`` (from :mod:`quad_offboard.control.factory`) is exported
lazily, so that modules the factory itself imports (trajectories) can import ``control.base``.
"""

from quad_offboard.control.base import Controller, ControlOutput, ReferenceSample

__all__ = ["ControlOutput", "Controller", "ReferenceSample", "build_controller"]


def __getattr__(name: str):
    if name == "build_controller":
        from quad_offboard.control.factory import build_controller

        return build_controller
    raise AttributeError(f"module 'quad_offboard.control' has no attribute {name!r}")
