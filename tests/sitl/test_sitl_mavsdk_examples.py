"""MAVSDK's standard example flows against the SITL, as a new user copies them (the native `mavsdk` 4.x
binding): takeoff_and_land (health incl. is_armable, GPS fix, battery, arm, set_takeoff_altitude,
takeoff, goto_location = DO_REPOSITION, land, auto-disarm, and a second flight after it, which PX4 allows
because disarming leaves AUTO.LAND); offboard_position_ned / offboard_velocity_ned / _body (setpoint
before start, position square leg, NED velocity with yaw, body velocity, stop, return_to_launch). One
real subprocess on free loopback ports for both, every wait bounded."""

from __future__ import annotations

import asyncio

import pytest
from _sitl_harness import run_sitl

pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync, MissionRawError  # noqa: E402
from mavsdk.asyncio.plugins.offboard import (  # noqa: E402
    OffboardAsync,
    PositionNedYaw,
    VelocityBodyYawspeed,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402

# the SITL runs on the wall clock and MAVSDK's own timeouts apply: alone under pytest-xdist (tests/conftest.py)
pytestmark = pytest.mark.realtime

SPEED = 2.0  # simulated seconds per wall second: the flow's timers are in simulated time


@pytest.fixture(scope="module")
def sitl():
    with run_sitl("--speed", str(SPEED), gcs=False) as s:
        yield s


async def first(gen, timeout: float = 5.0):
    try:
        return await asyncio.wait_for(gen.__anext__(), timeout)
    finally:
        await gen.aclose()


async def until(gen, predicate, timeout: float, what: str):
    async def scan():
        async for x in gen:
            if predicate(x):
                return x

    try:
        return await asyncio.wait_for(scan(), timeout)
    except TimeoutError:
        raise AssertionError(f"{what}: not within {timeout} s") from None
    finally:
        await gen.aclose()


async def connect(drone: Mavsdk, port: int):
    await drone.add_any_connection(f"udpin://0.0.0.0:{port}")
    system = await drone.first_autopilot(timeout_s=10.0)
    assert system is not None, "MAVSDK did not discover the SITL"
    return system


async def takeoff_and_land(port: int) -> dict:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    out: dict = {}
    async with Mavsdk(config) as drone:
        system = await connect(drone, port)
        tel, action = TelemetryAsync(system), ActionAsync(system)

        def ready(h) -> bool:
            return h.is_global_position_ok and h.is_home_position_ok and h.is_armable

        await until(tel.subscribe_health(), ready, 8.0, "health: global position, home, armable")
        gps = await first(tel.subscribe_gps_info())
        assert gps.fix_type == 3 and gps.num_satellites >= 6, gps  # FixType.FIX_3D
        battery = await first(tel.subscribe_battery())
        assert 14.0 < battery.voltage_v < 17.0 and battery.remaining_percent == pytest.approx(100.0), battery
        alt = await first(tel.subscribe_altitude())
        assert alt.altitude_relative_m == pytest.approx(0.0, abs=0.05), alt
        home = await first(tel.subscribe_position())
        assert await first(tel.subscribe_unix_epoch_time()) > 1_600_000_000_000_000  # SYSTEM_TIME, us
        # RTL altitude is a parameter (RTL_RETURN_ALT); the (empty) mission downloads; an upload is refused
        # at once rather than left to time out (the SITL flies no missions)
        await action.set_return_to_launch_altitude(4.0)
        assert await action.get_return_to_launch_altitude() == pytest.approx(4.0)
        mission = MissionRawAsync(system)
        assert await asyncio.wait_for(mission.download_mission(), 5.0) == []
        item = MissionItem(0, 6, 16, 1, 1, 0.0, 0.0, 0.0, float("nan"), int(home.latitude_deg * 1e7),
                           int(home.longitude_deg * 1e7), 5.0, 0)
        with pytest.raises(MissionRawError):
            await asyncio.wait_for(mission.upload_mission([item]), 5.0)

        await action.arm()
        await action.set_takeoff_altitude(3.0)
        assert await action.get_takeoff_altitude() == pytest.approx(3.0)
        await action.takeoff()
        await until(tel.subscribe_in_air(), bool, 5.0, "in_air after takeoff")
        await until(tel.subscribe_position(), lambda p: p.relative_altitude_m > 2.7, 10.0, "takeoff altitude")
        await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 5.0, "HOLD after takeoff")

        # goto_location: 6 m north of home at the current AMSL altitude, yaw 90 deg
        target_lat = home.latitude_deg + 6.0 / 111_320.0
        here = await first(tel.subscribe_position())
        await action.goto_location(target_lat, home.longitude_deg, here.absolute_altitude_m, 90.0)
        tol = 0.5 / 111_320.0
        reached = await until(tel.subscribe_position(), lambda p: abs(p.latitude_deg - target_lat) < tol,
                              10.0, "goto_location target")
        out["goto_alt_m"] = reached.relative_altitude_m
        assert abs(reached.longitude_deg - home.longitude_deg) < 0.5 / 75_000.0
        await until(tel.subscribe_heading(), lambda h: abs(h.heading_deg - 90.0) < 5.0, 6.0, "goto yaw")
        drained = await first(tel.subscribe_battery(), 5.0)
        assert 50.0 <= drained.remaining_percent < 100.0, drained  # PX4 SITL's battery drains while armed

        await action.land()
        await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.LAND, 3.0, "LAND")
        await until(tel.subscribe_in_air(), lambda a: not a, 15.0, "landed")
        await until(tel.subscribe_armed(), lambda a: not a, 6.0, "auto-disarm after landing")
        # PX4: disarming leaves LAND for the mode asked for before (Hold), so the example runs again
        out["mode_after_land"] = await until(tel.subscribe_flight_mode(), lambda m: m != FlightMode.LAND, 3.0,
                                             "mode leaves LAND on disarm")
        assert (await first(tel.subscribe_health())).is_armable
        await action.arm()
        await until(tel.subscribe_armed(), bool, 3.0, "second arm")
        await action.disarm()
        await until(tel.subscribe_armed(), lambda a: not a, 3.0, "disarm")
    return out


async def offboard_flows(port: int) -> dict:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    out: dict = {}
    async with Mavsdk(config) as drone:
        system = await connect(drone, port)
        tel, action, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        await until(tel.subscribe_health_all_ok(), bool, 8.0, "health_all_ok")
        await action.set_takeoff_altitude(2.5)
        await action.arm()
        await action.takeoff()
        await until(tel.subscribe_position(), lambda p: p.relative_altitude_m > 2.2, 10.0, "takeoff")
        start = (await first(tel.subscribe_position_velocity_ned())).position

        await off.set_position_ned(PositionNedYaw(start.north_m, start.east_m, -2.5, 0.0))  # before start()
        await off.start()
        await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 3.0, "OFFBOARD")
        goal = (start.north_m + 3.0, start.east_m)
        await off.set_position_ned(PositionNedYaw(goal[0], goal[1], -2.5, 0.0))
        def at_goal(p) -> bool:
            return abs(p.position.north_m - goal[0]) < 0.3 and abs(p.position.east_m - goal[1]) < 0.3

        await until(tel.subscribe_position_velocity_ned(), at_goal, 8.0, "position_ned leg")

        await off.set_velocity_ned(VelocityNedYaw(0.0, 1.0, 0.0, 90.0))
        await until(tel.subscribe_velocity_ned(), lambda v: v.east_m_s > 0.8, 5.0, "velocity_ned east")
        await until(tel.subscribe_heading(), lambda h: abs(h.heading_deg - 90.0) < 5.0, 6.0, "ned yaw")
        await off.set_velocity_body(VelocityBodyYawspeed(-1.0, 0.0, 0.0, 0.0))  # backwards = west at 90 deg
        # backwards at heading 90 deg must settle to west, the previous leg's north speed decaying away
        v = await until(tel.subscribe_velocity_ned(),
                        lambda v: v.east_m_s < -0.8 and abs(v.north_m_s) < 0.3, 8.0, "velocity_body")
        out["body_v"] = (v.north_m_s, v.east_m_s)
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0))
        await asyncio.sleep(0.5)
        await off.stop()
        await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 3.0, "HOLD after stop")

        await action.return_to_launch()
        await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.RETURN_TO_LAUNCH, 3.0, "RTL")
        await until(tel.subscribe_armed(), lambda a: not a, 25.0, "RTL lands and disarms")
        p = (await first(tel.subscribe_position_velocity_ned())).position
        out["rtl_landed_at"] = (p.north_m, p.east_m, p.down_m)
    return out


def run_flow(sitl, flow, timeout: float) -> dict:
    """Run a flow; a failure carries the SITL's log tail (its flight recorder is there on a crash)."""
    try:
        return asyncio.run(asyncio.wait_for(flow(sitl.app_port), timeout))
    except (AssertionError, TimeoutError) as exc:
        pytest.fail(f"{exc}\n--- SITL log tail:\n{sitl.log()[-8000:]}")


def check(ok: bool, what: str, out: dict, sitl) -> None:
    if not ok:
        pytest.fail(f"{what}: {out}\n--- SITL log tail:\n{sitl.log()[-8000:]}")


@pytest.mark.slow
def test_mavsdk_takeoff_and_land_example(sitl):
    out = run_flow(sitl, takeoff_and_land, 50.0)
    check(out["mode_after_land"] == FlightMode.HOLD, "mode after landing", out, sitl)
    check(abs(out["goto_alt_m"] - 3.0) < 0.4, "goto altitude", out, sitl)
    assert sitl.alive(), sitl.log()


@pytest.mark.slow
def test_mavsdk_offboard_position_and_velocity_examples(sitl):
    out = run_flow(sitl, offboard_flows, 60.0)
    n, e, d = out["rtl_landed_at"]
    check(abs(n) < 0.6 and abs(e) < 0.6 and abs(d) < 0.1, "RTL landing point", out, sitl)
    check(abs(out["body_v"][0]) < 0.4, "body velocity north component", out, sitl)
    assert sitl.alive(), sitl.log()
