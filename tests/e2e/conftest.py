"""Fixtures of the fly end-to-end tests."""

from __future__ import annotations

import pytest

from quad_offboard.service.sitl_process import SitlProcess, start_sitl


@pytest.fixture
def sitl_factory(tmp_path):
    """Start ``quad-sitl --lockstep --scenario S`` with ideal motors (motor_tau_s 0, like the truth of
    ``simulate``; the SITL's default 20 ms motor lag alone moves the circle's RMS by about 6 %)."""
    started: list[SitlProcess] = []
    ideal = tmp_path / "sitl-ideal-motors.yaml"
    ideal.write_text("physics:\n  motor_tau_s: 0.0\n")

    def start(scenario: str, lockstep: bool = True, extra: tuple[str, ...] = ()) -> SitlProcess:
        log = tmp_path / f"sitl{len(started)}.log"
        sitl = start_sitl(scenario, lockstep=lockstep, extra=("--config", str(ideal), *extra), log_path=log)
        started.append(sitl)
        return sitl

    yield start
    for s in started:
        s.stop()
