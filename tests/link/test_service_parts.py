"""The parts of a flight (quad_offboard/service/: state, watchdog, loop, recorder, result, signals), each
exercised on its own: no runner around it, and where a link is needed a real one on loopback with no
autopilot behind it."""

from __future__ import annotations

import asyncio
import math
import os
import signal

import numpy as np
import pytest

from quad_offboard.control.base import ControlOutput
from quad_offboard.link import MavlinkConnection
from quad_offboard.link.session import AutopilotSession
from quad_offboard.link.telemetry import TelemetryState
from quad_offboard.service.config import FlyConfig
from quad_offboard.service.loop import ControlLoop
from quad_offboard.service.outputs import hover_setpoint
from quad_offboard.service.recorder import TickRecorder
from quad_offboard.service.result import (
    EXIT_FAILSAFE,
    EXIT_LINK_LOST,
    EXIT_OK,
    EXIT_SIGTERM,
    FlightAbort,
    FlightResult,
    close_record,
    result_json,
    split_stop,
)
from quad_offboard.service.signals import install_signal_handlers
from quad_offboard.service.state import FlightState
from quad_offboard.service.supervisor import SafetyConfig, Supervisor, Trigger
from quad_offboard.service.watchdog import Watchdog
from quad_offboard.vehicle.params import load_vehicle


def _state(position=None) -> FlightState:
    return FlightState(Supervisor(SafetyConfig()), np.array([0.0, 0.0, -2.0]), 0.0, lambda: position)


def test_a_stop_during_the_take_off_holds_where_the_vehicle_is_and_the_first_stop_wins():
    async def main():
        here = np.array([1.0, 2.0, -1.5] + [0.0] * 9)
        flight = _state(here)
        flight.phase = "takeoff"
        flight.request_stop(Trigger("geofence", "out", "hold"), EXIT_FAILSAFE)
        flight.request_stop(Trigger("signal", "SIGINT received", "land"), 130)
        return flight
    flight = asyncio.run(main())
    assert flight.phase == "hold-position" and flight.stop_event.is_set()
    assert np.array_equal(flight.takeoff_target, [1.0, 2.0, -1.5])
    assert flight.stop_reason.kind == "geofence" and flight.stop_code == EXIT_FAILSAFE
    assert flight.supervisor.tripped is not None and flight.supervisor.tripped.kind == "geofence"


def test_a_pilot_key_stops_the_control_phase_without_a_failsafe():
    async def main():
        flight = _state()
        flight.phase = "control"
        flight.on_key("h")
        return flight
    flight = asyncio.run(main())
    assert flight.phase == "stream" and flight.stop_reason.action == "hold"
    assert flight.supervisor.tripped is None and split_stop(flight.stop_reason)[0] is None
    assert "key 'h' pressed" in flight.messages[-1]


async def _silent_link(body):
    """*body(session, telemetry)* on a real link with nobody on the other side."""
    async with MavlinkConnection.open("udpin://127.0.0.1:0") as conn, AutopilotSession(conn) as session:
        telemetry = TelemetryState(session)
        try:
            return await body(conn, session, telemetry)
        finally:
            telemetry.close()


def test_the_watchdog_stops_a_flight_without_telemetry_only_once_it_flies():
    safety = SafetyConfig(telemetry_timeout_s=0.05)

    async def body(conn, session, telemetry):
        flight = _state()
        dog = asyncio.create_task(Watchdog(flight, safety, False, session, telemetry).run())
        await asyncio.sleep(0.1)  # streaming before the hand-over: no timeout applies
        before = flight.stop_reason
        flight.phase = "control"
        await asyncio.wait_for(flight.stop_event.wait(), 5.0)
        dog.cancel()
        return before, flight
    before, flight = asyncio.run(_silent_link(body))
    assert before is None
    assert flight.stop_reason.kind == "telemetry" and "never received" in flight.stop_reason.cause
    assert flight.stop_code == EXIT_FAILSAFE


def test_the_loop_reports_a_stalled_setpoint_stream():
    cfg = FlyConfig()
    params = load_vehicle(cfg.vehicle)

    async def body(conn, session, telemetry):
        flight = _state()
        loop = ControlLoop(flight, cfg, params, conn, session, telemetry, None, np.zeros(3), 1.0, False,
                           hover_setpoint(cfg.output, params, limits=cfg.limits))
        task = asyncio.create_task(loop.run())
        try:
            with pytest.raises(FlightAbort) as exc:
                await loop.wait_ticks(5, timeout=0.1)
        finally:
            loop.closing = True
            task.cancel()
        return exc.value, loop
    abort, loop = asyncio.run(_silent_link(body))
    assert abort.code == EXIT_LINK_LOST and "0 of 5 setpoints sent" in str(abort)
    assert loop.ticks == 0


def test_the_recorder_keeps_a_late_diagnostic_as_nan_before_it_appeared():
    rec = TickRecorder({"source": "test"}, ("F_z", "M_x", "M_y", "M_z"))
    sp = hover_setpoint("thrust-torque", load_vehicle("paper"), limits=FlyConfig().limits)
    z4 = np.zeros(4)
    for k in range(3):
        diag = {"theta_dev_norm": 0.5} if k == 2 else {}
        out = ControlOutput(u=z4 + k, y=z4, y_m=z4, e=z4, r=z4, diagnostics=diag)
        rec.append(0.004 * k, np.zeros(12), z4, out, sp, {"loop_dt_ms": 4.0})
    assert len(rec) == 3
    col = rec.diagnostics["theta_dev_norm"]
    assert math.isnan(col[0]) and math.isnan(col[1]) and col[2] == 0.5
    record, metrics = close_record(rec, {"exit_code": 0}, "hover", "fixed")
    assert len(record) == 3 and record.summary["exit_code"] == 0


def test_a_flight_that_flew_nothing_still_has_a_json_document():
    record, metrics = close_record(None, {}, "circle", "fixed")
    res = FlightResult(EXIT_OK, "nothing", record, metrics, timing={"latency_p50_ms": math.nan})

    class Req:
        lockstep = True
        cfg = FlyConfig()
    doc = result_json(res, Req())
    assert record is None and doc["scenario"] == "circle" and doc["ticks"] == 0
    assert doc["latency_p50_ms"] is None  # non-finite figures are JSON null


def test_sigterm_requests_a_confirmed_land_with_exit_143():
    async def main():
        flight = _state()
        remove = install_signal_handlers(flight)
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            await asyncio.wait_for(flight.stop_event.wait(), 5.0)
        finally:
            remove()
        return flight
    flight = asyncio.run(main())
    assert flight.stop_reason.kind == "signal" and flight.stop_reason.action == "land"
    assert flight.stop_code == EXIT_SIGTERM
