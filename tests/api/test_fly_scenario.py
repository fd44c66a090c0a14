"""``Vehicle.fly_scenario()`` (what ``quad-offboard fly`` calls) flies a scenario exactly as the fly runner
run directly does: two lockstep flights of the same scenario against the bundled SITL (a real process on
loopback UDP, ideal motors), one through ``connect(scenario=...)``, one through ``FlightRunner.run()``
on the same link set-up, agree to the last digit."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from quad_offboard.api import VehicleError, connect, run
from quad_offboard.scenario import load_scenario
from quad_offboard.service.app import open_link
from quad_offboard.service.config import load_fly_config
from quad_offboard.service.runner import FlightRunner, FlyRequest
from quad_offboard.service.sitl_process import running_sitl

DURATION_S = 3.0
CFG = load_fly_config("default")
#: the cheap nominal controller, thrust+torque as the bundled SITL takes it; a 1 s telemetry timeout so
#: that a CPU-starved SITL on a loaded machine is not mistaken for a lost link
CFG = dataclasses.replace(CFG, controller="fixed", output="thrust-torque", end_action="hold",
                          safety=dataclasses.replace(CFG.safety, telemetry_timeout_s=1.0))


def _direct(url: str):
    async def main():
        req = FlyRequest(url=url, scenario=load_scenario("circle"), cfg=CFG, lockstep=True, duration_s=DURATION_S)
        async with open_link(req) as (conn, session, telemetry):
            return await FlightRunner(req, conn, session, telemetry).run()
    return run(main())


def _through_the_api(url: str):
    async def main():
        async with connect(url, controller=None, output=None, autopilot=None, config=CFG, lockstep=True,
                           scenario="circle", duration=DURATION_S, quiet=True, on_exit="hold") as vehicle:
            return await vehicle.fly_scenario()
    return run(main())


@pytest.mark.slow
def test_fly_scenario_equals_the_runner_run_directly(tmp_path: Path) -> None:
    ideal = tmp_path / "ideal-motors.yaml"
    ideal.write_text("physics:\n  motor_tau_s: 0.0\n")
    results = []
    for fly in (_direct, _through_the_api):
        with running_sitl("circle", lockstep=True, extra=("--config", str(ideal))) as sitl:
            results.append(fly(sitl.url))
    direct, api = results
    assert direct.exit_code == api.exit_code == 0, (direct.message, api.message)
    assert direct.completed and api.completed and api.hand_back_confirmed
    assert len(direct.record) == len(api.record) == round(DURATION_S * CFG.rate_hz) + 1
    for name in ("t", "x", "y", "y_m", "y_d", "e", "r", "u"):
        np.testing.assert_array_equal(getattr(api.record, name), getattr(direct.record, name), err_msg=name)
    assert api.metrics == direct.metrics


@pytest.mark.slow
def test_fly_scenario_needs_a_scenario_to_fly() -> None:
    async def main():
        async with connect(url, config=CFG, output="thrust-torque", lockstep=True, quiet=True) as vehicle:
            with pytest.raises(VehicleError, match="scenario="):
                await vehicle.fly_scenario()
        return vehicle

    with running_sitl(None, lockstep=True) as sitl:  # no scenario: the API flies in the local frame
        url = sitl.url
        vehicle = run(main())
    assert vehicle.result is not None and vehicle.result.exit_code == 0
    assert vehicle.result.hand_back_confirmed is None  # never engaged: nothing was handed back
