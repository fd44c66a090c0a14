"""I/O edge of the service: logging (``fly.log``, stderr) and the link of one flight (connection +
.tlog, signing, session, telemetry). ``fly`` and :mod:`quad_offboard.api` open flights through these
(:func:`quad_offboard.api.connection.connect`)."""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import AsyncIterator
from pathlib import Path

from quad_offboard.config import ConfigError
from quad_offboard.link import MavlinkConnection
from quad_offboard.link.session import AutopilotSession
from quad_offboard.link.signing import key_id, load_key
from quad_offboard.link.telemetry import TelemetryState
from quad_offboard.service.runner import FlyRequest

log = logging.getLogger("quad_offboard.service")


class LinkOpenError(ConnectionError):
    """The link could not be opened (exit code 4, like a lost link)."""


class _FlushingFileHandler(logging.FileHandler):
    """A file handler that flushes every record (a crash keeps the log)."""

    def emit(self, record: logging.LogRecord) -> None:
        super().emit(record)
        self.flush()


def setup_logging(log_dir: Path | None, quiet_console: bool) -> list[logging.Handler]:
    """``fly.log`` in the log directory (DEBUG, flushed per record) and stderr (INFO, or WARNING
    while the dashboard owns the terminal)."""
    root = logging.getLogger("quad_offboard")
    root.setLevel(logging.DEBUG)
    handlers: list[logging.Handler] = []
    fmt = logging.Formatter("%(asctime)s.%(msecs)03d %(levelname)s %(name)s: %(message)s", "%H:%M:%S")
    console = logging.StreamHandler(sys.stderr)
    console.setLevel(logging.WARNING if quiet_console else logging.INFO)
    console.setFormatter(logging.Formatter("quad-offboard: %(message)s"))
    handlers.append(console)
    if log_dir is not None:
        log_dir.mkdir(parents=True, exist_ok=True)
        fh = _FlushingFileHandler(log_dir / "fly.log", mode="w", encoding="utf-8")
        fh.setLevel(logging.DEBUG)
        fh.setFormatter(fmt)
        handlers.append(fh)
    for h in handlers:
        root.addHandler(h)
    return handlers


def teardown_logging(handlers: list[logging.Handler]) -> None:
    root = logging.getLogger("quad_offboard")
    for h in handlers:
        root.removeHandler(h)
        h.close()


@contextlib.asynccontextmanager
async def open_link(req: FlyRequest) -> AsyncIterator[tuple[MavlinkConnection, AutopilotSession, TelemetryState]]:
    """The link of one flight: connection (+ .tlog, signing), autopilot session and telemetry, closed on
    every exit (``fly`` and :mod:`quad_offboard.api` share it)."""
    tlog = req.log_dir / "flight.tlog" if req.log_dir else None
    if tlog is not None:  # one flight per --log DIR, like controller_log.csv and fly.log (the writer appends)
        tlog.unlink(missing_ok=True)
    key = None
    if req.signing_key_file is not None:
        key = load_key(req.signing_key_file)  # a SigningError is a ConfigError: exit 2 with the reason
        log.info("MAVLink 2 signing on (key %s)%s", key_id(key),
                 ", unsigned autopilot traffic refused" if req.require_signing else "")
    elif req.require_signing:
        raise ConfigError("--require-signing needs --signing-key FILE")
    try:
        conn_cm = MavlinkConnection.open(req.url, source_system=req.source_system, source_component=191,
                                         tlog_path=tlog, connect_timeout=req.cfg.connect_timeout_s,
                                         signing_key=key, require_signing=req.require_signing)
        conn = await conn_cm.__aenter__()
    except ValueError as exc:  # a bad URL or baud rate
        raise ConfigError(f"cannot open {req.url}: {exc}") from exc
    except OSError as exc:  # nobody listening, no such device, port in use
        raise LinkOpenError(f"cannot open {req.url}: {exc}") from exc
    try:
        async with AutopilotSession(conn, target_system=req.cfg.target_system) as session:
            telemetry = TelemetryState(session)
            try:
                yield conn, session, telemetry
            finally:
                telemetry.close()
    finally:
        with contextlib.suppress(Exception):
            await conn_cm.__aexit__(None, None, None)
