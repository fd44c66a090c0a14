"""The layout of the compiled controller (:mod:`quad_offboard.control.fast`): the indices of the three flat
arrays ``cf`` (constants), ``ci`` (dimensions, flags, offsets) and ``st`` (state and scratch), and the
packing of a specification :class:`~quad_offboard.control.mrac.MRACController` into them (its filters,
LDS factors, Theta_0, Psi_0, lambda_0, mask and bounds copied, never re-derived), and the reset of the
state as :meth:`MRACController.reset` does it."""

from __future__ import annotations

import math

import numpy as np

from quad_offboard.control.disturbance import (
    N_DC,
    N_DS,
    observer_reset,
)
from quad_offboard.control.mrac import MRACController, heading_frame_state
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
