"""MAVSDK (the native `mavsdk` 4.x binding) flies the SITL like a PX4 vehicle: connect, telemetry at
>= 10 Hz, arm, offboard with set_attitude / set_attitude_rate / set_actuator_control, climb above
hover thrust, descend below it, land, stop offboard, disarm. The SITL is a real subprocess on free
loopback ports; a pymavlink observer on the GCS link checks that the heartbeat really shows every
state MAVSDK was told about (clients must be able to trust telemetry, not only ACKs)."""

from __future__ import annotations

import asyncio
import time

import pytest
from _sitl_harness import Client, SitlProcess, armed, custom_main, run_sitl

mavsdk = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import (  # noqa: E402
    ActuatorControl,
    ActuatorControlGroup,
    Attitude,
    AttitudeRate,
    OffboardAsync,
)
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

# the SITL runs on the wall clock and MAVSDK's own timeouts apply: alone under pytest-xdist (tests/conftest.py)
pytestmark = pytest.mark.realtime

HOVER = 0.6 * 9.8 / 14.52  # hover throttle of the paper vehicle (docs/interfaces.md)
OFFBOARD_MAIN = 6


@pytest.fixture(scope="module")
def sitl():
    with run_sitl() as s:
        yield s


@pytest.fixture(scope="module")
def observer(sitl):
    c = Client(sitl.gcs_port)
    yield c
    c.close()


def setpoint(kind: str, thrust: float):
    if kind == "attitude":
        return Attitude(0.0, 0.0, 0.0, thrust)
    if kind == "rate":
        return AttitudeRate(0.0, 0.0, 0.0, thrust)
    return ActuatorControl([ActuatorControlGroup([0.0, 0.0, 0.0, thrust, 0.0, 0.0, 0.0, 0.0])])


async def send(off: OffboardAsync, kind: str, thrust: float) -> None:
    sp = setpoint(kind, thrust)
    if kind == "attitude":
        await off.set_attitude(sp)
    elif kind == "rate":
        await off.set_attitude_rate(sp)
    else:
        await off.set_actuator_control(sp)


async def latest(gen, timeout: float = 2.0):
    return await asyncio.wait_for(gen.__anext__(), timeout)


async def rate_hz(gen, seconds: float) -> float:
    n, t0 = 0, time.monotonic()
    while time.monotonic() - t0 < seconds:
        await latest(gen)
        n += 1
    return n / (time.monotonic() - t0)


async def heartbeat(observer: Client, condition, timeout: float = 3.0):
    return await asyncio.to_thread(observer.wait_heartbeat, condition, timeout)


async def fly(sitl: SitlProcess, observer: Client, kind: str) -> dict:
    config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(config) as drone:
        await drone.add_any_connection(f"udpin://0.0.0.0:{sitl.app_port}")
        system = await drone.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK did not discover the SITL"
        tel, action, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        pos_gen, att_gen = tel.subscribe_position_velocity_ned(), tel.subscribe_attitude_euler()
        result = {"pos_hz": await rate_hz(pos_gen, 1.0), "att_hz": await rate_hz(att_gen, 1.0)}

        await action.arm()  # raises ActionError unless ACCEPTED
        assert armed(await heartbeat(observer, armed))
        await send(off, kind, HOVER * 0.5)  # MAVSDK needs a setpoint before start()
        await asyncio.sleep(0.3)
        await off.start()
        hb = await heartbeat(observer, lambda m: custom_main(m) == OFFBOARD_MAIN)
        assert armed(hb)

        async def until(predicate, thrust: float, timeout: float) -> float:
            await send(off, kind, thrust)
            t0 = time.monotonic()
            while time.monotonic() - t0 < timeout:
                p = (await latest(pos_gen)).position
                v = (await latest(pos_gen)).velocity
                if predicate(p, v):
                    return -p.down_m
            raise AssertionError(f"{kind}: condition not reached in {timeout} s at thrust {thrust}")

        result["climbed_to_m"] = await until(lambda p, v: p.down_m < -1.5, HOVER + 0.12, 6.0)
        result["descending_from_m"] = await until(lambda p, v: v.down_m_s > 0.4, HOVER - 0.1, 4.0)
        await until(lambda p, v: p.down_m > -0.02, HOVER - 0.03, 8.0)  # touch down gently
        await off.stop()
        hb = await heartbeat(observer, lambda m: custom_main(m) != OFFBOARD_MAIN)
        assert hb.custom_mode == (4 << 16) | (3 << 24)  # stop() asks for hold
        await action.disarm()
        assert not armed(await heartbeat(observer, lambda m: not armed(m)))
        assert not (await latest(tel.subscribe_armed()))
        for gen in (pos_gen, att_gen):
            await gen.aclose()
    return result


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["attitude", "rate", "actuator"])
def test_mavsdk_flies_offboard(sitl, observer, kind):
    result = asyncio.run(asyncio.wait_for(fly(sitl, observer, kind), 60.0))
    assert result["pos_hz"] >= 10 and result["att_hz"] >= 10, result
    assert result["climbed_to_m"] > 1.5
    assert sitl.alive(), sitl.log()
