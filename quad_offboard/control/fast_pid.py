"""The ``pid`` baseline as one compiled step on flat arrays, so that the batch runner
(:mod:`quad_offboard.sim.batch`) flies it among the MRAC presets, many vehicles per compiled call.

:class:`~quad_offboard.control.pid.PIDController` is the readable specification (position P -> velocity
PID -> thrust vector -> attitude P -> PX4 rate PID -> desaturating mixer); :func:`pid_step` is the same
law written out with scalar loops, calling the *same* compiled PX4 kernels for the attitude and rate laws
(:mod:`quad_offboard.control.px4`). Every constant is taken from the specification object
(:func:`pack_pid`), so a change of gains or limits flows here; a change of the cascade itself is made
in :mod:`quad_offboard.control.pid` first and then here (``tests/sim/test_batch.py`` and
``tests/sim/test_campaign.py`` compare the two). The matrix-vector and dot products go through ``np.dot``
(BLAS, as numpy's ``@`` in the specification), not hand-written sums: the rotor-speed square root of the
gyroscopic term, sqrt(max(w^2, 0)), turns a rounding of a saturated rotor's w^2 = 0 into 1e-5 rad/s,
so the two must round alike.

Layout: ``cf`` constants at the ``C_*`` offsets below, ``st`` the state at the ``S_*`` offsets; the
outputs go to ``out`` as :func:`quad_offboard.control.fast.mrac_step` writes them: u, y, y_m (= y_d,
a PID has no reference model), e, r (= y_d), then zeros for the MRAC diagnostics.
"""

from __future__ import annotations

import math

import numpy as np

from quad_offboard.control.pid import PIDController
from quad_offboard.control.px4 import attitude as _att
from quad_offboard.control.px4.mixer import net_rotor_speed_w2
from quad_offboard.control.px4.rate_control import STATE_SIZE, body_rates_kernel, rate_torque_kernel
from quad_offboard.jit import njit

# constants
C_KP, C_KV, C_KI, C_KD = 0, 3, 6, 9          # position P, velocity P, I, D (3 each)
C_ILIM = 12                                   # velocity integral limit
C_VMAX = 13                                   # velocity setpoint clamp (3)
C_FF = 16                                     # feed-forward on (1) / off (0)
C_TAN_TILT = 17                               # tan(tilt_max)
C_THR_MIN = 18                                # thrust_min_fraction * thrust_max_n
C_THR_MAX = 19                                # thrust_max_fraction * thrust_max_n
C_KATT = 20                                   # attitude P (3)
C_RATE_MAX = 23                               # body-rate clamp (3)
C_MASS, C_G, C_H = 26, 27, 28                 # estimated mass, g, controller period
C_YAW_W = 29                                  # PX4 yaw weight
C_RG = 30                                     # rate gains, (6, 3) row-major
C_CUT, C_COMP = 48, 49                        # D-term cut-off (Hz), drift compensation on/off
C_JV = 50                                     # [J_x, J_y, J_z, J_r] (4)
C_TMAX = 54                                   # torque maxima (3)
C_MIXINV = 57                                 # inverse mixer, (4, 4) row-major
C_W2LO, C_W2HI, C_LAG = 73, 74, 75            # squared rotor-speed limits, rotor lag of the gyro term
N_CF = 76
# state
S_VINT, S_LASTV, S_HASV, S_OMEGA = 0, 3, 6, 7
S_RATE = 8                                    # the rate controller's state (STATE_SIZE)
S_FLAGS = S_RATE + STATE_SIZE                 # its saturation flags (6)
S_WORK = S_FLAGS + 6                          # its scratch (6)
S_RATES = S_WORK + 6                          # body rates (3)
S_TORQ = S_RATES + 3                          # torques (3)
N_ST = S_TORQ + 3


def pack_pid(ctrl: PIDController) -> np.ndarray:
    """The constants of *ctrl* (thrust-torque plant) as the ``cf`` array of :func:`pid_step`."""
    if ctrl.plant.kind != "thrust-torque":
        raise ValueError("the compiled pid step flies the thrust-torque plant")
    c, p, rc = ctrl.config, ctrl.params, ctrl.rate_control
    cf = np.zeros(N_CF)
    cf[C_KP:C_KP + 3] = c.position_p
    cf[C_KV:C_KV + 3] = c.velocity_p
    cf[C_KI:C_KI + 3] = c.velocity_i
    cf[C_KD:C_KD + 3] = c.velocity_d
    cf[C_ILIM] = c.velocity_integral_limit
    cf[C_VMAX:C_VMAX + 3] = c.velocity_max
    cf[C_FF] = 1.0 if c.feedforward else 0.0
    cf[C_TAN_TILT] = np.tan(np.radians(c.tilt_max_deg))
    cf[C_THR_MIN] = c.thrust_min_fraction * p.thrust_max_n
    cf[C_THR_MAX] = c.thrust_max_fraction * p.thrust_max_n
    k = np.asarray(c.attitude_p, dtype=float)
    cf[C_KATT:C_KATT + 3] = k
    cf[C_RATE_MAX:C_RATE_MAX + 3] = c.body_rate_max
    cf[C_MASS], cf[C_G], cf[C_H] = p.mass_kg, p.g, ctrl.period_s
    cf[C_YAW_W] = min(k[2] / k[0], 1.0) if k[0] > 0 else 1.0
    cf[C_RG:C_RG + 18] = rc.gains.as_array().ravel()
    cf[C_CUT] = float(rc.gains.d_cutoff_hz)
    cf[C_COMP] = 1.0 if rc.gains.drift_compensation else 0.0
    cf[C_JV:C_JV + 4] = [p.jx, p.jy, p.jz, p.jr]
    cf[C_TMAX:C_TMAX + 3] = rc.torque_max
    cf[C_MIXINV:C_MIXINV + 16] = ctrl._mix_inv.ravel()
    cf[C_W2LO], cf[C_W2HI] = p.rotor_speed_min ** 2, p.rotor_speed_max ** 2
    cf[C_LAG] = rc.gains.rotor_lag_s
    return cf


@njit(cache=True)
def _largest_scale(mi: np.ndarray, base: np.ndarray, part: np.ndarray, lo: float, hi: float) -> float:
    """The largest alpha <= 1 keeping mix_inv (base + alpha part) within [lo, hi] (pid.desaturate)."""
    alpha = 1.0
    w_base = np.dot(mi, base)
    w_part = np.dot(mi, part)
    for i in range(4):
        b, d = w_base[i], w_part[i]
        if d > 0 and b + d > hi:
            alpha = min(alpha, max(0.0, (hi - b) / d))
        elif d < 0 and b + d < lo:
            alpha = min(alpha, max(0.0, (lo - b) / d))
    return alpha


@njit(cache=True)
def pid_step(cf: np.ndarray, st: np.ndarray, x: np.ndarray, d: np.ndarray, out: np.ndarray) -> None:
    """One period of :meth:`PIDController.step` (thrust-torque plant) on the measured state *x* (12) and
    the desired outputs' derivatives *d* (4, kd; rows z, y, x, psi); see the module docstring."""
    h = cf[C_H]
    ff = cf[C_FF] > 0.5
    pos_d = np.array([d[2, 0], d[1, 0], d[0, 0]])
    vel_d = np.zeros(3)
    acc_d = np.zeros(3)
    if ff:
        vel_d[:] = (d[2, 1], d[1, 1], d[0, 1])
        acc_d[:] = (d[2, 2], d[1, 2], d[0, 2])
    psi_d = d[3, 0]
    psid_d = d[3, 1] if ff else 0.0
    has_last = st[S_HASV] > 0.5
    acc_sp = np.empty(3)
    for i in range(3):
        # position P -> velocity setpoint; velocity PID -> acceleration setpoint
        vs = cf[C_KP + i] * (pos_d[i] - x[i]) + vel_d[i]
        vs = min(max(vs, -cf[C_VMAX + i]), cf[C_VMAX + i])
        err = vs - x[6 + i]
        acc_meas = (x[6 + i] - st[S_LASTV + i]) / h if has_last else 0.0
        st[S_LASTV + i] = x[6 + i]
        vi = st[S_VINT + i] + cf[C_KI + i] * err * h
        vi = min(max(vi, -cf[C_ILIM]), cf[C_ILIM])
        st[S_VINT + i] = vi
        acc_sp[i] = cf[C_KV + i] * err + vi - cf[C_KD + i] * acc_meas + acc_d[i]
    st[S_HASV] = 1.0
    g, m = cf[C_G], cf[C_MASS]
    hover_scale = max(0.5, (g - st[S_VINT + 2]) / g)
    force = np.array([m * (acc_sp[0] - 0.0), m * (acc_sp[1] - 0.0), m * (acc_sp[2] - g)])
    force[0] *= hover_scale
    force[1] *= hover_scale
    force[2] = min(force[2], -cf[C_THR_MIN])
    horiz = math.hypot(force[0], force[1])
    max_h = -force[2] * cf[C_TAN_TILT]
    if horiz > max_h:
        s = max_h / horiz
        force[0] *= s
        force[1] *= s
    f_norm = math.sqrt(np.dot(force, force))
    if f_norm > cf[C_THR_MAX]:
        s = cf[C_THR_MAX] / f_norm
        for i in range(3):
            force[i] *= s
    q_d = _att.bodyz_to_attitude(-force, psi_d)
    q = _att.euler_to_quat(x[3], x[4], x[5])
    bz = _att.dcm_z(q)
    f_z = np.dot(force, bz)
    rate_ff = _att.yaw_rate_feedforward(x[3], x[4], psid_d)
    rate_sp = _att.attitude_control(q, q_d, cf[C_KATT:C_KATT + 3], cf[C_YAW_W], rate_ff,
                                    cf[C_RATE_MAX:C_RATE_MAX + 3], 0.0)
    rates = st[S_RATES:S_RATES + 3]
    body_rates_kernel(x, rates)
    torq = st[S_TORQ:S_TORQ + 3]
    rate_torque_kernel(x[3], x[4], rates, rate_sp, cf[C_RG:C_RG + 18].reshape(6, 3), cf[C_CUT], h, False,
                       st[S_OMEGA], cf[C_JV:C_JV + 4], cf[C_TMAX:C_TMAX + 3], cf[C_COMP] > 0.5,
                       st[S_FLAGS:S_FLAGS + 6], st[S_RATE:S_RATE + STATE_SIZE], st[S_WORK:S_WORK + 6], torq)
    # desaturate (pid.desaturate: roll/pitch scaled first, yaw gives way)
    mi = cf[C_MIXINV:C_MIXINV + 16].reshape(4, 4)
    lo, hi = cf[C_W2LO], cf[C_W2HI]
    thrust = np.array([f_z, 0.0, 0.0, 0.0])
    rp = np.array([0.0, torq[0], torq[1], 0.0])
    a_rp = _largest_scale(mi, thrust, rp, lo, hi)
    base = np.array([f_z, a_rp * torq[0], a_rp * torq[1], 0.0])
    a_yaw = _largest_scale(mi, base, np.array([0.0, 0.0, 0.0, torq[2]]), lo, hi)
    out[0], out[1], out[2], out[3] = f_z, a_rp * torq[0], a_rp * torq[1], a_yaw * torq[2]
    # the net rotor speed of the gyroscopic compensation next period (mixer.gyro_net_rotor_speed)
    w2 = np.dot(mi, out[0:4].copy())
    target = net_rotor_speed_w2(w2)
    limited = out[1] != torq[0] or out[2] != torq[1]
    lag = cf[C_LAG]
    if lag <= 0.0 or not limited:
        st[S_OMEGA] = target
    else:
        st[S_OMEGA] = st[S_OMEGA] + (target - st[S_OMEGA]) * (h / (lag + h))
    # y = C x (outputs z, y, x, psi), y_m = r = y_d, e = y - y_d; no MRAC diagnostics
    y = (x[2], x[1], x[0], x[5])
    for i in range(4):
        out[4 + i] = y[i]
        out[8 + i] = d[i, 0]
        out[12 + i] = y[i] - d[i, 0]
        out[16 + i] = d[i, 0]
    for i in range(20, out.shape[0]):
        out[i] = 0.0


class FastPIDController:
    """A :class:`PIDController` packed for the batch runner: ``cf`` its constants, ``st`` its state,
    ``ci`` empty (the MRAC layout's integers); attributes not found here are the specification's."""

    kind = 1

    def __init__(self, spec: PIDController) -> None:
        self.spec = spec
        self.cf = pack_pid(spec)
        self.ci = np.zeros(1, dtype=np.int64)
        self.st = np.zeros(N_ST)

    def __getattr__(self, name: str):
        return getattr(self.spec, name)

    def reset(self, t: float, x: np.ndarray) -> None:
        """The state of :meth:`PIDController.reset`: integrators, derivative memory, flags zero."""
        self.st[:] = 0.0
