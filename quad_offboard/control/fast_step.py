"""The compiled controller step :func:`mrac_step` (:mod:`quad_offboard.control.fast`): eq. 24, 28 and 35-40 for
one period on the flat arrays, with the drift compensation and the disturbance observer, calling the
adaptive laws of :mod:`quad_offboard.control.fast_adapt`."""

from __future__ import annotations

import math

import numpy as np

from quad_offboard.control.disturbance import (
    DC_MASS,
    DS_F,
    DS_TAU,
    N_DC,
    N_DS,
    observer_record,
    observer_update,
    tilt_shift,
)
from quad_offboard.control.fast_adapt import _adapt
from quad_offboard.control.fast_layout import (
    C_COUT,
    C_DOB,
    C_DRIFT,
    C_RC,
    C_RD,
    C_RG0,
    C_RG1,
    C_RPHI,
    C_SCAL,
    C_THETA0,
    C_UHAT,
    C_XHAT,
    C_XI,
    C_YHAT,
    F_HIT,
    F_LATCHED,
    F_STARTED,
    I_ADAPT,
    I_BIAS,
    I_DEG,
    I_DOB,
    I_DRIFT,
    I_HF_PHI,
    I_HF_PHID,
    I_HF_PSI,
    I_HF_PSID,
    I_HF_THETA,
    I_HF_THETAD,
    I_HF_UA,
    I_HF_UB,
    I_HFRAME,
    I_KD,
    I_M,
    I_N,
    I_NOM,
    I_NR,
    I_PSI_OUT,
    I_PSI_STATE,
    K_ALARM,
    K_BIASV,
    K_HFRATIO,
    N_DIAG,
    N_SCALARS,
    S_DOB,
    S_FLAGS,
    S_THETA,
    S_UPREV,
    S_VR,
    S_WORK,
    S_WR,
)
from quad_offboard.control.fast_linalg import _wrap_angle
from quad_offboard.control.mrac import heading_frame_tilt
from quad_offboard.jit import njit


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
