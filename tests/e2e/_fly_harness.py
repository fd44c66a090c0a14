"""Helpers shared by the fly end-to-end tests."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import pytest


def wait_rows(path: Path, rows: int, timeout: float, proc: subprocess.Popen) -> None:
    """Wait until the controller log at *path* has more than *rows* lines; fail if *proc* exits first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and path.read_text().count("\n") > rows:
            return
        if proc.poll() is not None:
            pytest.fail(f"fly exited early: {proc.communicate()[1][-2000:]}")
        time.sleep(0.02)
    pytest.fail(f"no {rows} controller-log rows within {timeout} s")
