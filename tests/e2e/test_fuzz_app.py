"""App-end fuzzing over real processes (quad-sitl -> quad-offboard impair --hostile -> quad-offboard fly):
a flood of hostile datagrams from the autopilot's own address changes nothing in a lockstep flight, every
kind is rejected and counted, no setpoint that leaves fly is non-finite. bench/fuzz_app.py runs the same
with >= 100,000 datagrams and in real time."""

from __future__ import annotations

import pytest

from quad_offboard.link.hostile import KINDS, HostileFrames, setpoint_is_finite
from quad_offboard.service.faults import FaultCell, fly_through_impairment


def test_hostile_frames_cover_every_kind_reproducibly():
    a, b = HostileFrames(seed=3), HostileFrames(seed=3)
    drawn = [a.draw() for _ in range(500)]
    assert drawn == [b.draw() for _ in range(500)]
    assert set(a.sent) == set(KINDS) and all(n > 0 for n in a.sent.values())
    assert max(len(d) for _, d in drawn) > 1000  # oversized datagrams are among them


def test_setpoint_check_sees_a_nan():
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None)
    good = mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1, 0, 0, 0], 0.1, 0.2, 0.3, 0.5)
    bad = mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1, 0, 0, 0], 0.1, float("nan"), 0.3, 0.5)
    assert setpoint_is_finite(good) is True and setpoint_is_finite(bad) is False
    assert setpoint_is_finite(mav.heartbeat_encode(0, 0, 0, 0, 0)) is None


@pytest.mark.slow
def test_a_hostile_flood_changes_nothing_in_a_lockstep_flight(tmp_path):
    cell = dict(lockstep=True, duration_s=6.0, controller="recommended")
    clean = fly_through_impairment(FaultCell(**cell), tmp_path / "clean")
    flood = fly_through_impairment(FaultCell(**cell, hostile=1.0), tmp_path / "flood")
    assert clean.exit_code == 0 and flood.exit_code == 0, flood.message
    assert flood.completed and not flood.crashed and flood.rows_lost == 0
    # nothing hostile reached the controller: the same flight to the last digit
    assert flood.rms_error_last4s_m == clean.rms_error_last4s_m
    assert flood.metrics["max_error_m"] == clean.metrics["max_error_m"]
    sent = flood.relay["hostile_sent"]
    assert sum(sent.values()) > 1000 and all(sent[k] > 0 for k in KINDS), sent
    assert flood.relay["setpoints_checked"] > 1000 and flood.relay["nonfinite_setpoints"] == 0
    rej = flood.rejected
    assert rej["undecodable"] >= sent["random"] // 2 + sent["bad_crc"] // 2, rej
    assert rej["other_system"] >= sent["second_autopilot"] // 2, rej
    assert rej["state_out_of_order"] - clean.rejected["state_out_of_order"] >= sent["stale_state"] // 2, rej
    assert rej["state_time_implausible"] >= sent["future_state"] // 2, rej
    assert sum(v for k, v in rej.items() if k.startswith("state ") and ("value" in k or "quaternion" in k)) \
        >= sent["absurd_state"] // 2, rej


@pytest.mark.slow
def test_two_autopilots_on_the_link_are_refused_until_one_is_chosen(tmp_path):
    """The flood's second autopilot (sysid 2) answers too: without --target-system fly must not pick one."""
    r = fly_through_impairment(FaultCell(lockstep=True, duration_s=2.0, hostile=0.5), tmp_path / "a",
                               extra_fly_args=())
    assert r.exit_code == 0, r.message  # --target-system 1 (fly_through_impairment adds it with a flood)
    import subprocess
    import sys

    from quad_offboard.service.sitl_process import free_udp_port, start_sitl

    app, relay_port = free_udp_port(), free_udp_port()
    relay = subprocess.Popen([sys.executable, "-m", "quad_offboard", "impair", "--listen", str(relay_port),
                              "--to", str(app), "--hostile", "3"], stdout=subprocess.PIPE, text=True,
                             stderr=subprocess.DEVNULL)
    sitl = None
    try:
        assert relay.stdout.readline().startswith("impair ready")
        sitl = start_sitl("circle", lockstep=False, app_port=relay_port, log_path=tmp_path / "sitl.log")
        fly = subprocess.run([sys.executable, "-m", "quad_offboard", "fly", "--connect", f"udpin://127.0.0.1:{app}",
                              "--scenario", "circle", "--headless", "--controller", "fixed"],
                             capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    finally:
        if sitl is not None:
            sitl.stop()
        relay.terminate()
        relay.wait(10)
    assert fly.returncode == 2, fly.stderr[-2000:]
    assert "more than one autopilot" in fly.stderr and "--target-system" in fly.stderr, fly.stderr[-2000:]
