"""TelemetryState: x_p assembly, Euler-rate conversion, ODOMETRY frames, ticks, staleness."""

from __future__ import annotations

import asyncio
import logging
import math
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from quad_offboard.link import AutopilotSession, MavlinkConnection, TelemetryState, quaternion_to_euler
from quad_offboard.vehicle import euler_rates_to_body_rates
from sitl.link_peer import STATE, finish_peer, start_peer

# the link peer streams on the wall clock: alone under pytest-xdist (tests/conftest.py)
pytestmark = pytest.mark.realtime

S = STATE
PHI, THETA, PSI = S["roll"], S["pitch"], S["yaw"]
PQR = np.array([S["p"], S["q"], S["r"]])
POS = np.array([S["x"], S["y"], S["z"]])
VEL = np.array([S["vx"], S["vy"], S["vz"]])


def expected_x_p() -> np.ndarray:
    """x_p of the known state; Euler rates written out from the ZYX kinematics (independent of the app)."""
    p, q, r = PQR
    phid = p + (q * math.sin(PHI) + r * math.cos(PHI)) * math.tan(THETA)
    thetad = q * math.cos(PHI) - r * math.sin(PHI)
    psid = (q * math.sin(PHI) + r * math.cos(PHI)) / math.cos(THETA)
    return np.concatenate([POS, [PHI, THETA, PSI], VEL, [phid, thetad, psid]])


def quat_wxyz(roll: float, pitch: float, yaw: float) -> list[float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


class Feed:
    """Encodes real MAVLink frames from sysid 1 / compid 1 and hands the parsed messages over."""

    def __init__(self) -> None:
        self.enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.dec = mavlink.MAVLink(None)
        self.conn = MavlinkConnection("udpin://127.0.0.1:0")  # not opened: only its listener list is used
        self.tel = TelemetryState(self.conn, source_id=(1, 1))

    def send(self, msg, now: float | None = None) -> None:
        (parsed,) = self.dec.parse_buffer(msg.pack(self.enc))
        self.tel.handle(parsed, now=now)

    def local(self, tb: int, now: float | None = None) -> None:
        self.send(self.enc.local_position_ned_encode(tb, *POS, *VEL), now)

    def attitude(self, tb: int, now: float | None = None) -> None:
        self.send(self.enc.attitude_encode(tb, PHI, THETA, PSI, *PQR), now)


def test_x_p_from_local_position_and_attitude() -> None:
    f = Feed()
    f.local(100)
    assert f.tel.x_p is None and not f.tel.fresh()
    f.attitude(100)
    np.testing.assert_allclose(f.tel.x_p, expected_x_p(), atol=1e-6)
    # and back through the inverse map: the Euler rates reproduce the body rates
    x = f.tel.x_p
    np.testing.assert_allclose(euler_rates_to_body_rates(x[3], x[4], x[9:12]), PQR, atol=1e-6)
    assert f.tel.position_source == "LOCAL_POSITION_NED" and f.tel.attitude_source == "ATTITUDE"


def test_x_p_from_attitude_quaternion() -> None:
    f = Feed()
    f.local(5)
    f.send(f.enc.attitude_quaternion_encode(5, *quat_wxyz(PHI, THETA, PSI), *PQR))
    np.testing.assert_allclose(f.tel.x_p, expected_x_p(), atol=1e-6)
    np.testing.assert_allclose(quaternion_to_euler([1, 0, 0, 0]), [0, 0, 0], atol=1e-12)


def test_odometry_body_velocity_rotated_to_ned() -> None:
    f = Feed()
    c, s = math.cos(PSI), math.sin(PSI)
    # level attitude with yaw psi: body velocity (1, 0, 0) is NED (cos psi, sin psi, 0)
    q = quat_wxyz(0.0, 0.0, PSI)
    f.send(f.enc.odometry_encode(2_000_000, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                                 *POS, q, 1.0, 0.0, 0.0, *PQR, [math.nan] * 21, [math.nan] * 21, 0, 0, 0))
    x = f.tel.x_p
    np.testing.assert_allclose(x[6:9], [c, s, 0.0], atol=1e-6)
    np.testing.assert_allclose(x[3:6], [0.0, 0.0, PSI], atol=1e-6)
    assert f.tel.last_tick is not None and f.tel.last_tick.time_boot_ms == 2000  # ODOMETRY is a whole tick
    # twist already in LOCAL_NED is taken as is
    f.send(f.enc.odometry_encode(2_010_000, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED,
                                 *POS, q, 1.0, 0.0, 0.0, *PQR, [math.nan] * 21, [math.nan] * 21, 0, 0, 0))
    np.testing.assert_allclose(f.tel.x_p[6:9], [1.0, 0.0, 0.0], atol=1e-6)


def test_odometry_unknown_frame_rejected_and_counted(caplog: pytest.LogCaptureFixture) -> None:
    f = Feed()
    with caplog.at_level(logging.WARNING):
        for k in range(3):
            f.send(f.enc.odometry_encode(k * 1000, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_BODY_FRD,
                                         *POS, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0.0] * 21, [0.0] * 21,
                                         0, 0, 0))
    assert f.tel.x_p is None
    assert f.tel.rejected[(mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_BODY_FRD)] == 3
    warnings = [r for r in caplog.records if "ODOMETRY" in r.getMessage()]
    assert len(warnings) == 1 and "MAV_FRAME_LOCAL_NED" in warnings[0].getMessage()


def test_complete_tick_needs_equal_time_boot_ms() -> None:
    async def main() -> None:
        f = Feed()
        waiter = asyncio.ensure_future(f.tel.next_tick(timeout=2.0))
        await asyncio.sleep(0)
        f.attitude(100)
        f.local(96)  # an older position: no tick yet
        await asyncio.sleep(0)
        assert not waiter.done()
        f.local(100)
        sample = await waiter
        assert sample.time_boot_ms == 100 and sample.complete_tick
        f.local(104)
        assert f.tel.last_tick.time_boot_ms == 100
        f.attitude(104)
        assert f.tel.ticks == 2
        # lockstep: "tick after 100 arrived" is already true and returns at once
        assert (await f.tel.next_tick(timeout=0.1, after_ms=100)).time_boot_ms == 104
        with pytest.raises(asyncio.TimeoutError):
            await f.tel.next_tick(timeout=0.05, after_ms=104)

    asyncio.run(asyncio.wait_for(main(), 10))


def test_staleness_in_local_and_vehicle_time() -> None:
    f = Feed()
    f.local(1000, now=10.0)
    f.attitude(1400, now=10.0)
    ages = f.tel.ages(now=10.2)
    assert ages["LOCAL_POSITION_NED"].vehicle_s == pytest.approx(0.4)
    assert ages["ATTITUDE"].vehicle_s == pytest.approx(0.0)
    assert ages["ATTITUDE"].local_s == pytest.approx(0.2)
    assert not f.tel.fresh(0.3, now=10.2)  # position lags the vehicle clock by 0.4 s
    assert f.tel.fresh(0.5, now=10.2)
    assert not f.tel.fresh(0.5, now=10.6)  # nothing new locally for 0.6 s
    assert f.tel.age(now=10.6) == pytest.approx(0.6)


def test_landed_state() -> None:
    f = Feed()
    assert f.tel.landed_state == "undefined"
    f.send(f.enc.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_IN_AIR))
    assert f.tel.landed_state == "in_air"
    f.send(f.enc.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_ON_GROUND))
    assert f.tel.landed_state == "on_ground"


def test_other_sources_filtered() -> None:
    f = Feed()
    other = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
    (msg,) = f.dec.parse_buffer(other.attitude_encode(1, 1, 1, 1, 0, 0, 0).pack(other))
    for listener in f.conn._listeners:
        listener(msg)
    assert f.tel.counts["ATTITUDE"] == 0


# ----------------------------------------------------------------- over the wire
@pytest.mark.slow
@pytest.mark.parametrize("kind", ["local", "quat", "odometry"])
def test_telemetry_over_udp_matches_known_state(kind: str) -> None:
    async def main() -> None:
        async with MavlinkConnection.open("udpin://127.0.0.1:0") as conn:
            proc, _ = await start_peer(f"udpout:127.0.0.1:{conn.local_address[1]}", "--telemetry", kind,
                                       "--distractors", "--freeze-after", "1.0", duration=2.0)
            try:
                async with AutopilotSession(conn, timesync_hz=0) as session:
                    tel = TelemetryState(session)
                    await session.wait_autopilot(timeout=10.0)
                    first = await tel.next_tick(timeout=2.0)
                    second = await tel.next_tick(timeout=2.0)
                    assert second.time_boot_ms > first.time_boot_ms
                    np.testing.assert_allclose(second.x_p, expected_x_p(), atol=1e-5)
                    assert tel.fresh(0.3)
                    assert tel.landed_state == "on_ground"
                    # the peer freezes its telemetry at 1.0 s: detected within 0.3 s + a tick
                    while tel.fresh(0.3):
                        await asyncio.sleep(0.01)
                    stale_at = time.monotonic()
                    assert 0.3 <= stale_at - tel.sample().time_local < 0.5
                    ages = tel.ages()
                    assert min(a.local_s for n, a in ages.items() if n != "EXTENDED_SYS_STATE") > 0.3
                    assert not tel.fresh(0.3)
                    tel.close()
                await finish_peer(proc)
            finally:
                if proc.returncode is None:
                    proc.kill()
                    await proc.wait()

    asyncio.run(asyncio.wait_for(main(), 30))


def test_a_reordered_or_duplicated_state_message_never_replaces_a_newer_one() -> None:
    f = Feed()
    f.local(5000)
    f.attitude(5000)
    newest = f.tel.x_p.copy()
    f.send(f.enc.local_position_ned_encode(4996, 9.0, 9.0, 9.0, 0, 0, 0))  # late: older than 5000
    f.send(f.enc.attitude_encode(5000, 1.0, 1.0, 1.0, 0, 0, 0))          # a duplicate stamp
    np.testing.assert_array_equal(f.tel.x_p, newest)
    assert f.tel.out_of_order == 2
    f.local(5004, now=10.0)
    f.attitude(5004, now=10.0)
    assert f.tel.last_tick.time_boot_ms == 5004
    # more than a second back in the middle of a live stream is a replay: dropped
    f.local(50, now=10.004)
    assert f.tel.vehicle_time_ms == 5004 and f.tel.out_of_order == 3
    # after half a second of silence it is the autopilot rebooted: taken, the clock re-based
    f.local(50, now=10.6)
    assert f.tel.vehicle_time_ms == 50 and f.tel.out_of_order == 3


def test_a_stamp_far_ahead_of_the_vehicle_clock_is_dropped() -> None:
    f = Feed()
    f.local(5000, now=1.0)
    f.attitude(5000, now=1.0)
    f.send(f.enc.local_position_ned_encode(2**31, 9.0, 9.0, 9.0, 0, 0, 0), now=1.004)  # forged / corrupted
    assert f.tel.implausible == 1 and f.tel.vehicle_time_ms == 5000
    f.local(7000, now=1.1)  # 2 s ahead after 0.1 s: within what a fast lockstep SITL does
    assert f.tel.implausible == 1 and f.tel.vehicle_time_ms == 7000


def test_a_forged_first_stamp_does_not_become_the_vehicle_clock() -> None:
    """The first state message carries a stamp hours ahead (forged or corrupted); the true stream that
    follows confirms itself, the forged clock is discarded and ticks come from the true stream."""
    f = Feed()
    f.send(f.enc.local_position_ned_encode(10_000_000, 9.0, 9.0, 9.0, 0, 0, 0), now=1.0)
    assert f.tel.vehicle_time_ms == 10_000_000
    for k, tb in enumerate((5000, 5004, 5008)):
        f.local(tb, now=1.001 + 0.004 * k)
        f.attitude(tb, now=1.001 + 0.004 * k)
    assert f.tel.vehicle_time_ms == 5008 and f.tel.last_tick.time_boot_ms == 5008
    assert f.tel.x_p[0] != 9.0


def test_a_replayed_state_far_behind_the_vehicle_clock_is_dropped() -> None:
    """Newer than the position held but 200 ms behind the attitude stream: a stale queue or a replay."""
    f = Feed()
    f.local(5000, now=1.0)
    f.attitude(5000, now=1.0)
    f.attitude(5400, now=1.4)
    before = f.tel.out_of_order
    f.send(f.enc.local_position_ned_encode(5200, 9.0, 9.0, 9.0, 0, 0, 0), now=1.401)
    assert f.tel.out_of_order == before + 1 and f.tel.x_p[0] != 9.0
    f.local(5396, now=1.402)  # an estimator's position trailing its attitude by a few ms: taken
    assert f.tel.out_of_order == before + 1


# ------------------------------------------------------------- the float intake
def test_float_helpers_equal_the_vehicle_functions_bit_for_bit() -> None:
    """The intake works on floats; its Euler angles, Euler rates and rotated velocity must be exactly what
    the array functions of the vehicle give (the lockstep flights are compared bit for bit)."""
    from quad_offboard.link.samples import body_to_ned, euler_from_quaternion, euler_rates
    from quad_offboard.vehicle import body_rates_to_euler_rates, rotation_matrix

    rng = np.random.default_rng(7)
    for _ in range(3000):
        phi, theta, psi = (float(v) for v in rng.uniform(-3.2, 3.2, 3) * rng.choice([1e-3, 0.3, 1.0]))
        theta /= 2.0
        pqr = rng.normal(size=3) * rng.choice([1e-3, 1.0, 30.0])
        v = rng.normal(size=3) * rng.choice([1e-3, 1.0, 300.0])
        assert euler_rates(phi, theta, *pqr.tolist()) == tuple(body_rates_to_euler_rates(
            np.float64(phi), np.float64(theta), pqr).tolist())
        assert body_to_ned(phi, theta, psi, tuple(v.tolist())) == tuple((rotation_matrix(
            *np.array([phi, theta, psi])) @ v).tolist())
        q = rng.normal(size=4).tolist()
        assert euler_from_quaternion(*q) == tuple(quaternion_to_euler(q).tolist())


def _odometry(f: Feed, tb: int, pos=POS, vel=VEL, q=(1.0, 0.0, 0.0, 0.0), rates=PQR):
    return f.enc.odometry_encode(tb * 1000, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, *pos,
                                 list(q), *vel, *rates, [0.0] * 21, [0.0] * 21, 0, 0, 0)


@pytest.mark.parametrize("field,value,reason", [
    ("x", math.nan, "non-finite value"), ("y", math.inf, "non-finite value"), ("z", 2e6, "absurd value"),
    ("vx", -1.5e3, "absurd value"), ("vz", -math.inf, "non-finite value"), ("q", (0.3, 0.0, 0.0, 0.0),
    "bad quaternion"), ("q", (math.nan, 0.0, 0.0, 1.0), "bad quaternion"), ("q", (1.0, 2.5, 0.0, 0.0),
    "bad quaternion"), ("p", 101.0, "absurd value"), ("r", math.nan, "non-finite value"),
    ("x", 1e6, None), ("vy", -1e3, None), ("q", (0.5, 0.0, 0.0, 0.0), None), ("q", (0.0, 0.0, 0.0, 2.0), None),
    ("q", (1.0, 1.0, 0.0, 0.0), None), ("p", -100.0, None),
])
def test_odometry_range_checks_drop_what_they_should_and_only_that(field: str, value, reason: str | None) -> None:
    """The quick in-range test of a state message decides as the value-by-value check does, at the
    limits too, and a rejection is counted under the same reason."""
    f = Feed()
    f.send(_odometry(f, 1000), now=1.0)
    pos, vel, q, rates = list(POS), list(VEL), (1.0, 0.0, 0.0, 0.0), list(PQR)
    if field in "xyz":
        pos["xyz".index(field)] = value
    elif field in ("vx", "vy", "vz"):
        vel[("vx", "vy", "vz").index(field)] = value
    elif field == "q":
        q = value
    else:
        rates["pqr".index(field)] = value
    f.send(_odometry(f, 1004, pos, vel, q, rates), now=1.004)
    # float32 on the wire: the limits are exact in float32
    if reason is None:
        assert sum(f.tel.rejected.values()) == 0 and f.tel.last_tick.time_boot_ms == 1004
    else:
        assert dict(f.tel.rejected) == {f"ODOMETRY {reason}": 1} and f.tel.last_tick.time_boot_ms == 1000


def test_every_tick_wait_fails_at_its_own_deadline_and_a_tick_in_time_is_returned() -> None:
    """Waits of different timeouts at once (one timer serves them all): each fails no earlier than its
    own deadline, in deadline order, and a wait answered by a tick in time still gets the tick."""
    async def main() -> None:
        f = Feed()
        loop = asyncio.get_running_loop()
        failed: list[tuple[float, float]] = []

        async def wait(timeout: float) -> None:
            start = loop.time()
            with pytest.raises(TimeoutError, match=f"timed out after {timeout:g} s"):
                await f.tel.next_tick(timeout=timeout, after_ms=10_000)
            failed.append((timeout, loop.time() - start))

        late = [asyncio.ensure_future(wait(t)) for t in (0.06, 0.02, 0.04)]
        answered = asyncio.ensure_future(f.tel.next_tick(timeout=0.5))
        await asyncio.sleep(0)
        f.local(100)
        f.attitude(100)
        assert (await answered).time_boot_ms == 100
        await asyncio.gather(*late)
        assert [t for t, _ in failed] == [0.02, 0.04, 0.06]
        assert all(elapsed >= t - 1e-3 for t, elapsed in failed)  # the loop fires a timer within its clock resolution
        for _ in range(3):  # waits after the timer has fired for others: armed again each time
            await wait(0.01)
        assert not f.tel._tick_waiters

    asyncio.run(main())
