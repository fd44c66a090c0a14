"""Fly your own mission from Python on the adaptive loop of ``quad-offboard fly`` (docs/api.md).

>>> from quad_offboard.api import connect, run
>>> async def main():                                          # doctest: +SKIP
...     async with connect("udpin://127.0.0.1:14540") as vehicle:
...         await vehicle.takeoff(2.5)
...         await vehicle.goto(1.0, 0.0, -2.5, yaw_deg=90)
...         await vehicle.land()
>>> run(main())                                                # doctest: +SKIP
"""

from quad_offboard.api.connection import connect, fly_request, run
from quad_offboard.api.errors import (
    CommandRefused,
    ConnectionFailed,
    FailsafeError,
    Interrupted,
    TakenOver,
    TargetRefused,
    VehicleError,
)
from quad_offboard.api.trajectory import CallableTrajectory
from quad_offboard.api.vehicle import ControllerState, Vehicle, VehicleState
from quad_offboard.trajectories import (
    CircleReference,
    Figure8Reference,
    WaypointsReference,
)
from quad_offboard.trajectories.targets import TargetGenerator, TargetLimits

__all__ = [
    "CallableTrajectory", "CircleReference", "CommandRefused", "ConnectionFailed", "ControllerState",
    "FailsafeError", "Figure8Reference", "Interrupted", "TakenOver", "TargetGenerator", "TargetLimits",
    "TargetRefused", "Vehicle", "VehicleError", "VehicleState", "WaypointsReference", "connect", "fly_request", "run",
]
