"""The .tlog: every MAVLink frame as an 8-byte big-endian microsecond UNIX timestamp + the raw frame.

That is the format MAVProxy writes and pymavlink's ``mavutil.mavlink_connection("x.tlog")`` and
``mavlogdump.py`` read.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Append frames to a .tlog, flushing at least every ``flush_interval_s`` (and on close), so a
    crash loses at most the last moments; :meth:`flush` can also be driven by a timer."""

    def __init__(self, path: str | Path, flush_interval_s: float = 0.1) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "ab")  # noqa: SIM115 - closed in close()
        self.flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.frames = 0
        self._dirty = False

    def write(self, frame: bytes, t: float | None = None) -> None:
        """Write one raw frame stamped with ``t`` (UNIX seconds, default now)."""
        if self._file.closed:
            return
        usec = int((time.time() if t is None else t) * 1e6)
        self._file.write(_STAMP.pack(usec) + frame)  # bytes + bytes or bytearray: bytes, one copy
        self.frames += 1
        self._dirty = True
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        if self._dirty and not self._file.closed:
            self._file.flush()
            self._dirty = False
        self._last_flush = time.monotonic()

    def close(self) -> None:
        if not self._file.closed:
            self.flush()
            self._file.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
