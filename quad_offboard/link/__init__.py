"""The companion app's MAVLink link: transports, connection (+ .tlog), autopilot session, telemetry.

See docs/link-api.md. The names below are resolved on first use (PEP 562), so that the SITL, which uses
only :mod:`quad_offboard.link.signing`, does not load the app's connection and session.
"""

from __future__ import annotations

from quad_offboard.lazy import lazy_exports

_EXPORTS = {
    "MavlinkConnection": "quad_offboard.link.connection",
    **dict.fromkeys(("LinkStats", "SourceStats", "Subscription"), "quad_offboard.link.stats"),
    **dict.fromkeys(("AutopilotInfo", "AutopilotSession", "CommandTimeout", "HeartbeatState", "LatencyStats",
                     "autopilot_flavour"), "quad_offboard.link.session"),
    "TelemetryState": "quad_offboard.link.telemetry",
    **dict.fromkeys(("SourceAge", "TelemetrySample", "quaternion_to_euler"), "quad_offboard.link.samples"),
    "TlogWriter": "quad_offboard.link.tlog",
    **dict.fromkeys(("LinkError", "LinkUrl", "LinkUrlError", "parse_url"), "quad_offboard.link.url"),
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
