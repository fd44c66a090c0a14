"""STATUSTEXT chunking: a text longer than one message's 50 bytes goes out as numbered chunks sharing an
id (MAVLink 2's ``id`` / ``chunk_seq`` extension), as PX4 and ArduPilot send long texts."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.endpoint import Link

log = logging.getLogger("sitl")

#: STATUSTEXT's text field, in bytes
CHUNK_BYTES = 50


class StatusTextChunker:
    """Splits texts into STATUSTEXT chunks; a chunked text gets the next id (1..65535, wrapping), a
    single-chunk text id 0. A text that fills its last chunk exactly is closed with an empty chunk, so a
    receiver knows it is complete."""

    def __init__(self) -> None:
        self._status_id = 0

    def chunk(self, text: str) -> tuple[int, list[bytes]]:
        """The id and the chunks of *text* (UTF-8, invalid characters replaced)."""
        data = text.encode("utf-8", "replace")
        chunks = [data[i:i + CHUNK_BYTES] for i in range(0, len(data), CHUNK_BYTES)] or [b""]
        if len(chunks) > 1:
            self._status_id = self._status_id % 65535 + 1
            if len(chunks[-1]) == CHUNK_BYTES:
                chunks.append(b"")
        return (self._status_id if len(chunks) > 1 else 0), chunks


def report_signing(link: Link, now: float, said: dict[tuple[str, str], float],
                   statustext: Callable[[int, str], None]) -> None:
    """Say why frames were rejected by signing on *link*: a log line per (reason, message) as it happens,
    a STATUSTEXT at most every 5 s per reason (*said*: when each was last said; the signing spec leaves
    the reply to the receiver)."""
    st = link.signing
    assert st is not None
    for (reason, msg_id), n in st.rejected_ids.items():
        name = mavlink.mavlink_map[msg_id].msgname if msg_id in mavlink.mavlink_map else f"id {msg_id}"
        log.warning("signing: rejected %d %s frame(s) on link %s: %s", n, name, link.name, reason)
        key = (link.name, reason)
        if now - said.get(key, -math.inf) >= 5.0:
            said[key] = now
            statustext(mavlink.MAV_SEVERITY_WARNING, f"Signing: {name} rejected, {reason}")
    st.rejected_ids.clear()
