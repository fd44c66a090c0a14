"""A SITL flying another scenario than ``fly`` is told of is refused before engaging (SITL_SCEN_ID)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest

from quad_offboard.scenario import FINGERPRINT_BITS, load_scenario, scenario_fingerprint
from quad_offboard.service.scenario_check import bundled_scenario_with, mismatch_message
from quad_offboard.service.sitl_process import start_sitl


def test_fingerprint_ignores_the_name_and_sees_every_physical_change():
    sc = load_scenario("circle")
    fp = scenario_fingerprint(sc)
    assert 0 < fp < 1 << FINGERPRINT_BITS
    assert float(fp) == float(__import__("numpy").float32(fp))  # exact in PARAM_VALUE's float
    assert scenario_fingerprint(dataclasses.replace(sc, name="my-copy", description="x")) == fp
    assert scenario_fingerprint(dataclasses.replace(sc, spawn_altitude_m=sc.spawn_altitude_m + 1e-9)) != fp
    assert scenario_fingerprint(dataclasses.replace(sc, truth=dataclasses.replace(sc.truth, mass_scale=1.2))) != fp
    assert scenario_fingerprint(load_scenario("hover")) != fp


def test_mismatch_message_names_the_sitl_scenario_and_the_fix():
    circle, hover = load_scenario("circle"), load_scenario("hover")
    assert mismatch_message(scenario_fingerprint(circle), circle) is None
    assert mismatch_message(0, circle) is None  # a SITL without a scenario flies what it is asked
    assert bundled_scenario_with(scenario_fingerprint(hover)) == "hover"
    msg = mismatch_message(scenario_fingerprint(hover), circle)
    assert "scenario 'hover'" in msg and "'circle'" in msg and "quad-sitl --scenario circle" in msg
    unknown = mismatch_message(0x123456, circle)
    assert "123456" in unknown and "same scenario file" in unknown


@pytest.mark.slow
def test_fly_refuses_a_sitl_running_another_scenario(tmp_path):
    sitl = start_sitl("hover", lockstep=True, log_path=tmp_path / "sitl.log")
    try:
        proc = subprocess.run([sys.executable, "-m", "quad_offboard", "fly", "--connect", sitl.url,
                               "--scenario", "circle", "--lockstep", "--headless", "--controller", "fixed"],
                              capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
        assert proc.returncode == 2, proc.stderr[-2000:]
        assert "the SITL runs scenario 'hover'" in proc.stderr, proc.stderr[-2000:]
        assert sitl.proc.poll() is None  # the SITL was never armed, never touched
        log = (tmp_path / "sitl.log").read_text()
        assert "armed" not in log.lower().replace("disarmed", ""), log[-2000:]
    finally:
        sitl.stop()
