"""The service's dashboard feed: a runner on a real (idle) link, one real controller step, the
snapshot rendered to a fixed 80x24 rich Console and its content checked; keys l/h/q stop safely."""

from __future__ import annotations

import asyncio

import numpy as np
from rich.console import Console

from quad_offboard.dashboard import render_dashboard
from quad_offboard.link import MavlinkConnection
from quad_offboard.link.session import AutopilotSession
from quad_offboard.link.telemetry import TelemetryState
from quad_offboard.scenario import load_scenario
from quad_offboard.service.config import FlyConfig
from quad_offboard.service.dashboard_feed import snapshot
from quad_offboard.service.runner import FlightRunner, FlyRequest, build_flight_controller


async def _runner_with_one_step(key: str | None = None):
    scenario = load_scenario("circle")
    cfg = FlyConfig(controller="fixed")
    async with MavlinkConnection.open("udpin://127.0.0.1:0") as conn, AutopilotSession(conn) as session:
        telemetry = TelemetryState(session)
        req = FlyRequest(url="udpin://127.0.0.1:0", scenario=scenario, cfg=cfg)
        runner = FlightRunner(req, conn, session, telemetry)
        runner.controller = build_flight_controller(cfg, runner.params, 0.0)
        x = scenario.initial_state.as_state()
        runner.controller.reset(0.0, x)
        runner.last_out = runner.controller.step(0.0, x, runner.trajectory.sample(0.0))
        runner.t_scenario = 0.0
        runner.note(20, "scenario t = 0: controller fixed takes over")
        if key:
            runner.on_key(key)
        snap = snapshot(runner)
        telemetry.close()
        return runner, snap


def test_snapshot_renders_in_80x24_with_the_flight_state():
    runner, snap = asyncio.run(_runner_with_one_step())
    assert snap.loop_target_hz == 250.0 and snap.input_names == ("F_z", "M_x", "M_y", "M_z")
    assert np.allclose(snap.e, np.asarray(snap.y) - np.asarray(snap.y_m))
    console = Console(width=80, height=24, record=True, color_system=None, force_terminal=False)
    console.print(render_dashboard(snap))
    text = console.export_text()
    lines = text.rstrip("\n").splitlines()
    assert len(lines) <= 24 and max(len(line) for line in lines) <= 80
    for needle in ("udpin://127.0.0.1:0", "outputs", "inputs", "F_z", "stream | ok",
                   "controller fixed takes over", "[l] land"):
        assert needle in text, needle


def test_keys_stop_the_flight_with_the_pilot_as_cause():
    runner, snap = asyncio.run(_runner_with_one_step("h"))
    assert runner.stop_reason.kind == "pilot" and runner.stop_reason.action == "hold"
    assert runner.stop_event.is_set() and runner.phase == "stream"
    assert "key 'h' pressed" in " ".join(snap.messages)
    runner, _ = asyncio.run(_runner_with_one_step("l"))
    assert runner.stop_reason.action == "land"
