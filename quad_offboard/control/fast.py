"""The compiled controller step: the whole of eq. 24-46 for one period in one call, on flat arrays.

:class:`~quad_offboard.control.mrac.MRACController` is the readable specification of the adaptive law
(one object per filter, one line per equation). It costs about a millisecond per period, nearly all of
it in hundreds of tiny numpy calls; the arithmetic is a few thousand flops. This module runs the very
same law as one compiled function, :func:`mrac_step`, whose every number comes from the specification
object it is built from:

* the discrete filters of the specification (their ``Phi``, ``G0``, ``G1``, ``C``, ``D``: F[omega] and
  F[u] of eq. 35/39, xi_m F[e] of eq. 35, the reference models xi_m^{-1} of eq. 24) are copied, not
  re-derived, so a change of filter, pole, hold or discretisation in the specification flows here;
* the LDS factors, Theta_0, Psi_0, lambda_0, the mask, Gamma_theta and the projection bounds are those
  the specification computed;
* the step itself (eq. 24, 28, 35-44, the exact integral of the frozen-regressor gradient flow and the
  robust modifications) is written out with explicit loops over preallocated arrays: one compiled call
  per period, no allocation, no BLAS on 4x4 matrices.

It is checked equal to the specification at every tick (``tests/control/test_fast_controller.py``: every preset,
both plants, every bundled scenario, 1e-9 relative on u). A change of the adaptive law is made in
:mod:`quad_offboard.control.mrac` first and then here; that test fails until both agree.

Layout. Everything a step needs lives in three flat arrays, so that numba's dispatch (whose cost grows
with the number of arguments) is paid for six arguments, and so that a batch runner can keep thousands
of controllers in one 2-D array and call :func:`mrac_step` from compiled code:

* ``cf`` (float64, constant): matrices and scalars, at offsets listed in ``ci``;
* ``ci`` (int64, constant): dimensions, flags and the offsets (indices ``I_*`` below);
* ``st`` (float64, mutable): Theta, Psi, lambda, the filter states, the previous inputs, flags and the
  scratch space of the step.

The outputs are written to ``out``: u (m), y (m), y_m (m), e (m), r (m) and the six diagnostics of
:data:`DIAGNOSTIC_NAMES`.
"""

from __future__ import annotations

import math

import numpy as np

from quad_offboard.control.base import ControlOutput
from quad_offboard.control.disturbance import (
    DC_MASS,
    DS_F,
    DS_TAU,
    N_DC,
    N_DS,
    observer_record,
    observer_reset,
    observer_update,
    tilt_shift,
)
from quad_offboard.control.mrac import MRACController, heading_frame_state, heading_frame_tilt
from quad_offboard.jit import JIT_AVAILABLE, njit
from quad_offboard.trajectories.base import ReferenceSample
from quad_offboard.vehicle.dynamics import motor_mixer_matrix

#: Diagnostics written by the step, in the order of ``out[5 m:]``.
DIAGNOSTIC_NAMES = ("theta_dev_norm", "eps_over_m", "m2", "alarm", "psi_norm", "lambda_norm")
N_DIAG = len(DIAGNOSTIC_NAMES)

# --- indices into ci --------------------------------------------------------------------------------
# dimensions and flags
I_N, I_M, I_NOM, I_NF, I_NR, I_KD = 0, 1, 2, 3, 4, 5
I_ADAPT, I_BIAS, I_EXACT, I_TBOUND, I_BBOUND, I_PSIMIN, I_SIGMA = 6, 7, 8, 9, 10, 11, 12
I_PSI_STATE, I_PSI_OUT = 13, 14
# offsets of constants in cf
(C_XHAT, C_UHAT, C_COUT, C_YHAT, C_XI, C_THETA0, C_PSI0, C_LAM0, C_MASK, C_GT, C_DT,
 C_FPHI, C_FG0, C_FG1, C_ZC, C_ZD, C_PPHI, C_PG0, C_PC, C_EC, C_ED,
 C_RPHI, C_RG0, C_RG1, C_RC, C_RD, C_LO, C_HI, C_BB, C_PFLOOR, C_PSIGN, C_SCAL) = range(15, 47)
# offsets of the state in st
(S_THETA, S_PSI, S_LAM, S_WZ, S_VZ, S_WP, S_WE, S_VE, S_WR, S_VR, S_UPREV, S_FLAGS, S_WORK) = range(47, 60)
# the heading-aligned frame (mrac.heading_frame_state): flag, state indices phi, theta, phid, thetad, psi,
# psid (-1: absent) and the two inputs it rotates
I_HFRAME, I_HF_PHI, I_HF_THETA, I_HF_PHID, I_HF_THETAD, I_HF_PSI, I_HF_PSID, I_HF_UA, I_HF_UB = range(60, 69)
# drift compensation (mrac.drift_torque): flag, offset of [M^-1 of eq. 4 (16), w_min^2, w_max^2, J_x, J_y, J_z, J_r]
I_DRIFT, C_DRIFT = 69, 70
# disturbance observer (control/disturbance.py): flag, offsets of its constants (cf) and state (st)
I_DOB, C_DOB, S_DOB = 71, 72, 73
I_DEG = 74  # m interactor degrees l_i
# I_DEG + m: m column indices of the Psi entries that carry the sign of D (psi_min_rel)
N_CI_FIXED = 74
# scalars at cf[C_SCAL + k]
K_H, K_GT, K_GP, K_GL, K_DEAD, K_DECAY, K_ALARM, K_BIASV, K_THETA0N, K_HFRATIO = range(10)
N_SCALARS = 10
# state flags at st[S_FLAGS + k]: started (a first sample has been seen), alarm latched
F_STARTED, F_LATCHED, F_HIT = 0, 1, 2
#: Taylor terms of :func:`integral_of_decay` (as the specification's default)
DECAY_TERMS = 14


class _Packer:
    """Concatenates named float blocks into one flat array and records their offsets."""

    def __init__(self) -> None:
        self.blocks: list[np.ndarray] = []
        self.size = 0

    def add(self, a) -> int:
        a = np.ascontiguousarray(np.asarray(a, dtype=float)).ravel()
        off = self.size
        self.blocks.append(a)
        self.size += a.size
        return off

    def array(self) -> np.ndarray:
        return np.concatenate(self.blocks) if self.blocks else np.zeros(0)


def pack_controller(spec: MRACController) -> tuple[np.ndarray, np.ndarray, int]:
    """(cf, ci, state size) of the compiled step for the specification controller *spec*.

    Every matrix is read off *spec* (its filters, LDS factors, bounds): nothing is designed again.
    """
    cfg = spec.config
    n, m, nom = spec.n, spec.m, spec.n_omega
    zf, pf = spec.zeta_filter, spec.phi_filter
    nf = zf.order
    nr = max(rm.order for rm in spec.ref_models)
    kd = max(spec.degrees) + 1
    ci = np.zeros(N_CI_FIXED + 2 * m, dtype=np.int64)
    ci[I_N], ci[I_M], ci[I_NOM], ci[I_NF], ci[I_NR], ci[I_KD] = n, m, nom, nf, nr, kd
    rb = cfg.robust
    ci[I_ADAPT] = int(cfg.adapt)
    ci[I_BIAS] = int(cfg.bias)
    ci[I_EXACT] = int(cfg.integrator == "exact")
    ci[I_TBOUND] = int(rb.theta_bound_rel is not None)
    ci[I_BBOUND] = int(rb.bias_bound is not None and cfg.bias)
    ci[I_PSIMIN] = int(rb.psi_min_rel is not None)
    ci[I_SIGMA] = int(rb.sigma > 0)
    ci[I_PSI_STATE] = -1 if spec.psi_index is None else spec.psi_index
    ci[I_PSI_OUT] = -1 if spec.psi_output is None else spec.psi_output
    ci[I_DEG : I_DEG + m] = spec.degrees
    hf = spec.frame
    ci[I_HFRAME] = int(hf is not None)
    if hf is not None:
        ci[I_HF_PHI], ci[I_HF_THETA] = hf.att
        ci[I_HF_PHID], ci[I_HF_THETAD] = hf.att_rate if hf.att_rate is not None else (-1, -1)
        ci[I_HF_PSI] = hf.psi
        ci[I_HF_PSID] = -1 if hf.psi_rate is None else hf.psi_rate
        ci[I_HF_UA], ci[I_HF_UB] = hf.inputs

    pk = _Packer()
    ci[C_XHAT] = pk.add(spec.plant.x_hat)
    ci[C_UHAT] = pk.add(spec.plant.u_hat)
    ci[C_COUT] = pk.add(spec.plant.C)
    ci[C_YHAT] = pk.add(spec.y_hat)
    xi = np.zeros((m, kd))
    for i, d in enumerate(spec.design.xi_m):
        xi[i, : len(d)] = d
    ci[C_XI] = pk.add(xi)
    ci[C_THETA0] = pk.add(spec.theta0)
    ci[C_PSI0] = pk.add(spec.psi0)
    lam0 = np.zeros((m, m))
    for i, v in enumerate(spec.lambda0):
        lam0[i, :i] = v
    ci[C_LAM0] = pk.add(lam0)
    ci[C_MASK] = pk.add(spec.mask.astype(float))
    ci[C_GT] = pk.add(spec.gamma_theta)
    ci[C_DT] = pk.add(spec.factors.D_theta)
    # F[omega] (first-order hold) and xi_m F[e] share f(s), the period and the hold: one Phi, G0, G1
    for a, b in ((zf.Phi, spec.ebar_filters[0].Phi), (zf.G0, spec.ebar_filters[0].G0)):
        if not np.array_equal(a, b):
            raise ValueError("the F[omega] and xi_m F[e] filters must share their discretisation")
    ci[C_FPHI] = pk.add(zf.Phi)
    ci[C_FG0] = pk.add(zf.G0)
    ci[C_FG1] = pk.add(zf.G1)
    ci[C_ZC] = pk.add(zf.C[0])
    ci[C_ZD] = pk.add([zf.D[0]])
    ci[C_PPHI] = pk.add(pf.Phi)
    ci[C_PG0] = pk.add(pf.G0)
    ci[C_PC] = pk.add(pf.C[0])
    ci[C_EC] = pk.add(np.vstack([flt.C[0] for flt in spec.ebar_filters]))
    ci[C_ED] = pk.add([flt.D[0] for flt in spec.ebar_filters])
    # reference models: orders differ per output, so each is padded to nr (the padding stays zero)
    rphi = np.zeros((m, nr, nr))
    rg0 = np.zeros((m, nr))
    rg1 = np.zeros((m, nr))
    rc = np.zeros((m, nr))
    rd = np.zeros(m)
    for i, rm in enumerate(spec.ref_models):
        o = rm.order
        rphi[i, :o, :o] = rm.Phi
        rg0[i, :o] = rm.G0[:, 0]
        rg1[i, :o] = rm.G1[:, 0]
        rc[i, :o] = rm.C[0]
        rd[i] = rm.D[0]
    ci[C_RPHI], ci[C_RG0], ci[C_RG1], ci[C_RC], ci[C_RD] = (pk.add(a) for a in (rphi, rg0, rg1, rc, rd))
    lo = np.full((nom, m), -np.inf)
    hi = np.full((nom, m), np.inf)
    if rb.theta_bound_rel is not None:
        lo = spec.theta0 - rb.theta_bound_rel * spec._theta_scale
        hi = spec.theta0 + rb.theta_bound_rel * spec._theta_scale
        if cfg.bias:
            lo[-1], hi[-1] = -np.inf, np.inf
    ci[C_LO], ci[C_HI] = pk.add(lo), pk.add(hi)
    bb = np.full(m, np.inf)
    if rb.bias_bound is not None and cfg.bias:
        bb = np.asarray(rb.bias_bound, dtype=float)
        if bb.shape != (m,):
            from quad_offboard.config import ConfigError

            raise ConfigError(f"robust.bias_bound needs {m} entries (one per input), got {bb.size}")
    ci[C_BB] = pk.add(bb)
    cols = np.argmax(spec.factors.perm, axis=0)
    ci[I_DEG + m : I_DEG + 2 * m] = cols
    floor = np.zeros(m) if rb.psi_min_rel is None else rb.psi_min_rel * np.abs(spec.psi0[np.arange(m), cols])
    ci[C_PFLOOR] = pk.add(floor)
    ci[C_PSIGN] = pk.add(np.sign(np.diag(spec.factors.D)))
    scal = np.zeros(N_SCALARS)
    scal[K_H] = spec.period_s
    scal[K_GT], scal[K_GP], scal[K_GL] = cfg.theta_gain, cfg.psi_gain, cfg.lambda_gain
    scal[K_DEAD] = rb.dead_zone
    scal[K_DECAY] = math.exp(-rb.sigma * spec.period_s)
    scal[K_ALARM] = cfg.alarm_theta_rel * float(np.linalg.norm(spec.theta0))
    scal[K_BIASV] = spec.bias_value
    scal[K_HFRATIO] = 1.0 if hf is None else hf.ratio
    ci[I_DRIFT] = int(spec.drift)
    drift = np.zeros(22)
    if spec.drift:
        v = spec.vehicle
        drift[:16] = np.linalg.inv(motor_mixer_matrix(v)).ravel()
        drift[16:] = (v.rotor_speed_min**2, v.rotor_speed_max**2, v.jx, v.jy, v.jz, v.jr)
    ci[C_DRIFT] = pk.add(drift)
    ci[I_DOB] = int(spec.dob_dc is not None)
    ci[C_DOB] = pk.add(spec.dob_dc if spec.dob_dc is not None else np.zeros(N_DC))
    ci[C_SCAL] = pk.add(scal)
    cf = pk.array()

    # the state
    sizes = [
        (S_THETA, nom * m), (S_PSI, m * m), (S_LAM, m * m), (S_WZ, nf * nom), (S_VZ, nom),
        (S_WP, nf * m), (S_WE, nf * m), (S_VE, m), (S_WR, m * nr), (S_VR, m), (S_UPREV, m), (S_FLAGS, 3),
        (S_DOB, N_DS),
        # scratch of the step (x_dev, omega, y, r, one filter state) and of the adaptation (zeta, zg,
        # phi, rho, e_bar, eps, ...; K, its integral and the five m x m matrices of the integral of decay)
        (S_WORK, 2 * n + 3 * nom + 10 * m + nr + nf + 7 * m * m + 16),
    ]
    off = 0
    for idx, size in sizes:
        ci[idx] = off
        off += size
    return cf, ci, off


@njit(cache=True)
def _matmul_into(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = a @ b for small square matrices (explicit loops: no BLAS call, no allocation)."""
    m = a.shape[0]
    for r in range(m):
        for c in range(m):
            acc = 0.0
            for q in range(m):
                acc += a[r, q] * b[q, c]
            out[r, c] = acc


@njit(cache=True)
def integral_of_decay(a: np.ndarray, h: float, w: np.ndarray, out: np.ndarray) -> None:
    """int_0^h expm(-A tau) d tau into *out* (m x m), the specification's scaling and squaring
    (:func:`quad_offboard.control.mrac.integral_of_decay`) with explicit loops; *w* is scratch of
    at least 5 m^2 floats."""
    m = a.shape[0]
    mm = m * m
    x = w[0:mm].reshape((m, m))
    term = w[mm : 2 * mm].reshape((m, m))
    e = w[2 * mm : 3 * mm].reshape((m, m))
    j = w[3 * mm : 4 * mm].reshape((m, m))
    tmp = w[4 * mm : 5 * mm].reshape((m, m))
    nrm = 0.0
    for r in range(m):
        s_row = 0.0
        for c in range(m):
            x[r, c] = -a[r, c] * h
            s_row += abs(x[r, c])
        nrm = max(nrm, s_row)
    s = int(math.ceil(math.log2(nrm / 0.25))) if nrm > 0.25 else 0
    scale = 2.0**s
    for r in range(m):
        for c in range(m):
            x[r, c] = x[r, c] / scale
            v = 1.0 if r == c else 0.0
            term[r, c] = v
            e[r, c] = v
            j[r, c] = v
    for k in range(1, DECAY_TERMS + 1):
        _matmul_into(term, x, tmp)
        for r in range(m):
            for c in range(m):
                t = tmp[r, c] / k
                term[r, c] = t
                e[r, c] += t
                j[r, c] += t / (k + 1)
    hs = h / scale
    for r in range(m):
        for c in range(m):
            out[r, c] = hs * j[r, c]
    for _ in range(s):
        # integral = integral + E @ integral; E = E @ E
        _matmul_into(e, out, tmp)
        for r in range(m):
            for c in range(m):
                out[r, c] += tmp[r, c]
        _matmul_into(e, e, tmp)
        for r in range(m):
            for c in range(m):
                e[r, c] = tmp[r, c]


@njit(cache=True)
def _wrap_angle(a: float) -> float:
    """a wrapped to (-pi, pi], as :func:`quad_offboard.control.mrac.wrap_angle`."""
    w = (a + math.pi) % (2.0 * math.pi) - math.pi
    return math.pi if w == -math.pi else w


@njit(cache=True)
def mrac_step(cf: np.ndarray, ci: np.ndarray, st: np.ndarray, x: np.ndarray, derivs: np.ndarray,
              out: np.ndarray) -> None:
    """One period of :meth:`MRACController.step` (eq. 24, 28, 35-44): reads the plant state *x* and the
    desired outputs' derivatives *derivs* (m x >= max l_i + 1), updates *st*, writes *out*."""
    n, m, nom, nr = ci[I_N], ci[I_M], ci[I_NOM], ci[I_NR]
    kd = ci[I_KD]
    adapt = ci[I_ADAPT] != 0
    bias = ci[I_BIAS] != 0
    sc = cf[ci[C_SCAL] : ci[C_SCAL] + N_SCALARS]
    x_hat = cf[ci[C_XHAT] : ci[C_XHAT] + n]
    u_hat = cf[ci[C_UHAT] : ci[C_UHAT] + m]
    c_out = cf[ci[C_COUT] : ci[C_COUT] + m * n].reshape((m, n))
    y_hat = cf[ci[C_YHAT] : ci[C_YHAT] + m]
    xi = cf[ci[C_XI] : ci[C_XI] + m * kd].reshape((m, kd))
    theta0 = cf[ci[C_THETA0] : ci[C_THETA0] + nom * m].reshape((nom, m))
    theta = st[ci[S_THETA] : ci[S_THETA] + nom * m].reshape((nom, m))
    flags = st[ci[S_FLAGS] : ci[S_FLAGS] + 3]
    started = flags[F_STARTED] != 0.0
    wk = st[ci[S_WORK] :]
    p = 0
    x_dev = wk[p : p + n]
    p += n
    omega = wk[p : p + nom]
    p += nom
    y_dev = wk[p : p + m]
    p += m
    r = wk[p : p + m]
    p += m
    xf = wk[p : p + n]
    p += n
    for k in range(n):
        xf[k] = x[k]
    x_in = x
    hframe = ci[I_HFRAME] != 0
    psi_meas = 0.0
    if hframe:
        # the heading-aligned frame (mrac.heading_frame_state): tilt about north and east
        psi_meas = x[ci[I_HF_PSI]]
        i_, j_ = ci[I_HF_PHI], ci[I_HF_THETA]
        a_, b_ = ci[I_HF_PHID], ci[I_HF_THETAD]
        if a_ >= 0:
            rr = x[ci[I_HF_PSID]] if ci[I_HF_PSID] >= 0 else 0.0
            xf[i_], xf[j_], xf[a_], xf[b_] = heading_frame_tilt(x[i_], x[j_], psi_meas, x[a_], x[b_], rr)
        else:
            xf[i_], xf[j_], _, _ = heading_frame_tilt(x[i_], x[j_], psi_meas, 0.0, 0.0, 0.0)
    dob = ci[I_DOB] != 0
    tilt_phi = tilt_theta = 0.0
    if dob:
        # the disturbance observer (control/disturbance.py), as MRACController.step calls it
        dc = cf[ci[C_DOB] : ci[C_DOB] + N_DC]
        ds = st[ci[S_DOB] : ci[S_DOB] + N_DS]
        i_, j_ = ci[I_HF_PHI], ci[I_HF_THETA]
        tilt_phi, tilt_theta = xf[i_], xf[j_]
        observer_update(dc, ds, x_in, tilt_phi, tilt_theta)
        dphi, dtheta = tilt_shift(dc, ds)
        xf[i_] += dphi
        xf[j_] += dtheta
    x = xf

    # deviation coordinates; the heading relative to the desired one (so a turn never wraps the error)
    for k in range(n):
        x_dev[k] = x[k] - x_hat[k]
    ps, po = ci[I_PSI_STATE], ci[I_PSI_OUT]
    if ps >= 0:
        ref = derivs[po, 0] if po >= 0 else x_hat[ps]
        x_dev[ps] = ref + _wrap_angle(x[ps] - ref) - x_hat[ps]
    # eq. 24: r_i = sum_j d_ij (y_d,i - y_hat_i)^(l_i - j)
    for i in range(m):
        li = ci[I_DEG + i]
        acc = 0.0
        for j in range(li + 1):
            dv = derivs[i, li - j]
            if li - j == 0:
                dv = dv - y_hat[i]
            acc += xi[i, j] * dv
        r[i] = acc
    # omega = [x - x_hat, r (, bias)] (eq. 28)
    for k in range(n):
        omega[k] = x_dev[k]
    for i in range(m):
        omega[n + i] = r[i]
    if bias:
        omega[nom - 1] = sc[K_BIASV]
    for i in range(m):
        acc = 0.0
        for k in range(n):
            acc += c_out[i, k] * x_dev[k]
        y_dev[i] = acc
    # reference models y_m = xi_m^{-1}(s)[r] (eq. 24), first-order hold on r
    rphi = cf[ci[C_RPHI] : ci[C_RPHI] + m * nr * nr].reshape((m, nr, nr))
    rg0 = cf[ci[C_RG0] : ci[C_RG0] + m * nr].reshape((m, nr))
    rg1 = cf[ci[C_RG1] : ci[C_RG1] + m * nr].reshape((m, nr))
    rc = cf[ci[C_RC] : ci[C_RC] + m * nr].reshape((m, nr))
    rd = cf[ci[C_RD] : ci[C_RD] + m]
    wr = st[ci[S_WR] : ci[S_WR] + m * nr].reshape((m, nr))
    vr = st[ci[S_VR] : ci[S_VR] + m]
    tmpv = wk[p : p + nr]
    p += nr
    ym = out[2 * m : 3 * m]
    for i in range(m):
        if started:
            vp = vr[i]
            dv = r[i] - vp
            for a in range(nr):
                acc = 0.0
                for b in range(nr):
                    acc += rphi[i, a, b] * wr[i, b]
                tmpv[a] = acc + rg0[i, a] * vp + rg1[i, a] * dv
            for a in range(nr):
                wr[i, a] = tmpv[a]
        vr[i] = r[i]
        acc = 0.0
        for a in range(nr):
            acc += rc[i, a] * wr[i, a]
        ym[i] = acc + rd[i] * r[i]
    e = out[3 * m : 4 * m]
    for i in range(m):
        e[i] = y_dev[i] - ym[i]
    diag = out[5 * m : 5 * m + N_DIAG]
    hit = False
    if adapt:
        hit = _adapt(cf, ci, st, wk[p:], omega, e, started, diag)
        flags[F_HIT] = 1.0 if hit else 0.0
    # u = u_hat + Theta^T omega (eq. 28)
    u = out[0:m]
    finite = True
    for j in range(m):
        acc = 0.0
        for k in range(nom):
            acc += theta[k, j] * omega[k]
        u[j] = acc
        if not math.isfinite(acc):
            finite = False
    uprev = st[ci[S_UPREV] : ci[S_UPREV] + m]
    for j in range(m):
        if not math.isfinite(u[j]):
            u[j] = 0.0
        uprev[j] = u[j]
        u[j] += u_hat[j]
    if hframe:
        # back to the vehicle's axes: [M_x, M_y] = J R(psi)^T J^-1 [M_x', M_y'] (mrac.heading_frame_input)
        c, s = math.cos(psi_meas), math.sin(psi_meas)
        ia, ib = ci[I_HF_UA], ci[I_HF_UB]
        ua, ub = u[ia], u[ib]
        ratio = sc[K_HFRATIO]
        u[ia] = c * ua + s * ratio * ub
        u[ib] = -s / ratio * ua + c * ub
    m_drift = wk[p : p + 3]
    p += 3
    m_all = wk[p : p + 3]
    p += 3
    for j in range(3):
        m_drift[j] = 0.0
        m_all[j] = 0.0
    if ci[I_DRIFT] != 0:
        # the physical drift (what the observer must not take for a disturbance), then with the frame terms
        dcf = cf[ci[C_DRIFT] : ci[C_DRIFT] + 22]
        _drift_torque(dcf, x_in, u, False, m_drift)
        _drift_torque(dcf, x_in, u, hframe, m_all)
        for j in range(3):
            u[1 + j] += m_all[j]
    if dob:
        dc = cf[ci[C_DOB] : ci[C_DOB] + N_DC]
        ds = st[ci[S_DOB] : ci[S_DOB] + N_DS]
        if n >= 12:
            for j in range(3):
                u[1 + j] -= ds[DS_TAU + j]
        u[0] -= dc[DC_MASS] * ds[DS_F + 2]
        observer_record(ds, x_in, tilt_phi, tilt_theta, u, m_drift)
    dev = 0.0
    for k in range(nom):
        for j in range(m):
            d = theta[k, j] - theta0[k, j]
            dev += d * d
    dev = math.sqrt(dev)
    if adapt:
        alarm = dev > sc[K_ALARM] or not math.isfinite(dev)
        if alarm:
            flags[F_LATCHED] = 1.0
        diag[0] = dev
        diag[3] = 1.0 if (alarm or hit or not finite) else 0.0
    else:
        diag[0] = dev
        diag[3] = 0.0 if finite else 1.0
    for i in range(m):
        out[m + i] = y_dev[i] + y_hat[i]
        ym[i] += y_hat[i]
        out[4 * m + i] = r[i]
    flags[F_STARTED] = 1.0


@njit(cache=True)
def _drift_torque(dc: np.ndarray, x: np.ndarray, u: np.ndarray, frame: bool, out: np.ndarray) -> None:
    """out = :func:`quad_offboard.control.mrac.drift_torque` (12-state plant)."""
    w2lo, w2hi, jx, jy, jz, jr = dc[16], dc[17], dc[18], dc[19], dc[20], dc[21]
    omega_r = 0.0
    for r in range(4):
        w2 = 0.0
        for k in range(4):
            w2 += dc[4 * r + k] * u[k]
        w2 = min(max(w2, w2lo), w2hi)
        w = math.sqrt(w2)
        # Omega_r = -w1 + w2 - w3 + w4
        omega_r += w if r % 2 == 1 else -w
    phi, theta, psi = x[3], x[4], x[5]
    phid, thetad, psid = x[9], x[10], x[11]
    m0 = -jx * (thetad * psid * (jy - jz) / jx - jr / jx * thetad * omega_r)
    m1 = -jy * (phid * psid * (jz - jx) / jy + jr / jy * phid * omega_r)
    m2 = -jz * (phid * thetad * (jx - jy) / jz)
    if frame:
        c, s = math.cos(psi), math.sin(psi)
        php, thp = c * phi - s * theta, s * phi + c * theta
        psidd = u[3] / jz
        dmx = jx * (2.0 * psid * (s * phid + c * thetad) + psidd * thp + psid * psid * php)
        dmy = -jy * (2.0 * psid * (c * phid - s * thetad) + psidd * php - psid * psid * thp)
        m0 += c * dmx + s * (jx / jy) * dmy
        m1 += -s * (jy / jx) * dmx + c * dmy
    out[0] = m0
    out[1] = m1
    out[2] = m2


@njit(cache=True)
def _foh_column(phi: np.ndarray, g0: np.ndarray, g1: np.ndarray, c: np.ndarray, d: float, w: np.ndarray,
                v_prev: np.ndarray, k: int, v: float, started: bool, tmp: np.ndarray) -> float:
    """Column *k* of a first-order-hold filter (VectorFilter.step): w_k <- Phi w_k + G0 v_prev + G1 (v - v_prev),
    then the output c w_k + d v; the first sample after a reset only records the input."""
    n = phi.shape[0]
    if started:
        vp = v_prev[k]
        dv = v - vp
        for a in range(n):
            acc = 0.0
            for b in range(n):
                acc += phi[a, b] * w[b, k]
            tmp[a] = acc + g0[a] * vp + g1[a] * dv
        for a in range(n):
            w[a, k] = tmp[a]
    v_prev[k] = v
    acc = 0.0
    for a in range(n):
        acc += c[a] * w[a, k]
    return acc + d * v


@njit(cache=True)
def _adapt(cf: np.ndarray, ci: np.ndarray, st: np.ndarray, wk: np.ndarray, omega: np.ndarray, e: np.ndarray,
           started: bool, diag: np.ndarray) -> bool:
    """Eq. 35-44 over the last period and the robust modifications; returns whether a bound was hit."""
    m, nom, nf = ci[I_M], ci[I_NOM], ci[I_NF]
    sc = cf[ci[C_SCAL] : ci[C_SCAL] + N_SCALARS]
    h = sc[K_H]
    gt, gp, gl = sc[K_GT], sc[K_GP], sc[K_GL]
    theta = st[ci[S_THETA] : ci[S_THETA] + nom * m].reshape((nom, m))
    psi = st[ci[S_PSI] : ci[S_PSI] + m * m].reshape((m, m))
    lam = st[ci[S_LAM] : ci[S_LAM] + m * m].reshape((m, m))
    fphi = cf[ci[C_FPHI] : ci[C_FPHI] + nf * nf].reshape((nf, nf))
    fg0 = cf[ci[C_FG0] : ci[C_FG0] + nf]
    fg1 = cf[ci[C_FG1] : ci[C_FG1] + nf]
    zc = cf[ci[C_ZC] : ci[C_ZC] + nf]
    zd = cf[ci[C_ZD]]
    wz = st[ci[S_WZ] : ci[S_WZ] + nf * nom].reshape((nf, nom))
    vz = st[ci[S_VZ] : ci[S_VZ] + nom]
    p = 0
    zeta = wk[p : p + nom]
    p += nom
    tmpv = wk[p : p + nf]
    p += nf
    # zeta = F[omega] (eq. 35), first-order hold
    for k in range(nom):
        zeta[k] = _foh_column(fphi, fg0, fg1, zc, zd, wz, vz, k, omega[k], started, tmpv)
    # phi = F[u] (eq. 39) of the input held over the last period (zero-order hold)
    phi = wk[p : p + m]
    p += m
    pphi = cf[ci[C_PPHI] : ci[C_PPHI] + nf * nf].reshape((nf, nf))
    pg0 = cf[ci[C_PG0] : ci[C_PG0] + nf]
    pc = cf[ci[C_PC] : ci[C_PC] + nf]
    wp = st[ci[S_WP] : ci[S_WP] + nf * m].reshape((nf, m))
    uprev = st[ci[S_UPREV] : ci[S_UPREV] + m]
    for j in range(m):
        if started:
            for a in range(nf):
                acc = 0.0
                for b in range(nf):
                    acc += pphi[a, b] * wp[b, j]
                tmpv[a] = acc + pg0[a] * uprev[j]
            for a in range(nf):
                wp[a, j] = tmpv[a]
            acc = 0.0
            for a in range(nf):
                acc += pc[a] * wp[a, j]
            phi[j] = acc
        else:
            phi[j] = 0.0
    # rho = Theta^T zeta - F[Theta^T omega] (eq. 39)
    rho = wk[p : p + m]
    p += m
    for j in range(m):
        acc = 0.0
        for k in range(nom):
            acc += theta[k, j] * zeta[k]
        rho[j] = acc - phi[j]
    # e_bar = xi_m F[e] (eq. 35): same f(s) and hold as zeta
    ebar = wk[p : p + m]
    p += m
    ec = cf[ci[C_EC] : ci[C_EC] + m * nf].reshape((m, nf))
    ed = cf[ci[C_ED] : ci[C_ED] + m]
    we = st[ci[S_WE] : ci[S_WE] + nf * m].reshape((nf, m))
    ve = st[ci[S_VE] : ci[S_VE] + m]
    for i in range(m):
        ebar[i] = _foh_column(fphi, fg0, fg1, ec[i], ed[i], we, ve, i, e[i], started, tmpv)
    # epsilon = [0, lambda_i^T eta_i] + e_bar + Psi rho (eq. 36, 39); eta_i = e_bar[:i]
    eps = wk[p : p + m]
    p += m
    eta2 = wk[p : p + m]
    p += m
    sum_eta2 = 0.0
    for i in range(m):
        acc = 0.0
        s2 = 0.0
        for j in range(i):
            acc += lam[i, j] * ebar[j]
            s2 += ebar[j] * ebar[j]
        eta2[i] = s2
        sum_eta2 += s2
        ps = 0.0
        for j in range(m):
            ps += psi[i, j] * rho[j]
        eps[i] = acc + ebar[i] + ps
    gth = cf[ci[C_GT] : ci[C_GT] + nom]
    zg = wk[p : p + nom]
    p += nom
    zz = 0.0
    for k in range(nom):
        zg[k] = gth[k] * zeta[k]
        zz += zeta[k] * zg[k]
    rr = 0.0
    for j in range(m):
        rr += rho[j] * rho[j]
    m2 = 1.0 + zz + rr + sum_eta2  # eq. 41
    en = 0.0
    for i in range(m):
        en += eps[i] * eps[i]
    eps_over_m = math.sqrt(en) / math.sqrt(m2)
    mask = cf[ci[C_MASK] : ci[C_MASK] + nom * m].reshape((nom, m))
    dt = cf[ci[C_DT] : ci[C_DT] + m * m].reshape((m, m))
    eps_int = wk[p : p + m]
    p += m
    dte = wk[p : p + m]
    p += m
    if eps_over_m > sc[K_DEAD]:
        if ci[I_EXACT] != 0:
            # K = gt Psi diag(G) D_theta + gp rho^T rho I + gl diag(eta_i^T eta_i); epsilon decays as
            # d eps/dt = -K eps / m^2 over the period: integrate exactly
            g = wk[p : p + m]
            p += m
            kk = wk[p : p + m * m].reshape((m, m))
            p += m * m
            integ = wk[p : p + m * m].reshape((m, m))
            p += m * m
            for j in range(m):
                acc = 0.0
                for k in range(nom):
                    acc += mask[k, j] * zg[k] * zeta[k]
                g[j] = acc
            for a in range(m):
                for b in range(m):
                    acc = 0.0
                    for j in range(m):
                        acc += psi[a, j] * g[j] * dt[j, b]
                    kk[a, b] = gt * acc
                kk[a, a] += gp * rr + gl * eta2[a]
            for a in range(m):
                for b in range(m):
                    kk[a, b] = kk[a, b] / m2
            integral_of_decay(kk, h, wk[p:], integ)
            for a in range(m):
                acc = 0.0
                for b in range(m):
                    acc += integ[a, b] * eps[b]
                eps_int[a] = acc
        else:
            for a in range(m):
                eps_int[a] = h * eps[a]
        ok = True
        for a in range(m):
            if not math.isfinite(eps_int[a]):
                ok = False
        if ok:
            for j in range(m):
                acc = 0.0
                for b in range(m):
                    acc += dt[j, b] * eps_int[b]
                dte[j] = acc
            for k in range(nom):
                for j in range(m):
                    theta[k, j] -= gt * mask[k, j] * zg[k] * dte[j] / m2  # eq. 42
            for a in range(m):
                for b in range(m):
                    psi[a, b] -= gp * eps_int[a] * rho[b] / m2  # eq. 43
            for i in range(1, m):
                for j in range(i):
                    lam[i, j] = lam[i, j] - gl * eps_int[i] * ebar[j] / m2  # eq. 44
    hit = _robustify(cf, ci, st)
    diag[1] = eps_over_m
    diag[2] = m2
    pn = 0.0
    for a in range(m):
        for b in range(m):
            pn += psi[a, b] * psi[a, b]
    diag[4] = math.sqrt(pn)
    ln = 0.0
    for i in range(m):
        for j in range(i):
            ln += lam[i, j] * lam[i, j]
    diag[5] = math.sqrt(ln)
    return hit


@njit(cache=True)
def _robustify(cf: np.ndarray, ci: np.ndarray, st: np.ndarray) -> bool:
    """Leakage, projection of Theta and of the bias row, and the floor on Psi's signed entries."""
    m, nom = ci[I_M], ci[I_NOM]
    sc = cf[ci[C_SCAL] : ci[C_SCAL] + N_SCALARS]
    theta = st[ci[S_THETA] : ci[S_THETA] + nom * m].reshape((nom, m))
    psi = st[ci[S_PSI] : ci[S_PSI] + m * m].reshape((m, m))
    lam = st[ci[S_LAM] : ci[S_LAM] + m * m].reshape((m, m))
    hit = False
    if ci[I_SIGMA] != 0:
        decay = sc[K_DECAY]
        theta0 = cf[ci[C_THETA0] : ci[C_THETA0] + nom * m].reshape((nom, m))
        psi0 = cf[ci[C_PSI0] : ci[C_PSI0] + m * m].reshape((m, m))
        lam0 = cf[ci[C_LAM0] : ci[C_LAM0] + m * m].reshape((m, m))
        for k in range(nom):
            for j in range(m):
                theta[k, j] = theta0[k, j] + decay * (theta[k, j] - theta0[k, j])
        for a in range(m):
            for b in range(m):
                psi[a, b] = psi0[a, b] + decay * (psi[a, b] - psi0[a, b])
        for i in range(1, m):
            for j in range(i):
                lam[i, j] = lam0[i, j] + decay * (lam[i, j] - lam0[i, j])
    if ci[I_TBOUND] != 0:
        lo = cf[ci[C_LO] : ci[C_LO] + nom * m].reshape((nom, m))
        hi = cf[ci[C_HI] : ci[C_HI] + nom * m].reshape((nom, m))
        for k in range(nom):
            for j in range(m):
                v = theta[k, j]
                # np.clip semantics: NaN stays NaN (and counts as a change)
                c = min(max(v, lo[k, j]), hi[k, j]) if not math.isnan(v) else v
                if c != v or math.isnan(v):
                    hit = True
                theta[k, j] = c
    if ci[I_BBOUND] != 0:
        bb = cf[ci[C_BB] : ci[C_BB] + m]
        for j in range(m):
            v = theta[nom - 1, j]
            c = min(max(v, -bb[j]), bb[j]) if not math.isnan(v) else v
            if c != v or math.isnan(v):
                hit = True
            theta[nom - 1, j] = c
    if ci[I_PSIMIN] != 0:
        floor = cf[ci[C_PFLOOR] : ci[C_PFLOOR] + m]
        sign = cf[ci[C_PSIGN] : ci[C_PSIGN] + m]
        for i in range(m):
            col = ci[I_DEG + m + i]
            if psi[i, col] * sign[i] < floor[i]:
                hit = True
                psi[i, col] = sign[i] * floor[i]
    return hit


def reset_state(spec: MRACController, cf: np.ndarray, ci: np.ndarray, st: np.ndarray, x: np.ndarray) -> None:
    """:meth:`MRACController.reset` on the flat state *st*: parameters to Theta_0, Psi_0, lambda_0,
    filters at rest, the reference models at rest or at the plant's output derivatives."""
    m, nom, nr = int(ci[I_M]), int(ci[I_NOM]), int(ci[I_NR])
    st[:] = 0.0
    observer_reset(st[ci[S_DOB] : ci[S_DOB] + N_DS])
    st[ci[S_THETA] : ci[S_THETA] + nom * m] = spec.theta0.ravel()
    st[ci[S_PSI] : ci[S_PSI] + m * m] = spec.psi0.ravel()
    lam = np.zeros((m, m))
    for i, v in enumerate(spec.lambda0):
        lam[i, :i] = v
    st[ci[S_LAM] : ci[S_LAM] + m * m] = lam.ravel()
    if spec.config.reference_model_init == "plant":
        xs = np.asarray(x, dtype=float)
        if spec.frame is not None:
            xs = heading_frame_state(xs, spec.frame)
        x_dev = spec._deviation(xs, None)
        wr = np.zeros((m, nr))
        for i, l in enumerate(spec.degrees):
            c = spec.plant.C[i]
            wr[i, :l] = [c @ np.linalg.matrix_power(spec.plant.A, j) @ x_dev for j in range(l)]
        st[ci[S_WR] : ci[S_WR] + m * nr] = wr.ravel()


class FastMRACController:
    """The compiled twin of an :class:`MRACController` (same Controller protocol, same outputs).

    Built from the specification object *spec*; attributes it does not define itself (``design``,
    ``factors``, ``config``, ``plant``, ...) are the specification's. ``theta``, ``psi`` and
    ``lambdas`` are views of the live compiled state.
    """

    compiled = JIT_AVAILABLE

    def __init__(self, spec: MRACController) -> None:
        self.spec = spec
        self.name = spec.name
        self.period_s = spec.period_s
        self.plant = spec.plant
        self.cf, self.ci, size = pack_controller(spec)
        self.st = np.zeros(size)
        self._m = spec.m
        self._adapt = bool(spec.config.adapt)
        self._kd = int(self.ci[I_KD])
        self.reset(0.0, spec.plant.x_hat.copy())
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) now, on a scratch copy of the state, so that the first
        period of a flight does not pay for it."""
        x = np.ascontiguousarray(self.spec.plant.x_hat, dtype=float)
        derivs = np.zeros((self._m, max(self._kd, 5)))
        out = np.empty(5 * self._m + N_DIAG)
        mrac_step(self.cf, self.ci, self.st.copy(), x, derivs, out)

    def __getattr__(self, name: str):
        # only called for attributes not found on self: the specification's design data
        return getattr(self.__dict__["spec"], name)

    @property
    def theta(self) -> np.ndarray:
        nom, m = int(self.ci[I_NOM]), self._m
        return self.st[self.ci[S_THETA] : self.ci[S_THETA] + nom * m].reshape(nom, m)

    @property
    def psi(self) -> np.ndarray:
        m = self._m
        return self.st[self.ci[S_PSI] : self.ci[S_PSI] + m * m].reshape(m, m)

    @property
    def lambdas(self) -> list[np.ndarray]:
        m = self._m
        lam = self.st[self.ci[S_LAM] : self.ci[S_LAM] + m * m].reshape(m, m)
        return [lam[i, :i].copy() for i in range(m)]

    @property
    def _hit_bound(self) -> bool:
        return bool(self.st[self.ci[S_FLAGS] + F_HIT])

    @property
    def _alarm_latched(self) -> bool:
        return bool(self.st[self.ci[S_FLAGS] + F_LATCHED])

    def reset(self, t: float, x: np.ndarray) -> None:
        """As :meth:`MRACController.reset`."""
        reset_state(self.spec, self.cf, self.ci, self.st, x)
        self.t0 = float(t)

    def step(self, t: float, x: np.ndarray, ref: ReferenceSample) -> ControlOutput:
        """As :meth:`MRACController.step`, in one compiled call."""
        m = self._m
        if not (isinstance(x, np.ndarray) and x.dtype == np.float64 and x.flags.c_contiguous):
            x = np.ascontiguousarray(x, dtype=float)
        d = ref.derivs
        if not (isinstance(d, np.ndarray) and d.dtype == np.float64 and d.flags.c_contiguous
                and d.shape[1] >= self._kd):
            d = np.ascontiguousarray(d, dtype=float)
            if d.shape[1] < self._kd:
                raise ValueError(f"the reference needs derivatives up to order {self._kd - 1}, got "
                                 f"{d.shape[1] - 1}")
        out = np.empty(5 * m + N_DIAG)
        mrac_step(self.cf, self.ci, self.st, x, d, out)
        if self._adapt:
            diag = {"theta_dev_norm": float(out[5 * m]), "eps_over_m": float(out[5 * m + 1]),
                    "m2": float(out[5 * m + 2]), "alarm": float(out[5 * m + 3]),
                    "psi_norm": float(out[5 * m + 4]), "lambda_norm": float(out[5 * m + 5])}
        else:
            diag = {"alarm": float(out[5 * m + 3]), "theta_dev_norm": float(out[5 * m])}
        return ControlOutput(u=out[0:m], y=out[m : 2 * m], y_m=out[2 * m : 3 * m], e=out[3 * m : 4 * m],
                             r=out[4 * m : 5 * m], diagnostics=diag)
