"""In-process closed-loop simulation: the nonlinear eq. 5 truth integrated by fixed-step
RK4 (default 1 kHz) under a sampled-data controller (default 250 Hz, zero-order hold).

The controller is any object of the :class:`quad_offboard.control.base.Controller` protocol -- the same
object the MAVLink service steps. The truth is the vehicle of the scenario with m and J scaled
(``truth.mass_scale``, ``truth.inertia_scale``); scripted events come from
:func:`quad_offboard.scenario.disturbance_at`. The commanded input goes through the motor map as on a
vehicle: u -> rotor speeds (:func:`inverse_motor_map`, saturating at the rotor limits) -> per-rotor
thrust scaled by the motor efficiencies -> :func:`motor_map` back to [F_z, M_x, M_y, M_z], with the
net rotor speed Omega_r of the gyroscopic term from the same rotor speeds. For the rate plant the
commanded body rates pass through the PX4-like :class:`quad_offboard.sim.rate_loop.RateLoop` first.

The truth is integrated by the compiled stepper of :mod:`quad_offboard.vehicle.truth`, the
same kernels as the SITL's :class:`sitl.vehicle.TruthVehicle`, without ground: ``simulate`` is the SITL's
truth, not a second copy. Events are sampled at the middle of each physics sub-step, as in the SITL (an
event time on a sub-step boundary is then not moved by a rounding error in t). Without numba (or with
``QUAD_OFFBOARD_NO_JIT=1``) the same kernels run as plain Python, slower.

A scenario's ``truth:`` options (:class:`quad_offboard.sim.environment.TruthOptions`, the SITL's
models of :mod:`quad_offboard.vehicle.environment`) add a first-order motor lag, drag, a mean wind with
Dryden gusts (through the drag), white sensor noise and a measurement delay; by default there is none of
them (ideal motors, eq. 5 exactly, the exact current state). The gusts of every sub-step and the noise of
every tick are drawn before the flight, so the Python loop here and the compiled loop
(:func:`quad_offboard.sim.batch.fly_one`) consume the same numbers and stay bit-equal. The controller reads
the noisy, delayed state; the record, the metrics and the divergence check see the truth. The rate plant's
PX4-like rate loop (on board, fast) reads the true state.

A run that leaves a 100 m box or tilts beyond 80 deg is marked ``diverged`` (with the cause and the
time, checked at the end of every controller period) and, by default, flown on to the end of the
scenario, so a controller that loses the vehicle is still shown to stay finite (the paper's law must
run every scenario to the end without NaN). A non-finite state always stops the run;
``SimConfig.stop_on_divergence`` stops at the first divergence instead.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from quad_offboard.control.base import Controller, ControlOutput
from quad_offboard.logs.controller_log import TIMING_FIELDS, ControllerLogWriter, FlightRecord
from quad_offboard.logs.record import divergence_summary, flight_meta, flight_record
from quad_offboard.scenario import Scenario
from quad_offboard.sim.environment import TruthOptions, initial_rotor_speeds, measure_state
from quad_offboard.sim.rate_loop import RateLoop, RateLoopGains
from quad_offboard.trajectories import Trajectory
from quad_offboard.vehicle.dynamics import (
    INPUT_NAMES,
    RATE_INPUT_NAMES,
    inverse_motor_map,
    motor_map,
    net_rotor_speed,
)
from quad_offboard.vehicle.params import VehicleParams, load_vehicle
from quad_offboard.vehicle.truth import DisturbanceSchedule, TruthStepper, truth_substeps

PlantKind = Literal["thrust-torque", "rates"]

#: Divergence limits: position box (m) and tilt (deg).
MAX_POSITION_M = 100.0
MAX_TILT_DEG = 80.0


@dataclass(frozen=True)
class SimConfig:
    """Integration settings: ``physics_hz`` must be an integer multiple of the controller rate."""

    physics_hz: float = 1000.0
    duration_s: float | None = None  # None: the scenario's duration
    rate_loop: RateLoopGains = RateLoopGains()
    stop_on_divergence: bool = False
    #: a compiled controller on the thrust-torque plant flies the whole run as one compiled call
    #: (:func:`quad_offboard.sim.batch.simulate_compiled`, the same loop, bit-equal); False: this loop
    compiled_loop: bool = True
    #: keep every k-th tick in the record (and the last): an hour at 250 Hz is 900,000 ticks; the
    #: flight itself is the same whatever is kept (this loop: the compiled one keeps every tick)
    record_every: int = 1


def true_params(scenario: Scenario, estimated: VehicleParams | None = None) -> VehicleParams:
    """The truth of a scenario: its vehicle (or *estimated*) with m and J scaled (paper §5: 110 %)."""
    base = estimated if estimated is not None else load_vehicle(scenario.truth.vehicle)
    return base.scaled(scenario.truth.mass_scale, scenario.truth.inertia_scale)


def actuate(u_cmd: np.ndarray, p: VehicleParams, efficiency: np.ndarray) -> tuple[np.ndarray, float]:
    """What the rotors deliver for a commanded [F_z, M_x, M_y, M_z] (eq. 4 and its inverse).

    Returns the applied u and the net rotor speed Omega_r. Rotor speeds saturate at the vehicle's
    limits; each rotor's thrust and drag torque are scaled by its efficiency.
    """
    w = inverse_motor_map(u_cmd, p, saturate=True)
    if np.all(efficiency == 1.0):
        return motor_map(w, p), net_rotor_speed(w)
    return motor_map(w * np.sqrt(efficiency), p), net_rotor_speed(w)


def divergence(x: np.ndarray) -> str | None:
    """Why the state *x* counts as diverged (None if it does not)."""
    # on floats: called every tick by the loops, where numpy on a 12-vector costs more than the tests
    v = np.asarray(x, dtype=float).ravel().tolist()
    if not all(map(math.isfinite, v)):
        return "non-finite state"
    if max(abs(v[0]), abs(v[1]), abs(v[2])) > MAX_POSITION_M:
        return f"position beyond {MAX_POSITION_M:g} m"
    cos_tilt = math.cos(v[3]) * math.cos(v[4])
    if cos_tilt < math.cos(math.radians(MAX_TILT_DEG)):
        return f"tilt beyond {MAX_TILT_DEG:g} deg"
    return None


def controller_state(x_p: np.ndarray, plant_kind: str) -> np.ndarray:
    """The state the controller's design plant uses: x_p (12) or [pos, att, vel] (9) for the rate plant."""
    return x_p[:9].copy() if plant_kind == "rates" else x_p.copy()


def simulate(scenario: Scenario, controller: Controller, *, estimated: VehicleParams | None = None,
             trajectory: Trajectory | None = None, config: SimConfig | None = None,
             log: ControllerLogWriter | None = None, controller_name: str | None = None) -> FlightRecord:
    """Fly *scenario* with *controller* on the nonlinear truth and return the per-tick record.

    *estimated* are the controller's parameter estimates (default: the scenario's vehicle file); the
    truth is :func:`true_params`. The plant kind follows ``controller.plant.kind``. If *log* is
    given every tick is also written to it (the caller closes it).
    """
    cfg = config or SimConfig()
    plant_kind = controller.plant.kind
    estimated = estimated if estimated is not None else load_vehicle(scenario.truth.vehicle)
    truth0 = true_params(scenario, estimated)
    traj = trajectory if trajectory is not None else scenario.trajectory()
    duration = float(cfg.duration_s if cfg.duration_s is not None else scenario.duration_s)
    if duration <= 0:
        raise ValueError(f"duration must be positive, got {duration}")
    ratio = cfg.physics_hz * controller.period_s
    n_sub = int(round(ratio))
    if n_sub < 1 or abs(ratio - n_sub) > 1e-9:
        raise ValueError(f"physics rate {cfg.physics_hz:g} Hz must be an integer multiple of the controller "
                         f"rate {1.0 / controller.period_s:g} Hz")
    from quad_offboard.control.fast import FastMRACController

    if cfg.record_every < 1:
        raise ValueError(f"record_every must be >= 1, got {cfg.record_every}")
    if cfg.compiled_loop and cfg.record_every == 1 and plant_kind == "thrust-torque" and \
            isinstance(controller, FastMRACController):
        from quad_offboard.sim.batch import simulate_compiled

        rec = simulate_compiled(scenario, controller, estimated=estimated, trajectory=trajectory,
                                duration_s=duration, physics_hz=cfg.physics_hz,
                                stop_on_divergence=cfg.stop_on_divergence, controller_name=controller_name)
        if log is not None:
            keys = list(rec.diagnostics)
            for k in range(len(rec)):
                out_k = ControlOutput(u=rec.u[k], y=rec.y[k], y_m=rec.y_m[k], e=rec.e[k], r=rec.r[k],
                                      diagnostics={n: rec.diagnostics[n][k] for n in keys})
                log.write_tick(rec.t[k], rec.x[k], rec.y_d[k], out_k, {n: rec.timing[n][k] for n in rec.timing})
        return rec
    dt = 1.0 / cfg.physics_hz
    n_ticks = int(math.floor(duration / controller.period_s + 1e-9)) + 1
    rate_loop = RateLoop(estimated, cfg.rate_loop) if plant_kind == "rates" else None

    # the scenario's truth options: motor lag, drag, wind, noise, delay; the random streams
    # drawn once here, as the compiled loop draws them (quad_offboard.sim.environment)
    opts = TruthOptions.of(scenario.truth)
    wind = opts.wind_rows(cfg.physics_hz, (n_ticks - 1) * n_sub)
    noise = opts.noise_rows(n_ticks)
    mode = opts.measure_mode()
    n_delay = opts.delay_steps(cfg.physics_hz)
    x = np.ascontiguousarray(scenario.initial_state.as_state(), dtype=float)
    # the truth of the last n_delay + 1 physics steps (ring, step s at s % (n_delay + 1)); before t = 0
    # the vehicle was held at its initial state
    hist = np.tile(x, (n_delay + 1, 1))
    xm = np.zeros(12)
    measure_state(x, noise[0], mode, xm)
    controller.reset(0.0, controller_state(xm, plant_kind))
    if rate_loop is not None:
        rate_loop.reset()

    rec_t, rec_x, rec_yd, outs, timing = [], [], [], [], []
    reason = divergence(x)
    diverged_at = 0.0 if reason is not None else None
    # the shared truth (quad_offboard.vehicle.truth) with the scenario's motor lag and drag, no ground
    stepper = TruthStepper(truth0, opts.motor_tau_s, opts.drag)
    tc, work = stepper.tc, stepper.out
    rotor_speeds = initial_rotor_speeds(tc)
    schedule = DisturbanceSchedule(scenario.events)
    no_dist = schedule.rows(np.zeros(1)) if not scenario.events else None
    sub_mid = np.arange(n_sub) + 0.5
    nw, nn, ring = wind.shape[0], noise.shape[0], n_delay + 1
    for k in range(0 if reason is not None and (cfg.stop_on_divergence or not np.all(np.isfinite(x)))
                   else n_ticks):
        t = k * n_sub / cfg.physics_hz
        ref = traj.sample(t)
        # what the controller reads: the truth of n_delay steps ago, with sensor noise
        measure_state(x if n_delay == 0 else hist[(k * n_sub - n_delay) % ring], noise[k if nn > 1 else 0],
                      mode, xm)
        c0 = time.perf_counter()
        out: ControlOutput = controller.step(t, controller_state(xm, plant_kind), ref)
        compute_ms = (time.perf_counter() - c0) * 1e3
        if k % cfg.record_every == 0 or k == n_ticks - 1:
            rec_t.append(t)
            rec_x.append(x.copy())
            rec_yd.append(ref.y_d.copy())
            outs.append(out)
            tick_timing = {"loop_dt_ms": controller.period_s * 1e3, "compute_ms": compute_ms,
                           "latency_ms": math.nan}
            timing.append(tick_timing)
            if log is not None:
                log.write_tick(t, x, ref.y_d, out, tick_timing)
        if k == n_ticks - 1:
            break
        u_cmd = np.ascontiguousarray(out.u, dtype=float)
        # the events of this tick's sub-steps (one cached row when nothing changes within the tick)
        rows = schedule.rows((k * n_sub + sub_mid) / cfg.physics_hz) if scenario.events else no_dist
        winds = wind[k * n_sub:(k + 1) * n_sub] if nw > 1 else wind
        if rate_loop is None and n_delay == 0:
            # one compiled call for the whole controller period (u held: zero-order hold)
            truth_substeps(tc, x, rotor_speeds, u_cmd, rows, winds, dt, n_sub, work)
        else:
            # sub-step by sub-step (the same kernels in the same order: bit-equal to one call of n_sub)
            u_tt = u_cmd
            for j in range(n_sub):
                if rate_loop is not None:
                    # the rate loop (its own rate, torques held in between) is called every sub-step
                    u_tt = np.concatenate([u_cmd[:1], rate_loop.torques(x, u_cmd[1:4], dt, u_cmd[0])])
                truth_substeps(tc, x, rotor_speeds, u_tt, rows if rows.shape[0] == 1 else rows[j:j + 1],
                               winds if nw == 1 else winds[j:j + 1], dt, 1, work)
                if n_delay:
                    hist[(k * n_sub + j + 1) % ring] = x
        now = divergence(x)  # once per tick: a non-finite state stays non-finite
        if now is not None and reason is None:
            reason, diverged_at = now, (k + 1) * n_sub / cfg.physics_hz
        if now == "non-finite state" or (reason is not None and cfg.stop_on_divergence):
            if now == "non-finite state" and reason != now:
                reason = f"{reason}, then non-finite state at t = {(k + 1) * n_sub / cfg.physics_hz:.3f} s"
            break

    return _record(scenario, controller, controller_name, plant_kind, cfg, duration, rec_t, rec_x, rec_yd,
                   outs, timing, reason, diverged_at)


def _record(scenario: Scenario, controller: Controller, controller_name: str | None, plant_kind: str,
            cfg: SimConfig, duration: float, rec_t, rec_x, rec_yd, outs: list[ControlOutput], timing,
            reason: str | None, diverged_at: float | None = None) -> FlightRecord:
    n = len(rec_t)

    def stack(get, width: int) -> np.ndarray:
        return np.array([np.asarray(get(o), float)[:width] for o in outs]).reshape(n, width)

    keys = sorted({k for o in outs for k, v in o.diagnostics.items() if np.isscalar(v)})
    diagnostics = {k: np.array([float(o.diagnostics.get(k, math.nan)) for o in outs]) for k in keys}
    meta = flight_meta("simulate", scenario, controller_name or controller.name, plant_kind,
                       1.0 / controller.period_s, duration,
                       RATE_INPUT_NAMES if plant_kind == "rates" else INPUT_NAMES, physics_hz=cfg.physics_hz)
    t = np.array(rec_t, float)
    return flight_record(
        meta, t, np.array(rec_x).reshape(n, 12), y_d=np.array(rec_yd).reshape(n, 4), y_m=stack(lambda o: o.y_m, 4),
        e=stack(lambda o: o.e, 4), r=stack(lambda o: o.r, 4), u=stack(lambda o: o.u, 4), diagnostics=diagnostics,
        timing={k: [tt[k] for tt in timing] for k in TIMING_FIELDS},
        summary=divergence_summary(reason, diverged_at, t))
