"""Start the bundled SITL (``python -m sitl``) as a child process on free loopback ports, wait for
its ready line, and always stop it again: the one helper of ``demo``, the fault matrix, the benchmarks
and the tests.

The offboard link sends to ``app_port`` (where ``fly`` or a test client listens); with ``gcs=True`` a
second, ground-station link sends to ``gcs_port``. The child's stderr goes to ``log_path`` (a
temporary file, removed at :meth:`SitlProcess.stop`, when none is given), so that a failed wait can
show what the SITL said (:func:`diagnostics`).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

READY_PREFIX = "quad-sitl ready"
_LINK_RE = re.compile(r"(\w+)=127\.0\.0\.1:(\d+)->127\.0\.0\.1:(\d+)")

#: SITL children alive, so that a failed wait can append their state to its message (:func:`diagnostics`)
RUNNING: list[SitlProcess] = []


class SitlStartError(RuntimeError):
    """The SITL child did not come up; the message carries its last output."""


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port nobody is bound to right now (bind to port 0 and release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@dataclass
class SitlProcess:
    """A running SITL child: its process, the port its offboard link sends to (``app_port``), the port
    its GCS link sends to (``gcs_port``, None without one), its ready line and its stderr log."""

    proc: subprocess.Popen
    app_port: int
    ready_line: str
    log_path: Path | None = None
    gcs_port: int | None = None
    _temp_log: bool = field(default=False, repr=False)

    @property
    def url(self) -> str:
        """The URL ``fly --connect`` uses for this SITL."""
        return f"udpin://127.0.0.1:{self.app_port}"

    @property
    def ports(self) -> dict[str, tuple[int, int]]:
        """Each link's (bound port, remote port), from the ready line (``offboard``, ``gcs``)."""
        return {m.group(1): (int(m.group(2)), int(m.group(3))) for m in _LINK_RE.finditer(self.ready_line)}

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log(self) -> str:
        """What the SITL has written to stderr so far ("" without a log file)."""
        if self.log_path is None or not self.log_path.exists():
            return ""
        return self.log_path.read_text(errors="replace")

    def stop(self, timeout: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL after *timeout*; returns the exit status."""
        if self in RUNNING:
            RUNNING.remove(self)
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout)
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None:
                with contextlib.suppress(Exception):
                    stream.close()
        if self._temp_log and self.log_path is not None:
            with contextlib.suppress(OSError):
                self.log_path.unlink()
        return self.proc.returncode

    def __enter__(self) -> SitlProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def diagnostics(tail: int = 2500) -> str:
    """SIGUSR1 makes a SITL log its counters; the tail of every running SITL's log after that."""
    for s in RUNNING:
        if s.alive():
            s.proc.send_signal(signal.SIGUSR1)
    time.sleep(0.3)  # let them write
    return "\n".join(f"--- SITL {s.ready_line} alive={s.alive()}\n{s.log()[-tail:]}" for s in RUNNING)


def parent_death_signal() -> None:
    """Linux: the child gets SIGTERM when its parent dies without stopping it (no orphan left spinning on
    a shared machine). Elsewhere nothing."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _drain(proc: subprocess.Popen) -> None:
    """Keep reading the child's pipes so that a chatty SITL never blocks on a full pipe."""
    def pump(stream) -> None:
        with contextlib.suppress(Exception):
            for _ in stream:
                pass
    for stream in (proc.stdout, proc.stderr):
        if stream is not None:
            threading.Thread(target=pump, args=(stream,), daemon=True).start()


def sitl_command(scenario: str | None, lockstep: bool, app_port: int, gcs_port: int = 0,
                 gcs_remote_port: int | None = None, extra: Sequence[str] = ()) -> list[str]:
    """``python -m sitl`` with the PX4-like offboard link on a free port, sending to *app_port*; the GCS
    link binds *gcs_port* (0 = any) and sends to *gcs_remote_port* (None: no GCS link)."""
    cmd = [sys.executable, "-m", "sitl", "--offboard-port", "0", "--offboard-remote", str(app_port)]
    if gcs_remote_port is None:
        cmd.append("--no-gcs")
    else:
        cmd += ["--gcs-port", str(gcs_port), "--gcs-remote", str(gcs_remote_port)]
    if scenario:
        cmd += ["--scenario", str(scenario)]
    if lockstep:
        cmd.append("--lockstep")
    return cmd + list(extra)


def start_sitl(scenario: str | None = None, lockstep: bool = False, extra: Sequence[str] = (),
               ready_timeout: float = 120.0, log_path: Path | None = None,
               app_port: int | None = None, gcs: bool = False, die_with_parent: bool = False) -> SitlProcess:
    """Start the SITL on free ports and wait for its ready line (raise :class:`SitlStartError`). *gcs*
    adds the ground-station link (to a free port, ``gcs_port``); *die_with_parent* has the child
    terminated if this process dies first (Linux)."""
    app = app_port or free_udp_port()
    gcs_port = free_udp_port() if gcs else None
    cmd = sitl_command(scenario, lockstep, app, gcs_remote_port=gcs_port, extra=extra)
    temp_log = log_path is None
    if temp_log:
        fd, name = tempfile.mkstemp(prefix="sitl-", suffix=".log")
        os.close(fd)
        log_path = Path(name)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with open(log_path, "w") as stderr:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=stderr, stdin=subprocess.DEVNULL,
                                text=True, env=env, start_new_session=True,
                                preexec_fn=parent_death_signal if die_with_parent else None)
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    seen: list[str] = []
    deadline = time.monotonic() + ready_timeout
    try:
        while time.monotonic() < deadline:
            if not sel.select(timeout=0.1):
                if proc.poll() is not None:
                    break
                continue
            line = proc.stdout.readline()
            if not line:
                if proc.poll() is not None:
                    break
                continue
            seen.append(line.rstrip())
            if line.startswith(READY_PREFIX):
                _drain(proc)
                sitl = SitlProcess(proc, app, line.strip(), log_path, gcs_port, temp_log)
                RUNNING.append(sitl)
                return sitl
    finally:
        sel.close()
    if proc.poll() is None:
        proc.kill()
    proc.wait(5)
    err = log_path.read_text(errors="replace")[-2000:] if log_path.exists() else ""
    if temp_log:
        with contextlib.suppress(OSError):
            log_path.unlink()
    raise SitlStartError(f"the SITL did not report ready within {ready_timeout:g} s "
                         f"(command: {' '.join(cmd)}); output: {' | '.join(seen[-5:])} {err.strip()}")


@contextlib.contextmanager
def running_sitl(*args, **kwargs) -> Iterator[SitlProcess]:
    """``with running_sitl("circle", lockstep=True) as sitl: ...`` - the child is stopped on every exit."""
    sitl = start_sitl(*args, **kwargs)
    try:
        yield sitl
    finally:
        sitl.stop()
