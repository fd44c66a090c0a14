"""The link impairment relay (quad_offboard/link/impair.py, ``quad-offboard impair``): the pure model,
and flights through it between real ``quad-sitl`` and ``quad-offboard fly`` processes on loopback."""

from __future__ import annotations

import random

import pytest

from quad_offboard.link.impair import DirectionStats, Impairment, _Held, parse_blackouts, plan
from quad_offboard.service.faults import FaultCell, fly_through_impairment


def run_model(imp: Impairment, n: int = 20000, seed: int = 3) -> tuple[DirectionStats, list[bytes]]:
    rng, stats, held = random.Random(seed), DirectionStats(), _Held()
    out: list[tuple[float, int, bytes]] = []
    for k in range(n):
        t = k * 0.004
        for delay, d in plan(k.to_bytes(4, "big") + b"payload", t, imp, rng, stats, held):
            out.append((t + delay, len(out), d))
    out.sort()
    return stats, [d for _, _, d in out]


def test_the_model_drops_duplicates_corrupts_reorders_and_blacks_out_as_asked():
    stats, got = run_model(Impairment(drop=0.05, duplicate=0.02, corrupt=0.01, reorder=0.03,
                                      blackouts=((10.0, 2.0),)))
    in_window = 500  # 2 s at 250 Hz
    assert stats.blacked_out == in_window
    rest = 20000 - in_window
    assert stats.dropped == pytest.approx(0.05 * rest, rel=0.15)
    assert stats.duplicated == pytest.approx(0.02 * rest * 0.95, rel=0.2)
    assert stats.corrupted == pytest.approx(0.01 * rest * 0.95, rel=0.25)
    assert stats.reordered == pytest.approx(0.03 * rest * 0.95, rel=0.2)
    seqs = [int.from_bytes(d[:4], "big") for d in got if d[4:] == b"payload"]
    assert sum(1 for a, b in zip(seqs, seqs[1:]) if b < a) >= stats.reordered * 0.9
    assert sum(1 for d in got if d[4:] != b"payload" or len(d) != 11) <= stats.corrupted


def test_jitter_larger_than_the_spacing_reorders_and_delay_is_never_negative():
    stats, _ = run_model(Impairment(delay_ms=20.0, jitter_ms=30.0), n=2000)
    rng, held = random.Random(1), _Held()
    delays = [plan(b"x", 0.0, Impairment(delay_ms=20.0, jitter_ms=30.0), rng, DirectionStats(), held)[0][0]
              for _ in range(2000)]
    assert min(delays) == 0.0 and max(delays) <= 0.050 and stats.delivered == 2000


def test_bad_impairments_are_refused_with_the_reason():
    with pytest.raises(ValueError, match="probability"):
        Impairment(drop=1.5)
    with pytest.raises(ValueError, match="START:DURATION"):
        parse_blackouts(["5"])
    assert parse_blackouts(["5:0.5", "12:2"]) == ((5.0, 0.5), (12.0, 2.0))


@pytest.mark.slow
def test_lockstep_flight_through_10_percent_loss_both_ways_completes_with_no_row_lost(tmp_path):
    clean = fly_through_impairment(FaultCell(lockstep=True, scenario="circle", duration_s=8), tmp_path / "clean")
    r = fly_through_impairment(FaultCell(drop=0.10, lockstep=True, scenario="circle", duration_s=8),
                               tmp_path / "lossy")
    assert r.exit_code == 0 and r.completed and r.failsafe is None, r.message
    assert r.rows_lost == 0 and r.rows == r.ticks == clean.ticks > 1900
    assert r.relay["up"]["dropped"] > 50 and r.relay["down"]["dropped"] > 50
    # lockstep: every lost datagram is recovered by a resend, so loss costs wall time, not one bit of
    # the flight: the same figures as without loss
    assert r.rms_error_last4s_m == clean.rms_error_last4s_m


@pytest.mark.realtime
@pytest.mark.slow
def test_a_2_s_blackout_in_real_time_fails_safe_and_keeps_every_log_row(tmp_path):
    r = fly_through_impairment(FaultCell(blackouts=((6.0, 2.0),), scenario="circle", duration_s=12,
                                         controller="fixed"), tmp_path)
    assert r.exit_code in (3, 4), r.message  # telemetry timeout: hold commanded (confirmed or not)
    assert r.failsafe is not None and r.failsafe.startswith("telemetry"), r.failsafe
    assert r.rows_lost == 0 and r.relay["down"]["blacked_out"] > 0


def test_lockstep_blackouts_are_checked_and_known_in_scenario_time():
    from quad_offboard.config import ConfigError
    from sitl.config import LockstepConfig

    ls = LockstepConfig(blackouts_s=((6.0, 0.5),))
    assert not ls.in_blackout(None) and not ls.in_blackout(5.999)
    assert ls.in_blackout(6.0) and ls.in_blackout(6.49) and not ls.in_blackout(6.5)
    with pytest.raises(ConfigError, match="duration > 0"):
        LockstepConfig(blackouts_s=((6.0, 0.0),))


@pytest.mark.slow
def test_lockstep_blackout_counted_in_simulated_time_fails_safe(tmp_path):
    """A 0.5 s blackout in simulated time (quad-sitl --lockstep-blackout 6:0.5): the vehicle flies on by
    itself for 125 ticks; fly sees the gap in the tick stamps, fails safe on its telemetry timeout (0.3 s)
    and lands; a 0.2 s one is within the timeout and the flight completes. In wall time the same blackout
    changed nothing in lockstep (the SITL waited)."""
    short = fly_through_impairment(FaultCell(blackouts=((6.0, 0.2),), lockstep=True, scenario="circle",
                                             duration_s=8, controller="fixed"), tmp_path / "short")
    assert short.exit_code == 0 and short.completed and short.failsafe is None, short.message
    long = fly_through_impairment(FaultCell(blackouts=((6.0, 0.5),), lockstep=True, scenario="circle",
                                            duration_s=8, controller="fixed"), tmp_path / "long")
    assert long.exit_code == 3, long.message
    assert long.failsafe is not None and "tick stream (simulated time) none for 0.500 s" in long.failsafe
    assert long.ended_safe and long.rows_lost == 0 and not long.crashed
    log = (tmp_path / "long" / "sitl.log").read_text()
    assert "link back at scenario t=6.504 s after 125 ticks without it" in log
