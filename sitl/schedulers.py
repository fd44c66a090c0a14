"""The two ways simulated time advances, apart from what a tick does (:meth:`sitl.runner.Sitl.advance`).

* **Real time** (:func:`run_realtime`): tick k is due at wall time ``start + k T / speed`` (a drift-free
  schedule: the due time is computed from k, never accumulated), so ``--speed X`` free-runs X times
  faster than the wall clock. If the loop falls more than :data:`MAX_LAG_S` behind (an overloaded
  machine), the schedule is re-anchored and the overrun counted instead of bursting ticks.
* **Lockstep** (:func:`run_lockstep`, :func:`lockstep_admits`, :func:`lockstep_advance`): time advances
  one period per valid setpoint from the controlling client; the contract is docs/lockstep.md.

Between ticks both loops sleep in ``select`` (:meth:`Sitl.poll`) until a datagram arrives or the next
deadline (microsecond timeouts: no spinning).
"""

from __future__ import annotations

import gc
import logging
import math
import os
import time
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

if TYPE_CHECKING:
    from sitl.runner import LinkState, Sitl

log = logging.getLogger("sitl")
#: Re-anchor the real-time schedule when this far behind (s of wall time).
MAX_LAG_S = 0.5
#: Lockstep: a stale setpoint of the controlling client repeats the tick burst at most this often (wall s).
REPEAT_BURST_MIN_S = 0.01
#: Ticks kept for the pacing percentile.
PACING_WINDOW = 100_000


def freeze_gc() -> None:
    """Start-up is over: move its objects out of the collector's sight (``gc.freeze``), so a full
    collection in the loop walks only what the loop made (milliseconds otherwise: a late tick)."""
    gc.collect()
    gc.freeze()


def realtime_priority(priority: int) -> None:
    """SCHED_FIFO at *priority* (0: leave the scheduling alone); a refusal is logged, not fatal."""
    if priority <= 0:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        log.info("simulation loop SCHED_FIFO priority %d", priority)
    except (AttributeError, OSError, ValueError) as exc:
        log.warning("SCHED_FIFO priority %d refused (%s): ordinary scheduling", priority, exc)


@dataclass
class PacingStats:
    """How well the real-time loop kept its schedule (lateness of tick starts, wall seconds; the
    percentile is over the last :data:`PACING_WINDOW` ticks)."""

    ticks: int = 0
    late_sum_s: float = 0.0
    late_max_s: float = 0.0
    overruns: int = 0
    recent: deque = field(default_factory=lambda: deque(maxlen=PACING_WINDOW))

    def record(self, late_s: float) -> None:
        self.ticks += 1
        self.late_sum_s += late_s
        self.late_max_s = max(self.late_max_s, late_s)
        self.recent.append(late_s)

    @property
    def late_mean_s(self) -> float:
        return self.late_sum_s / self.ticks if self.ticks else 0.0

    @property
    def late_p99_s(self) -> float:
        return float(np.percentile(np.asarray(self.recent), 99)) if self.recent else 0.0


@dataclass
class LockstepState:
    """The lockstep clock's bookkeeping: the controlling client (link name, address) and when it was
    last heard (wall s), counters of stale setpoints, advances and repeated bursts, the keep-alive."""

    controller: tuple[str, tuple[str, int]] | None = None
    controller_heard: float = 0.0
    stale: int = 0
    advances: int = 0
    keepalive_due: float = 0.0
    repeats: int = 0
    repeated_at: float = -math.inf
    #: ticks simulated inside link blackouts (LockstepConfig.blackouts_s)
    blackout_ticks: int = 0


def run_realtime(sitl: Sitl, duration_s: float | None = None) -> None:
    """Tick k at ``start + k T / speed`` until ``sitl.running`` is cleared or *duration_s* has passed."""
    period_wall = sitl.period_us / 1e6 / sitl.cfg.speed
    sitl.send_heartbeat()
    end_us = None if duration_s is None else int(round(duration_s * 1e6))
    # tick 0 before the schedule is anchored: the first call of the compiled paths may compile or load
    # them (tens of ms), which would otherwise count as lateness and be caught up in a burst
    sitl.advance()
    sitl.send_due_streams()
    freeze_gc()
    realtime_priority(sitl.cfg.rt_priority)  # after the first tick: compiling stays ordinary
    start = time.monotonic() - period_wall
    sitl.wall_start = sitl.tick_wall = start
    pacing = sitl.pacing
    k = 1
    while sitl.running and (end_us is None or sitl.time_us < end_us):
        due = start + k * period_wall
        now = time.monotonic()
        if now >= due:
            late = now - due
            if late > MAX_LAG_S:
                pacing.overruns += 1
                log.warning("real-time loop %.2f s behind schedule: re-anchoring (overrun %d)", late,
                            pacing.overruns)
                start = now - k * period_wall
                late = 0.0
            pacing.record(late)
            sitl.advance()
            sitl.tick_wall = time.monotonic()
            sitl.send_due_streams()
            k += 1
            if sitl.tick_wall >= start + k * period_wall:
                sitl.poll(0.0)  # behind: serve the sockets between back-to-back ticks
            continue
        sitl.poll(min(due - now, 0.1))


def run_lockstep(sitl: Sitl, duration_s: float | None = None) -> None:
    """Serve datagrams (each valid setpoint of the controlling client advances one tick, in the
    handlers); keep the clients alive with heartbeats and the tick burst; release a silent controller."""
    st = sitl.ls
    keepalive = sitl.cfg.lockstep.keepalive_s
    end_us = None if duration_s is None else int(round(duration_s * 1e6))
    spin = sitl.cfg.lockstep.spin_budget_s
    freeze_gc()
    realtime_priority(sitl.cfg.rt_priority)
    sitl.send_heartbeat()
    sitl.send_due_streams(with_burst=True)
    st.keepalive_due = time.monotonic() + keepalive
    blacked_out = False
    while sitl.running:
        if end_us is not None and sitl.time_us >= end_us:
            break
        if sitl.cfg.lockstep.in_blackout(sitl.vehicle.scenario_time):
            # the link is down: the simulation goes on by itself, tick by tick, sending nothing and
            # dropping what arrives (on_setpoint), so the clients see a gap of simulated time
            if not blacked_out:
                blacked_out = True
                log.info("lockstep: link blackout from scenario t=%.3f s", sitl.vehicle.scenario_time)
                for ls in sitl.links:
                    ls.link.muted = True
            sitl.advance()
            st.blackout_ticks += 1
            sitl.poll(0.0)
            continue
        if blacked_out:
            blacked_out = False
            for ls in sitl.links:
                ls.link.muted = False
            log.info("lockstep: link back at scenario t=%.3f s after %d ticks without it",
                     sitl.vehicle.scenario_time, st.blackout_ticks)
            sitl.send_heartbeat()
            sitl.send_due_streams(with_burst=True)
        now = time.monotonic()
        if now >= st.keepalive_due:
            sitl.send_heartbeat()
            sitl.send_burst()
            st.keepalive_due = now + keepalive
            if st.controller is not None and now - st.controller_heard > sitl.cfg.lockstep.release_s:
                log.info("lockstep: controlling client %s released (silent)", st.controller)
                st.controller = None
                for ls in sitl.links:
                    ls.bursts = True
        elif now - sitl.hb_wall >= keepalive:
            sitl.send_heartbeat()  # a slow client (e.g. 20 Hz setpoints) must not lose the vehicle
        sitl.poll(min(st.keepalive_due - now, sitl.hb_wall + keepalive - now, 0.2), spin)


def lockstep_admits(sitl: Sitl, ls: LinkState, msg: mavlink.MAVLink_message, key: tuple[str, tuple[str, int]]) -> bool:
    """Whether a setpoint from *key* may be flown: not while another client controls the clock, not
    when stamped for an older tick (stale: counted; from the controller, the tick burst is repeated)."""
    st = sitl.ls
    if sitl.cfg.lockstep.in_blackout(sitl.vehicle.scenario_time):
        return False  # the link is down: lost on the way
    now = time.monotonic()
    if st.controller is not None and st.controller != key and now - st.controller_heard > sitl.cfg.lockstep.release_s:
        log.info("lockstep: controlling client %s released (silent)", st.controller)
        st.controller = None
    if st.controller is not None and st.controller != key:
        _stale(sitl)
        return False
    in_us = msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET"
    stamp = msg.time_usec if in_us else msg.time_boot_ms
    current = sitl.time_us if in_us else sitl.time_us // 1000
    if 0 < stamp < current:
        _stale(sitl)
        if st.controller == key:
            _repeat_burst(sitl, ls)
        return False
    return True


def lockstep_advance(sitl: Sitl, ls: LinkState, key: tuple[str, tuple[str, int]]) -> None:
    """A valid setpoint was taken: the first one makes its sender the controlling client (the tick burst
    then goes to its link only); one tick, its streams and burst, the keep-alive pushed back."""
    st = sitl.ls
    if st.controller is None:
        st.controller = key
        st.controller_heard = time.monotonic()
        log.info("lockstep: controlling client is %s on link %s", key[1], ls.link.name)
        for other in sitl.links:
            other.bursts = other is ls
    sitl.advance()
    st.advances += 1
    sitl.send_due_streams(with_burst=True)
    st.keepalive_due = time.monotonic() + sitl.cfg.lockstep.keepalive_s


def _repeat_burst(sitl: Sitl, ls: LinkState) -> None:
    """The controlling client answered an older tick again: tick burst k was lost on its way (or the
    client repeats itself to find out). Send burst k again at once, instead of leaving the flight to
    the 1 s keep-alive; at most every :data:`REPEAT_BURST_MIN_S` of wall time."""
    now = time.monotonic()
    if now - sitl.ls.repeated_at >= REPEAT_BURST_MIN_S:
        sitl.ls.repeated_at = now
        sitl.ls.repeats += 1
        sitl.send_burst([ls])


def _stale(sitl: Sitl) -> None:
    sitl.ls.stale += 1
    sitl.params.set_internal("stale_setpoints", sitl.ls.stale)
