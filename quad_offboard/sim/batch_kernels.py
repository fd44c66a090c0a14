"""The compiled flight of the batch runner (:mod:`quad_offboard.sim.batch`): one vehicle's whole flight
(:func:`fly_one`: the controller step at the controller rate, the shared truth at the physics rate, the
path metrics and the divergence check on the fly) and all vehicles over the cores (:func:`_fly_all`)."""

from __future__ import annotations

import math

import numpy as np

from quad_offboard.control.fast import mrac_step
from quad_offboard.control.fast_pid import pid_step
from quad_offboard.jit import njit, prange
from quad_offboard.sim.environment import measure_state
from quad_offboard.vehicle.truth import truth_substeps

#: Divergence causes (codes of the compiled loop), as :func:`quad_offboard.sim.closed_loop.divergence`.
CAUSES = (None, "non-finite state", "position beyond 100 m", "tilt beyond 80 deg")
MAX_POSITION_M = 100.0
COS_MAX_TILT = math.cos(math.radians(80.0))
# columns of the per-vehicle result row
R_SUM_EH2, R_SUM_EZ2, R_N_LAST, R_MAX_EH, R_CAUSE, R_T_DIV, R_TICKS, R_NONFINITE_AT = range(8)
N_RES = 8


@njit(cache=True)
def _divergence_code(x: np.ndarray) -> int:
    for j in range(12):
        if not math.isfinite(x[j]):
            return 1
    for j in range(3):
        if abs(x[j]) > MAX_POSITION_M:
            return 2
    if math.cos(x[3]) * math.cos(x[4]) < COS_MAX_TILT:
        return 3
    return 0


@njit(cache=True)
def fly_one(cf, ci, st, tc, x, rotors, derivs, dist, n_ticks, n_sub, physics_hz, stop_on_divergence,
            t_last_from, ctrl_out, truth_out, res, rec_x, rec_out, record, wind, noise, measure_mode, n_delay,
            kind=0):
    """One vehicle's whole flight (the loop of ``simulate``), in place; see the module docstring.

    *derivs* (n_ticks, m, kd) desired outputs' derivatives per tick; *dist* (n_ticks * n_sub or 1, 11)
    event rows per sub-step; *wind* (n_ticks * n_sub or 1, 3) wind per sub-step; *noise* (n_ticks or 1,
    12) sensor noise per tick, applied by :func:`quad_offboard.sim.environment.measure_state` in
    *measure_mode*; *n_delay* the measurement delay in physics steps (the controller reads the truth of
    that many steps ago); *res* the result row; with *record* every tick's true state and controller
    output go to *rec_x* (n_ticks, 12) and *rec_out* (n_ticks, len(ctrl_out)). *kind* 0 steps an MRAC
    (:func:`~quad_offboard.control.fast.mrac_step`), 1 the pid baseline
    (:func:`~quad_offboard.control.fast_pid.pid_step`, *ci* unused).
    """
    m = derivs.shape[1]
    dt = 1.0 / physics_hz
    for j in range(N_RES):
        res[j] = 0.0
    res[R_T_DIV] = -1.0
    res[R_NONFINITE_AT] = -1.0
    cause = _divergence_code(x)
    if cause != 0:
        res[R_CAUSE] = cause
        res[R_T_DIV] = 0.0
        if stop_on_divergence or cause == 1:
            return
    nd, nw, nn = dist.shape[0], wind.shape[0], noise.shape[0]
    ring = n_delay + 1
    # the truth of the last n_delay + 1 physics steps (step s at s % ring); before t = 0 the initial state
    hist = np.empty((ring, 12))
    for i in range(ring):
        for j in range(12):
            hist[i, j] = x[j]
    xm = np.empty(12)
    for k in range(n_ticks):
        t = (k * n_sub) / physics_hz  # as simulate's clock, so both sample the same instants
        if n_delay == 0:
            measure_state(x, noise[k if nn > 1 else 0], measure_mode, xm)
        else:
            measure_state(hist[(k * n_sub - n_delay) % ring], noise[k if nn > 1 else 0], measure_mode, xm)
        if kind == 0:
            mrac_step(cf, ci, st, xm, derivs[k], ctrl_out)
        else:
            pid_step(cf, st, xm, derivs[k], ctrl_out)
        if record:
            for j in range(12):
                rec_x[k, j] = x[j]
            for j in range(ctrl_out.shape[0]):
                rec_out[k, j] = ctrl_out[j]
        res[R_TICKS] = k + 1
        # horizontal and altitude error of the true state against y_d = [z, y, x, psi]
        d = derivs[k]
        ex, ey, ez = x[0] - d[2, 0], x[1] - d[1, 0], x[2] - d[0, 0]
        eh = math.sqrt(ex * ex + ey * ey)
        if eh > res[R_MAX_EH] or not math.isfinite(eh):
            res[R_MAX_EH] = eh
        if t > t_last_from:
            res[R_SUM_EH2] += eh * eh
            res[R_SUM_EZ2] += ez * ez
            res[R_N_LAST] += 1.0
        if k == n_ticks - 1:
            break
        rows = dist[k * n_sub : (k + 1) * n_sub] if nd > 1 else dist[0:1]
        winds = wind[k * n_sub : (k + 1) * n_sub] if nw > 1 else wind[0:1]
        if n_delay == 0:
            truth_substeps(tc, x, rotors, ctrl_out[0:m], rows, winds, dt, n_sub, truth_out)
        else:
            # sub-step by sub-step to keep the history (bit-equal to one call of n_sub sub-steps)
            for j in range(n_sub):
                truth_substeps(tc, x, rotors, ctrl_out[0:m], rows[j : j + 1] if nd > 1 else rows,
                               winds[j : j + 1] if nw > 1 else winds, dt, 1, truth_out)
                s = (k * n_sub + j + 1) % ring
                for i in range(12):
                    hist[s, i] = x[i]
        now = _divergence_code(x)
        if now != 0 and res[R_CAUSE] == 0:
            res[R_CAUSE] = now
            res[R_T_DIV] = ((k + 1) * n_sub) / physics_hz
        if now == 1 or (res[R_CAUSE] != 0 and stop_on_divergence):
            if now == 1:
                res[R_NONFINITE_AT] = ((k + 1) * n_sub) / physics_hz
            break


@njit(parallel=True, cache=True)
def _fly_all(CF, CI, ST, TC, X, ROT, DERIVS, traj_of, DIST, dist_of, n_ticks, n_sub, physics_hz,
             stop_on_divergence, t_last_from, COUT, TOUT, RES, REC_X, REC_OUT, record, WIND, wind_of, NOISE,
             noise_of, MODE, DELAY, KIND):
    n = CF.shape[0]
    for v in prange(n):
        rv = v * int(record)  # the record arrays have one row when nothing is recorded
        fly_one(CF[v], CI[v], ST[v], TC[v], X[v], ROT[v], DERIVS[traj_of[v]], DIST[dist_of[v]], n_ticks,
                n_sub, physics_hz, stop_on_divergence, t_last_from, COUT[v], TOUT[v], RES[v], REC_X[rv],
                REC_OUT[rv], record, WIND[wind_of[v]], NOISE[noise_of[v]], MODE[v], DELAY[v], KIND[v])
