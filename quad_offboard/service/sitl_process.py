"""Start the bundled SITL (``python -m sitl``) as a child process on free loopback ports, wait for
its ready line, and always stop it again (``demo``, the end-to-end tests and ``bench/bench_fly.py``)."""

from __future__ import annotations

import contextlib
import os
import selectors
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

READY_PREFIX = "quad-sitl ready"


class SitlStartError(RuntimeError):
    """The SITL child did not come up; the message carries its last output."""


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port nobody is bound to right now (bind to port 0 and release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@dataclass
class SitlProcess:
    """A running SITL child: its process, the port our offboard link binds, and its ready line."""

    proc: subprocess.Popen
    app_port: int
    ready_line: str
    log_path: Path | None = None

    @property
    def url(self) -> str:
        """The URL ``fly --connect`` uses for this SITL."""
        return f"udpin://127.0.0.1:{self.app_port}"

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL after *timeout*; returns the exit status."""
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
        return self.proc.returncode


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
               app_port: int | None = None) -> SitlProcess:
    """Start the SITL on free ports and wait for its ready line (raise :class:`SitlStartError`)."""
    app = app_port or free_udp_port()
    cmd = sitl_command(scenario, lockstep, app, extra=extra)
    if log_path:
        log_path.parent.mkdir(parents=True, exist_ok=True)
    stderr = open(log_path, "w") if log_path else subprocess.PIPE  # noqa: SIM115
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=stderr, stdin=subprocess.DEVNULL,
                            text=True, env=env, start_new_session=True)
    if log_path:
        stderr.close()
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
                return SitlProcess(proc, app, line.strip(), log_path)
    finally:
        sel.close()
    err = ""
    if proc.poll() is None:
        proc.kill()
    proc.wait(5)
    if proc.stderr is not None:
        err = proc.stderr.read()[-2000:]
    elif log_path and log_path.exists():
        err = log_path.read_text()[-2000:]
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
