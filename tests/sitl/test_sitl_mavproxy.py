"""MAVProxy (PyPI `mavproxy`) as a ground station on the SITL's GCS link: it connects, shows the PX4
mode and the arming state, arms and disarms, and downloads and lists the parameters (MAVLink FTP is
NAKed, so it falls back to the PARAM protocol at once). MAVProxy is driven through its stdin; in
``--daemon`` mode it does not read stdin, so it runs as an interactive shell on a pipe."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from _sitl_harness import parent_death_signal, run_sitl

# the SITL runs on the wall clock and MAVProxy's own timeouts apply: alone under pytest-xdist (tests/conftest.py)
pytestmark = pytest.mark.realtime

#: mavproxy.py of the environment running the tests (the venv's bin/), else from PATH
MAVPROXY = str(Path(sys.executable).parent / "mavproxy.py")
if not Path(MAVPROXY).exists():
    MAVPROXY = shutil.which("mavproxy.py") or MAVPROXY


class MavProxy:
    def __init__(self, port: int, cwd: Path) -> None:
        self.proc = subprocess.Popen([MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--no-state",
                                      "--cmd", "set requireexit False"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, cwd=cwd, preexec_fn=parent_death_signal)
        self.lines: list[str] = []
        self._lock = threading.Lock()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self._lock:
                self.lines.append(line)

    def text(self) -> str:
        with self._lock:
            return "".join(self.lines)

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout: float = 10.0, after: int = 0) -> re.Match:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = re.compile(pattern, re.M).search(self.text(), after)
            if m:
                return m
            time.sleep(0.05)
        raise AssertionError(f"MAVProxy never printed {pattern!r}; output:\n{self.text()[-3000:]}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(3)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


@pytest.mark.slow
@pytest.mark.skipif(not Path(MAVPROXY).exists(), reason="mavproxy.py not installed")
def test_mavproxy_connects_shows_mode_and_arming_arms_and_lists_parameters(tmp_path):
    with run_sitl("--param", "COM_DISARM_PRFLT=-1") as sitl:
        mp = MavProxy(sitl.gcs_port, tmp_path)
        try:
            mp.expect(r"Detected vehicle 1:1")
            mp.expect(r"Mode LOITER")  # PX4 AUTO.LOITER (hold) as pymavlink names it
            t0 = time.monotonic()
            n_params = int(mp.expect(r"Received (\d+) parameters", timeout=10.0).group(1))
            assert time.monotonic() - t0 < 6.0, "parameter download should not wait for an FTP timeout"
            assert n_params >= 15
            mark = len(mp.text())
            mp.send("arm throttle")
            mp.expect(r"COMPONENT_ARM_DISARM: ACCEPTED", after=mark)
            mp.expect(r"^ARMED", after=mark)
            mp.send("param show COM_*")
            mp.expect(r"COM_OF_LOSS_T\s+1\.0", after=mark)
            mp.expect(r"COM_OBL_RC_ACT\s+4\b", after=mark)  # int32 decoded from PX4's bytewise encoding
            mark = len(mp.text())
            mp.send("param set COM_OF_LOSS_T 0.8")
            time.sleep(1.0)  # MAVProxy updates its cache from the SITL's PARAM_VALUE echo
            mp.send("param show COM_OF_LOSS_T")
            mp.expect(r"COM_OF_LOSS_T\s+0\.8", after=mark)  # float32 0.8000000119
            mark = len(mp.text())
            mp.send("disarm")
            mp.expect(r"^DISARMED", after=mark)
            assert sitl.alive()
        finally:
            mp.stop()
