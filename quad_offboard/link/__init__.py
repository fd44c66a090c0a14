"""The companion app's MAVLink link: transports, connection (+ .tlog), autopilot session, telemetry.

See docs/link-api.md.
"""

from quad_offboard.link.connection import LinkStats, MavlinkConnection, SourceStats, Subscription
from quad_offboard.link.tlog import TlogWriter
from quad_offboard.link.transport import LinkError, LinkUrl, LinkUrlError, parse_url

__all__ = [
    "LinkError", "LinkStats", "LinkUrl", "LinkUrlError", "MavlinkConnection", "SourceStats",
    "Subscription", "TlogWriter", "parse_url",
]
