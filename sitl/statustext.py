"""STATUSTEXT chunking: a text longer than one message's 50 bytes goes out as numbered chunks sharing an
id (MAVLink 2's ``id`` / ``chunk_seq`` extension), as PX4 and ArduPilot send long texts."""

from __future__ import annotations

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
