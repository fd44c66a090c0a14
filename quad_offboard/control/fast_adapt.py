"""The compiled adaptive laws (:mod:`quad_offboard.control.fast`): eq. 41-44 for Theta, Psi and lambda_i with
the normalising signal m^2, integrated exactly over a period, and the robust modifications (projection of
Theta, the bias and Psi, sigma-modification, dead zone) of :class:`~quad_offboard.control.mrac.RobustConfig`."""

from __future__ import annotations

import math

import numpy as np

from quad_offboard.control.fast_layout import (
    C_BB,
    C_DT,
    C_EC,
    C_ED,
    C_FG0,
    C_FG1,
    C_FPHI,
    C_GT,
    C_HI,
    C_LAM0,
    C_LO,
    C_MASK,
    C_PC,
    C_PFLOOR,
    C_PG0,
    C_PPHI,
    C_PSI0,
    C_PSIGN,
    C_SCAL,
    C_THETA0,
    C_ZC,
    C_ZD,
    I_BBOUND,
    I_DEG,
    I_EXACT,
    I_M,
    I_NF,
    I_NOM,
    I_PSIMIN,
    I_SIGMA,
    I_TBOUND,
    K_DEAD,
    K_DECAY,
    K_GL,
    K_GP,
    K_GT,
    K_H,
    N_SCALARS,
    S_LAM,
    S_PSI,
    S_THETA,
    S_UPREV,
    S_VE,
    S_VZ,
    S_WE,
    S_WP,
    S_WZ,
)
from quad_offboard.control.fast_linalg import _foh_column, integral_of_decay
from quad_offboard.jit import njit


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
