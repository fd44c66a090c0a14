"""What the API raises. Every error carries the message ``fly`` would print and the exit code it would
exit with, so a script can log it, and by the time it is raised the vehicle has been handed back
(holding or landing, confirmed in the heartbeat) or was never flown."""

from __future__ import annotations


class VehicleError(RuntimeError):
    """A flight could not go on; ``code`` is the ``fly`` exit code of the same outcome."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code
        #: the flight's :class:`~quad_offboard.service.result.FlightResult` when the flight ran (metrics,
        #: timing, the hand-back), else None
        self.result = None


class ConnectionFailed(VehicleError):
    """No autopilot on the link (no heartbeat, no state estimate), or the link was lost."""


class CommandRefused(VehicleError):
    """The autopilot refused (or never confirmed) a mode change, arming or the take-off."""


class FailsafeError(VehicleError):
    """The safety supervisor stopped the flight (telemetry timeout, geofence, tilt, non-finite value);
    the vehicle was handed back in the configured hold or land."""


class TakenOver(VehicleError):
    """The autopilot left the offboard mode or disarmed (RC switch, ground station, its own failsafe):
    nothing was commanded since and the app did not re-engage."""


class Interrupted(VehicleError):
    """SIGINT / SIGTERM / SIGHUP or a dashboard key stopped the flight; landing (or hold) was commanded."""


class TargetRefused(VehicleError, ValueError):
    """A target that is not finite or lies outside the geofence / altitude window; nothing changed."""

    def __init__(self, message: str) -> None:
        super().__init__(message, 2)
