"""Bad input against the SITL subprocess: random bytes, truncated frames, bad CRCs, unknown message
ids, wrong targets, NaN/Inf/out-of-range setpoints and a datagram flood. The SITL must keep running,
count what it refused (SITL_BAD_FRAMES, SITL_REJ_CNT), not treat a rejected setpoint as proof of life,
and still serve a MAVSDK client afterwards. Bounded in count (seeded) and in time."""

from __future__ import annotations

import asyncio
import math
import random
import socket
import time

import pytest
from _sitl_harness import Client, armed, param_int, run_sitl
from pymavlink.dialects.v20 import ardupilotmega as mavlink

# the SITL on the wall clock, then MAVSDK: alone under pytest-xdist (tests/conftest.py)
pytestmark = pytest.mark.realtime

M = mavlink
N_GARBAGE = 300
FLOOD_S = 1.0


def frames(enc: mavlink.MAVLink) -> list[bytes]:
    """A few valid, harmless frames to mutilate (they also reach the SITL intact when glued)."""
    return [bytes(m.pack(enc)) for m in (
        enc.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0),
        enc.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                0, 0, 0, 0, 0, 0),
        enc.timesync_encode(0, 12345),
        enc.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1),
    )]


def garbage(rng: random.Random, enc: mavlink.MAVLink) -> list[bytes]:
    good = frames(enc)
    out: list[bytes] = []
    for i in range(N_GARBAGE):
        kind = i % 5
        f = bytearray(rng.choice(good))
        if kind == 0:  # random bytes, sometimes starting with a MAVLink marker
            out.append(bytes([rng.choice([0xFD, 0xFE, rng.randrange(256)])])
                       + rng.randbytes(rng.randrange(0, 300)))
        elif kind == 1:  # truncated frame
            out.append(bytes(f[:rng.randrange(1, len(f) - 1)]))
        elif kind == 2:  # bad CRC / corrupted payload
            j = rng.randrange(10, len(f))
            f[j] ^= 1 + rng.randrange(255)
            out.append(bytes(f))
        elif kind == 3:  # unknown message id (MAVLink 2: 3 id bytes at offset 7)
            f[7:10] = (0xABCDE + i).to_bytes(3, "little")
            out.append(bytes(f))
        else:  # several frames glued, one corrupted in the middle
            g = bytearray(rng.choice(good))
            g[len(g) // 2] ^= 0xFF
            out.append(bytes(rng.choice(good)) + bytes(g) + bytes(rng.choice(good)))
    return out


def bad_setpoints(enc: mavlink.MAVLink) -> list[mavlink.MAVLink_message]:
    nan, inf = math.nan, math.inf
    return [
        enc.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, nan),
        enc.set_attitude_target_encode(0, 1, 1, 7, [inf, 0, 0, 0], 0, 0, 0, 0.5),
        enc.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 5.0),
        enc.set_attitude_target_encode(0, 1, 1, 7, [0, 0, 0, 0], 0, 0, 0, 0.5),
        enc.set_attitude_target_encode(0, 1, 1, 128, [0, 0, 0, 0], nan, 0, 0, 0.5),
        enc.set_attitude_target_encode(0, 1, 1, 128, [0, 0, 0, 0], 1e3, 0, 0, 0.5),
        enc.set_position_target_local_ned_encode(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, nan, 0, -2,
                                                 0, 0, 0, 0, 0, 0, 0, 0),
        enc.set_position_target_local_ned_encode(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0,
                                                 inf, 0, 0, 0, 0, 0, 0, 0),
        enc.set_actuator_control_target_encode(0, 0, 1, 1, [0, 0, 0, 3.0, 0, 0, 0, 0]),
        enc.set_actuator_control_target_encode(0, 0, 1, 1, [nan, 0, 0, 0.5, 0, 0, 0, 0]),
    ]


@pytest.mark.slow
def test_sitl_survives_bad_input_and_still_serves_mavsdk():
    rng = random.Random(20260613)
    with run_sitl() as sitl:
        gcs = Client(sitl.gcs_port)
        target = ("127.0.0.1", sitl.ports["offboard"][0])
        enc = mavlink.MAVLink(None, srcSystem=200, srcComponent=190)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        try:
            for d in garbage(rng, enc):
                sock.sendto(d, target)
            # commands for other targets: no effect, no ACK
            for sysid, compid in ((7, 1), (1, 99), (255, 0)):
                sock.sendto(bytes(enc.command_long_encode(sysid, compid, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                          1, 21196, 0, 0, 0, 0, 0).pack(enc)), target)
            # invalid setpoints: all rejected and counted, none is proof of life
            bad = bad_setpoints(enc)
            t_end, n_bad_sent = time.monotonic() + 0.6, 0
            while time.monotonic() < t_end:
                for m in bad:
                    sock.sendto(bytes(m.pack(enc)), target)
                    n_bad_sent += 1
                time.sleep(0.05)
            time.sleep(0.2)  # let the SITL read what is queued before counting
            bad_before_flood = param_int(gcs.param_get("SITL_BAD_FRAMES"))
            # flood: as many heartbeats and random datagrams as we can send for FLOOD_S
            hb = bytes(frames(enc)[0])
            t_end, n_flood = time.monotonic() + FLOOD_S, 0
            while time.monotonic() < t_end:
                for _ in range(100):
                    sock.sendto(hb if n_flood % 2 else rng.randbytes(64), target)
                    n_flood += 1
        finally:
            sock.close()
        time.sleep(0.5)
        assert sitl.alive(), sitl.log()
        hb = gcs.wait_heartbeat()
        assert not armed(hb), "a command for another target armed the vehicle"
        rejected = param_int(gcs.param_get("SITL_REJ_CNT"))
        # UDP may drop datagrams when the socket buffer overflows, so count bounds, not an exact figure
        assert 2 * len(bad) <= rejected <= n_bad_sent, (rejected, n_bad_sent)
        assert bad_before_flood >= N_GARBAGE * 0.8
        bad_after_flood = param_int(gcs.param_get("SITL_BAD_FRAMES"))
        # the SITL read the flood (its random half shows as bad frames) and still answers
        assert bad_after_flood > bad_before_flood, (bad_before_flood, bad_after_flood, n_flood)
        gcs.drain()
        gcs.conn.mav.send(gcs.mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, math.nan))
        text = gcs.recv("STATUSTEXT", timeout=3.0, condition=lambda m: "rejected" in m.text)
        assert f"({rejected + 1} so far)" in text.text  # first 50-char chunk of the text
        # only rejected setpoints have arrived: no live stream, so armed OFFBOARD is refused
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert gcs.set_mode_px4(6, armed=True) == M.MAV_RESULT_TEMPORARILY_REJECTED
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
        gcs.close()
        asyncio.run(asyncio.wait_for(mavsdk_still_works(sitl.app_port), 30.0))
        assert sitl.alive()


async def mavsdk_still_works(port: int) -> None:
    mavsdk = pytest.importorskip("mavsdk.asyncio")
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    config = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.COMPANION_COMPUTER)
    async with mavsdk.Mavsdk(config) as drone:
        await drone.add_any_connection(f"udpin://0.0.0.0:{port}")
        system = await drone.first_autopilot(timeout_s=10.0)
        assert system is not None
        tel, action = TelemetryAsync(system), ActionAsync(system)
        gen = tel.subscribe_position_velocity_ned()
        pv = await asyncio.wait_for(gen.__anext__(), 3.0)
        assert abs(pv.position.down_m) < 0.01
        await action.arm()
        await action.disarm()
        await gen.aclose()
