"""The companion app's MAVLink link: transports, connection (+ .tlog), autopilot session, telemetry.

See docs/link-api.md.
"""

from quad_offboard.link.connection import LinkStats, MavlinkConnection, SourceStats, Subscription
from quad_offboard.link.session import (
    AutopilotInfo,
    AutopilotSession,
    CommandTimeout,
    HeartbeatState,
    LatencyStats,
    autopilot_flavour,
)
from quad_offboard.link.telemetry import SourceAge, TelemetrySample, TelemetryState, quaternion_to_euler
from quad_offboard.link.tlog import TlogWriter
from quad_offboard.link.transport import LinkError, LinkUrl, LinkUrlError, parse_url

__all__ = [
    "AutopilotInfo", "AutopilotSession", "CommandTimeout", "HeartbeatState", "LatencyStats",
    "SourceAge", "TelemetrySample", "TelemetryState", "autopilot_flavour", "quaternion_to_euler",
    "LinkError", "LinkStats", "LinkUrl", "LinkUrlError", "MavlinkConnection", "SourceStats",
    "Subscription", "TlogWriter", "parse_url",
]
