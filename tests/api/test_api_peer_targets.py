"""A ground station steers the vehicle: SET_POSITION_TARGET_LOCAL_NED from a pymavlink peer (a real socket
on loopback) to the app's target link, during an API flight on the bundled SITL in lockstep. Targets from
the allowed system are flown; from another system, non-finite or outside the geofence they are refused
with a STATUSTEXT and change nothing."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from quad_offboard.api import connect, run  # noqa: E402
from quad_offboard.api.peer import POS_IGNORE, VEL_IGNORE  # noqa: E402
from quad_offboard.service.sitl_process import free_udp_port, running_sitl  # noqa: E402

#: position + yaw used; velocity, acceleration, yaw rate ignored
MASK = VEL_IGNORE | (0b111 << 6) | (1 << 11)


def send_target(gcs, x: float, y: float, z: float, yaw: float = 0.0) -> None:
    gcs.mav.set_position_target_local_ned_send(0, 1, 191, 1, MASK, x, y, z, 0, 0, 0, 0, 0, 0, yaw, 0)


async def statustext(gcs, flight_wait, timeout_s: float = 3.0) -> str:
    """The next STATUSTEXT on the ground station's socket (flight time *timeout_s* at most)."""
    for _ in range(int(timeout_s / 0.05)):
        msg = gcs.recv_match(type="STATUSTEXT", blocking=False)
        if msg is not None:
            return msg.text
        await flight_wait(0.05)
    pytest.fail("no STATUSTEXT")


@pytest.mark.slow
def test_ground_station_targets_allowed_and_refused(tmp_path: Path) -> None:
    port = free_udp_port()

    async def main(url: str) -> dict:
        async with connect(url, lockstep=True, target_systems=(255,), target_link=f"udpin://127.0.0.1:{port}",
                           log_dir=tmp_path / "log", quiet=True) as vehicle:
            await vehicle.takeoff(2.5)
            gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)
            others = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=77, source_component=190)
            try:
                send_target(gcs, 1.0, 0.5, -2.5, math.radians(30.0))
                for _ in range(400):  # flown: the reference replanned, the vehicle there
                    await vehicle.sleep(0.05)
                    if np.linalg.norm(vehicle.position - [1.0, 0.5, -2.5]) < 0.03 and abs(vehicle.yaw_deg - 30) < 1:
                        break
                else:
                    pytest.fail(f"target not reached: at {vehicle.position}")
                texts = {}
                send_target(others, 3.0, 0.0, -2.5)
                texts["other system"] = await statustext(others, vehicle.sleep)
                send_target(gcs, float("nan"), 0.0, -2.5)
                texts["nan"] = await statustext(gcs, vehicle.sleep)
                send_target(gcs, 30.0, 0.0, -2.5)
                texts["geofence"] = await statustext(gcs, vehicle.sleep)
                gcs.mav.set_position_target_local_ned_send(0, 1, 191, 1, POS_IGNORE | MASK, 0, 0, 0, 0, 0, 0, 0, 0,
                                                           0, 0, 0)
                texts["no position"] = await statustext(gcs, vehicle.sleep)
                await vehicle.sleep(2.0)
                texts["position"] = vehicle.position.tolist()
                texts["accepted"] = vehicle.peer_targets.accepted
                await vehicle.land()
            finally:
                gcs.close()
                others.close()
        return texts

    with running_sitl(None, lockstep=True, log_path=tmp_path / "sitl.log") as sitl:
        texts = run(main(sitl.url))
    assert texts["other system"] == "target refused: system 77 not allowed"
    assert texts["nan"] == "target refused: not finite"
    assert texts["geofence"] == "target refused: outside the geofence"
    assert texts["no position"] == "target refused: no position in type_mask"
    assert texts["accepted"] == 1
    np.testing.assert_allclose(texts["position"], [1.0, 0.5, -2.5], atol=0.03)  # nothing refused moved it


@pytest.mark.slow
def test_with_signing_required_only_signed_targets_are_flown(tmp_path: Path) -> None:
    from quad_offboard.link.signing import generate_key, load_key

    key_file = generate_key(tmp_path / "signing.key")
    key = load_key(key_file)
    port = free_udp_port()

    async def main(url: str) -> dict:
        async with connect(url, lockstep=True, signing_key=key_file, require_signing=True, target_systems=(255,),
                           target_link=f"udpin://127.0.0.1:{port}", log_dir=tmp_path / "log", quiet=True) as vehicle:
            await vehicle.takeoff(2.5)
            start = vehicle.position.copy()
            unsigned = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                                  source_component=190)
            signed = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=191)
            signed.setup_signing(key, sign_outgoing=True)
            try:
                send_target(unsigned, 1.5, 0.0, -2.5)
                await vehicle.sleep(3.0)
                out = {"after unsigned": (vehicle.position - start).tolist(),
                       "accepted after unsigned": vehicle.peer_targets.accepted}
                send_target(signed, 1.5, 0.0, -2.5)
                for _ in range(200):
                    await vehicle.sleep(0.05)
                    if abs(vehicle.position[0] - 1.5) < 0.03:
                        break
                out["after signed"] = vehicle.position.tolist()
                out["accepted"] = vehicle.peer_targets.accepted
                await vehicle.land()
            finally:
                unsigned.close()
                signed.close()
        return out

    with running_sitl(None, lockstep=True, extra=("--signing-key", str(key_file), "--require-signing"),
                      log_path=tmp_path / "sitl.log") as sitl:
        out = run(main(sitl.url))
    assert out["accepted after unsigned"] == 0
    np.testing.assert_allclose(out["after unsigned"], 0.0, atol=0.02)  # the unsigned target moved nothing
    assert out["accepted"] == 1
    np.testing.assert_allclose(out["after signed"], [1.5, 0.0, -2.5], atol=0.03)
