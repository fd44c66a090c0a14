"""Many closed loops at once: N vehicles (scenario x preset x parameter draw) stepped together in one
process, in parallel over the cores, each with its own controller state.

Each vehicle is the loop of :func:`quad_offboard.sim.closed_loop.simulate` (thrust-torque plant): the
compiled controller step (:func:`quad_offboard.control.fast.mrac_step`, the twin of the readable
:class:`~quad_offboard.control.mrac.MRACController`; for the ``pid`` baseline
:func:`quad_offboard.control.fast_pid.pid_step`, the twin of :class:`~quad_offboard.control.pid.PIDController`)
at the controller rate, the shared compiled truth
(:func:`quad_offboard.vehicle.truth.truth_substeps`, eq. 4-5 with saturation, motor lag, efficiencies and
scripted events) at the physics rate. The whole flight of every vehicle runs inside one compiled
function; ``numba.prange`` spreads the vehicles over the cores (one level of parallelism: the kernels
inside are single-threaded, so a campaign runs one such process per machine, or one per worker with
``NUMBA_NUM_THREADS=1``).

What is precomputed in Python, once per distinct item: the desired outputs and their derivatives of each
trajectory at every tick (eq. 24 needs up to the snap), the event rows of each scenario at every physics
sub-step, the controller design of each (preset, heading). Per vehicle the parameter draw sets the true
plant (mass and inertia scales, a steady force, rotor efficiencies) and its environment (motor lag, drag,
wind and gusts, sensor noise, measurement delay, seed; by default the scenario's ``truth:`` options); the
gust and noise streams are drawn in Python (:mod:`quad_offboard.sim.environment`), as ``simulate``'s
Python loop draws them.

Results: the path metrics of :mod:`quad_offboard.metrics` computed on the fly (RMS of the horizontal
error and of the altitude error over the last 4 s, maximum horizontal error) and the divergence cause
and time, for any N without storing traces; with ``record=True`` the full per-tick record of every
vehicle as a :class:`~quad_offboard.logs.controller_log.FlightRecord`, identical in form to
``simulate``'s (``simulate`` itself uses this path for a compiled controller).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from quad_offboard.control.fast import DIAGNOSTIC_NAMES, N_DIAG, FastMRACController
from quad_offboard.control.fast_pid import FastPIDController
from quad_offboard.jit import JIT_AVAILABLE
from quad_offboard.logs.controller_log import TIMING_FIELDS, FlightRecord
from quad_offboard.logs.record import divergence_summary, flight_meta, flight_record
from quad_offboard.metrics import LAST_WINDOW_S
from quad_offboard.scenario import Scenario, TruthSpec, disturbance_rows, load_scenario
from quad_offboard.sim.batch_kernels import (
    CAUSES,
    N_RES,
    R_CAUSE,
    R_MAX_EH,
    R_N_LAST,
    R_NONFINITE_AT,
    R_SUM_EH2,
    R_SUM_EZ2,
    R_T_DIV,
    R_TICKS,
    _fly_all,
)
from quad_offboard.sim.environment import TruthOptions, initial_rotor_speeds, measure_state
from quad_offboard.vehicle.dynamics import INPUT_NAMES
from quad_offboard.vehicle.environment import DragConfig, NoiseConfig, WindConfig
from quad_offboard.vehicle.params import VehicleParams, load_vehicle
from quad_offboard.vehicle.truth import D_EFF, D_FORCE, N_OUT, truth_constants


@dataclass(frozen=True)
class Draw:
    """One vehicle's departure from its scenario's truth (a parameter draw of a campaign).

    ``mass_scale`` / ``inertia_scale`` replace the scenario's truth scales when given; ``force_ned`` is a
    steady external force (N) from ``force_from_s``; ``rotor_efficiency`` scales each rotor's thrust from
    ``efficiency_from_s``. The environment (None: the scenario's ``truth:`` option, whose own
    None is the in-process default): ``motor_tau_s`` a first-order motor lag (0: ideal), ``drag``,
    ``wind`` (mean + Dryden gusts, through the drag), ``noise`` sensor noise, ``delay_s`` measurement
    delay, ``seed`` the gust and noise streams (:class:`quad_offboard.sim.environment.TruthOptions`).
    """

    mass_scale: float | None = None
    inertia_scale: float | None = None
    motor_tau_s: float | None = None
    force_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    force_from_s: float = 0.0
    rotor_efficiency: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    efficiency_from_s: float = 0.0
    drag: DragConfig | None = None
    wind: WindConfig | None = None
    noise: NoiseConfig | None = None
    delay_s: float | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        for name in ("mass_scale", "inertia_scale"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ValueError(f"{name} must be positive, got {v}")
        if self.motor_tau_s is not None and self.motor_tau_s < 0:
            raise ValueError(f"motor_tau_s must be >= 0, got {self.motor_tau_s}")
        if self.delay_s is not None and not 0 <= self.delay_s <= 1.0:
            raise ValueError(f"delay_s must be in [0, 1] s, got {self.delay_s}")
        if any(not 0 < e <= 1.5 for e in self.rotor_efficiency):
            raise ValueError(f"rotor_efficiency entries must be in (0, 1.5], got {self.rotor_efficiency}")

    def options(self, truth: TruthSpec) -> TruthOptions:
        """The environment of this draw on a scenario's *truth*."""
        return TruthOptions.of(truth, motor_tau_s=self.motor_tau_s, drag=self.drag, wind=self.wind,
                               noise=self.noise, delay_s=self.delay_s, seed=self.seed)


@dataclass(frozen=True)
class BatchJob:
    """One vehicle of a batch: a scenario (name or object), a controller preset and a draw."""

    scenario: str | Scenario
    preset: str = "recommended"
    draw: Draw = field(default_factory=Draw)
    tag: Any = None
    #: a trajectory object instead of the scenario's own (as ``simulate(trajectory=...)``)
    trajectory: Any = None


@dataclass
class BatchResult:
    """What one vehicle flew: metrics (None where undefined, as :mod:`quad_offboard.metrics`)."""

    job: BatchJob
    rms_error_last4s_m: float | None
    altitude_rms_last4s_m: float | None
    max_error_m: float | None
    diverged: bool
    divergence: str | None
    diverged_at_s: float | None
    record: FlightRecord | None = None

    def as_dict(self) -> dict[str, Any]:
        sc = self.job.scenario
        return {"scenario": sc if isinstance(sc, str) else sc.name, "preset": self.job.preset,
                **{k: _plain(getattr(self.job.draw, k)) for k in self.job.draw.__dataclass_fields__},
                "rms_error_last4s_m": self.rms_error_last4s_m, "altitude_rms_last4s_m": self.altitude_rms_last4s_m,
                "max_error_m": self.max_error_m, "diverged": self.diverged, "divergence": self.divergence,
                "diverged_at_s": self.diverged_at_s}


def _plain(v: Any) -> Any:
    """A draw field as JSON-friendly data (nested configs as mappings)."""
    return dataclasses.asdict(v) if dataclasses.is_dataclass(v) and not isinstance(v, type) else v


N_WIND_ROW = 3


def _tables(arrays: list[np.ndarray | None], key, opts: list[TruthOptions], width: int,
            length: int) -> tuple[np.ndarray, np.ndarray]:
    """Stack per-vehicle stream arrays (None: nothing, one zero row) into one (n_tables, rows, width)
    array and the table index of each vehicle; equal keys share a table. A one-row (constant) table is
    kept at one row when all are constant, else repeated to *length* rows (one shape for the stack)."""
    ids: dict[Any, int] = {}
    tables: list[np.ndarray] = []
    of = np.zeros(len(arrays), dtype=np.int64)
    for v, (a, o) in enumerate(zip(arrays, opts)):
        k = key(o) if a is not None else None
        if k not in ids:
            ids[k] = len(tables)
            tables.append(np.zeros((1, width)) if a is None else a)
        of[v] = ids[k]
    rows = max(t.shape[0] for t in tables)
    if rows > 1:
        rows = max(rows, max(1, length))
        tables = [np.repeat(t, rows, axis=0) if t.shape[0] == 1 else t for t in tables]
    return np.ascontiguousarray(np.stack(tables)), of


def _scenario(s: str | Scenario) -> Scenario:
    return load_scenario(s) if isinstance(s, str) else s


def reference_table(traj, n_ticks: int, n_sub: int, physics_hz: float, kd: int = 5) -> np.ndarray:
    """(n_ticks, 4, kd) desired outputs and derivatives of *traj* at every controller tick."""
    out = np.zeros((n_ticks, 4, kd))
    for k in range(n_ticks):
        d = np.asarray(traj.sample(k * n_sub / physics_hz).derivs, dtype=float)
        out[k, :, : min(kd, d.shape[1])] = d[:, :kd]
    return out


def run_batch(jobs: list[BatchJob], *, rate_hz: float = 250.0, physics_hz: float = 1000.0,
              duration_s: float | None = None, record: bool = False, stop_on_divergence: bool = False,
              estimated: VehicleParams | None = None,
              controllers: list[FastMRACController | FastPIDController] | None = None
              ) -> tuple[list[BatchResult], dict[str, float]]:
    """Fly every job (thrust-torque plant) and return (results in job order, timing figures).

    All jobs share the duration (*duration_s*, default the longest scenario's) and the rates. The
    timing dictionary has ``prepare_s`` (designs, references, events) and ``loop_s`` (the compiled
    flights) and ``vehicle_seconds_per_s``. *controllers* (one per job) may be given to fly controllers
    built elsewhere, e.g. by ``simulate``.
    """
    from quad_offboard.control.factory import build_controller

    if not JIT_AVAILABLE:
        raise RuntimeError("the batch runner needs the compiled path (numba); install numba or use simulate")
    if not jobs:
        return [], {"prepare_s": 0.0, "loop_s": 0.0, "vehicle_seconds_per_s": 0.0}
    t0 = time.perf_counter()
    scenarios = [_scenario(j.scenario) for j in jobs]
    duration = float(duration_s if duration_s is not None else max(s.duration_s for s in scenarios))
    period = 1.0 / rate_hz
    ratio = physics_hz * period
    n_sub = int(round(ratio))
    if n_sub < 1 or abs(ratio - n_sub) > 1e-9:
        raise ValueError(f"physics rate {physics_hz:g} Hz must be an integer multiple of the controller rate "
                         f"{rate_hz:g} Hz")
    n_ticks = int(math.floor(duration / period + 1e-9)) + 1

    # controllers: one design per (preset, heading, vehicle file), copied per vehicle
    from quad_offboard.control.pid import PIDController

    ctrls: list[FastMRACController | FastPIDController] = []
    cache: dict[tuple, FastMRACController | FastPIDController] = {}
    for i, (job, sc) in enumerate(zip(jobs, scenarios)):
        if controllers is not None:
            ctrls.append(controllers[i])
            continue
        key = (job.preset, sc.heading_deg, sc.truth.vehicle)
        if key not in cache:
            est = estimated if estimated is not None else load_vehicle(sc.truth.vehicle)
            c = build_controller(job.preset, est, heading_rad=math.radians(sc.heading_deg), rate_hz=rate_hz,
                                 compiled=True)
            if c.plant.kind != "thrust-torque":
                raise ValueError("the batch runner flies the thrust-torque plant")
            if isinstance(c, PIDController):
                c = FastPIDController(c)  # the pid baseline's compiled twin
            elif not isinstance(c, FastMRACController):
                raise ValueError(f"preset {job.preset!r}: the batch runner flies the MRAC and pid presets")
            cache[key] = c
        ctrls.append(cache[key])
    n = len(jobs)
    ncf = max(c.cf.size for c in ctrls)
    nci = max(c.ci.size for c in ctrls)
    nst = max(c.st.size for c in ctrls)
    m = 4
    n_out = 5 * m + N_DIAG
    CF = np.zeros((n, ncf))
    CI = np.zeros((n, nci), dtype=np.int64)
    ST = np.zeros((n, nst))
    X = np.zeros((n, 12))
    # the environment of each vehicle: its random streams drawn here, once per distinct
    # (options, length), exactly as simulate's Python loop draws them
    opts = [job.draw.options(sc.truth) for job, sc in zip(jobs, scenarios)]
    n_steps = (n_ticks - 1) * n_sub
    WIND, wind_of = _tables([o.wind_rows(physics_hz, n_steps) if o.wind is not None and o.wind.active else None
                             for o in opts], lambda o: (o.wind, o.seed), opts, N_WIND_ROW, n_steps)
    NOISE, noise_of = _tables([o.noise_rows(n_ticks) if o.measure_mode() else None for o in opts],
                              lambda o: (o.noise, o.seed), opts, 12, n_ticks)
    MODE = np.array([o.measure_mode() for o in opts], dtype=np.int64)
    DELAY = np.array([o.delay_steps(physics_hz) for o in opts], dtype=np.int64)
    KIND = np.array([1 if isinstance(c, FastPIDController) else 0 for c in ctrls], dtype=np.int64)
    xm0 = np.zeros(12)
    for v, (c, sc) in enumerate(zip(ctrls, scenarios)):
        CF[v, : c.cf.size] = c.cf
        CI[v, : c.ci.size] = c.ci
        x0 = sc.initial_state.as_state()
        X[v] = x0
        # the controller starts from what it reads at t = 0, as in simulate's Python loop
        measure_state(np.ascontiguousarray(x0), NOISE[noise_of[v], 0], int(MODE[v]), xm0)
        c.reset(0.0, xm0.copy())
        ST[v, : c.st.size] = c.st

    # references per distinct trajectory, events per distinct (scenario events, draw)
    traj_ids: dict[int, int] = {}
    tables = []
    traj_of = np.zeros(n, dtype=np.int64)
    for v, sc in enumerate(scenarios):
        job = jobs[v]
        key = id(job.trajectory) if job.trajectory is not None else (
            id(sc) if not isinstance(job.scenario, str) else hash(job.scenario))
        if key not in traj_ids:
            traj_ids[key] = len(tables)
            traj = job.trajectory if job.trajectory is not None else sc.trajectory()
            tables.append(reference_table(traj, n_ticks, n_sub, physics_hz))
        traj_of[v] = traj_ids[key]
    DERIVS = np.ascontiguousarray(np.stack(tables))
    # events at the middle of each physics sub-step, as simulate and the SITL sample them
    t_sub = (np.arange((n_ticks - 1) * n_sub if n_ticks > 1 else 1) + 0.5) / physics_hz
    dist_ids: dict[tuple, int] = {}
    dist_tables = []
    dist_of = np.zeros(n, dtype=np.int64)
    for v, (job, sc) in enumerate(zip(jobs, scenarios)):
        d = job.draw
        key = (traj_of[v], tuple(sc.events), d.force_ned, d.force_from_s, d.rotor_efficiency, d.efficiency_from_s)
        if key not in dist_ids:
            rows = disturbance_rows(sc.events, t_sub)
            on = t_sub >= d.force_from_s
            rows[on, D_FORCE : D_FORCE + 3] += np.asarray(d.force_ned, dtype=float)
            on = t_sub >= d.efficiency_from_s
            rows[on, D_EFF : D_EFF + 4] *= np.asarray(d.rotor_efficiency, dtype=float)
            dist_ids[key] = len(dist_tables)
            dist_tables.append(rows)
        dist_of[v] = dist_ids[key]
    DIST = np.ascontiguousarray(np.stack(dist_tables))

    TC = np.zeros((n, truth_constants(load_vehicle(scenarios[0].truth.vehicle)).size))
    params_cache: dict[str, VehicleParams] = {}
    for v, (job, sc) in enumerate(zip(jobs, scenarios)):
        base = estimated if estimated is not None else params_cache.setdefault(
            sc.truth.vehicle, load_vehicle(sc.truth.vehicle))
        d = job.draw
        ms = sc.truth.mass_scale if d.mass_scale is None else d.mass_scale
        js = sc.truth.inertia_scale if d.inertia_scale is None else d.inertia_scale
        TC[v] = truth_constants(base.scaled(ms, js), opts[v].motor_tau_s, opts[v].drag)
    # rotors at hover speed: the controller takes over a flying vehicle (matters with motor lag only)
    ROT = np.stack([initial_rotor_speeds(TC[v]) for v in range(n)])
    COUT = np.zeros((n, n_out))
    TOUT = np.zeros((n, N_OUT))
    RES = np.zeros((n, N_RES))
    REC_X = np.zeros((n if record else 1, n_ticks if record else 1, 12))
    REC_OUT = np.zeros((n if record else 1, n_ticks if record else 1, n_out))
    t_end = ((n_ticks - 1) * n_sub) / physics_hz
    t_last_from = t_end - LAST_WINDOW_S if t_end >= LAST_WINDOW_S else math.inf
    t1 = time.perf_counter()
    _fly_all(CF, CI, ST, TC, X, ROT, DERIVS, traj_of, DIST, dist_of, n_ticks, n_sub, physics_hz,
             stop_on_divergence, t_last_from, COUT, TOUT, RES, REC_X, REC_OUT, record, WIND, wind_of, NOISE,
             noise_of, MODE, DELAY, KIND)
    t2 = time.perf_counter()
    # the live controller objects follow the flown state (theta, psi ... after the flight)
    for v, c in enumerate(ctrls):
        if controllers is not None:
            c.st[:] = ST[v, : c.st.size]

    results = []
    for v, (job, sc) in enumerate(zip(jobs, scenarios)):
        r = RES[v]
        ticks = int(r[R_TICKS])
        complete = ticks == n_ticks and r[R_NONFINITE_AT] < 0
        nl = r[R_N_LAST]
        cause = CAUSES[int(r[R_CAUSE])]
        rec = None
        if record:
            rec = _flight_record(sc, ctrls[v], job.preset, physics_hz, duration, n_sub, REC_X[v, :ticks],
                                 REC_OUT[v, :ticks], DERIVS[traj_of[v], :ticks, :, 0], cause,
                                 None if r[R_T_DIV] < 0 else float(r[R_T_DIV]), r[R_NONFINITE_AT],
                                 (t2 - t1) / max(1, ticks) * 1e3)
        results.append(BatchResult(
            job=job,
            rms_error_last4s_m=float(math.sqrt(r[R_SUM_EH2] / nl)) if complete and nl > 0 else None,
            altitude_rms_last4s_m=float(math.sqrt(r[R_SUM_EZ2] / nl)) if complete and nl > 0 else None,
            max_error_m=float(r[R_MAX_EH]) if ticks else None,
            diverged=cause is not None, divergence=cause,
            diverged_at_s=None if r[R_T_DIV] < 0 else float(r[R_T_DIV]), record=rec))
    timing = {"prepare_s": t1 - t0, "loop_s": t2 - t1,
              "vehicle_seconds_per_s": n * duration / (t2 - t1) if t2 > t1 else math.inf,
              "vehicles": n, "duration_s": duration}
    return results, timing


def _flight_record(sc: Scenario, ctrl: FastMRACController | FastPIDController, name: str, physics_hz: float,
                   duration: float, n_sub: int, x: np.ndarray, out: np.ndarray, y_d: np.ndarray, cause: str | None,
                   diverged_at: float | None, nonfinite_at: float, compute_ms: float) -> FlightRecord:
    """The :class:`FlightRecord` of one recorded vehicle, as ``simulate`` assembles it."""
    n = x.shape[0]
    m = 4
    period = n_sub / physics_hz
    if nonfinite_at >= 0 and cause != "non-finite state":
        cause = f"{cause}, then non-finite state at t = {nonfinite_at:.3f} s"
    adapt = bool(getattr(ctrl.config, "adapt", False))
    names = () if isinstance(ctrl, FastPIDController) else DIAGNOSTIC_NAMES if adapt else ("theta_dev_norm", "alarm")
    diagnostics = {k: out[:, 5 * m + DIAGNOSTIC_NAMES.index(k)].copy() for k in sorted(names)}
    timing = {k: np.full(n, math.nan) for k in TIMING_FIELDS}
    timing["loop_dt_ms"] = np.full(n, period * 1e3)
    timing["compute_ms"] = np.full(n, compute_ms)
    meta = flight_meta("simulate", sc, name, "thrust-torque", 1.0 / period, duration, INPUT_NAMES,
                       physics_hz=physics_hz)
    t = np.arange(n) * n_sub / physics_hz
    return flight_record(
        meta, t, x, y_d=y_d, y_m=out[:, 2 * m : 3 * m], e=out[:, 3 * m : 4 * m], r=out[:, 4 * m : 5 * m],
        u=out[:, 0:m], diagnostics=diagnostics, timing=timing, summary=divergence_summary(cause, diverged_at, t))


def simulate_compiled(scenario: Scenario, controller: FastMRACController, *, estimated: VehicleParams | None,
                      trajectory, duration_s: float, physics_hz: float, stop_on_divergence: bool,
                      controller_name: str | None) -> FlightRecord:
    """``simulate`` of one vehicle with a compiled controller on the thrust-torque plant: the same loop
    as :func:`quad_offboard.sim.closed_loop.simulate`, run as one compiled call (a batch of one)."""
    job = BatchJob(scenario=scenario, preset=controller_name or controller.name, trajectory=trajectory)
    results, timing = run_batch([job], rate_hz=1.0 / controller.period_s, physics_hz=physics_hz,
                                duration_s=duration_s, record=True, stop_on_divergence=stop_on_divergence,
                                estimated=estimated, controllers=[controller])
    rec = results[0].record
    assert rec is not None
    rec.summary["loop_wall_s"] = timing["loop_s"]
    return rec
