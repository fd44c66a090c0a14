"""PX4's multicopter rate controller (``RateControl``), the one body-rate law of the project.

The law (the facts of PX4's ``src/lib/rate_control``), per axis i of [roll, pitch, yaw]::

    e_i   = omega_sp_i - omega_i
    tau_i = P_i e_i + I_i - D_i omega_dot_i + FF_i omega_sp_i          (normalised torque, -1..1)
    I_i  += f(e_i) K_I,i e_i dt, clamped to +-int_lim_i,  f(e) = max(0, 1 - (e / 400 deg/s)^2)

with no integration while landed, none further into a saturated direction (the mixer's flags, as PX4's
control allocator reports them, plus the output clamp here), D on the low-pass filtered derivative of
the *measured* rate (no setpoint kick; PX4 filters the gyro derivative at IMU_DGYRO_CUTOFF).

Why this law, and not the two it replaces: the in-process rate loop used J (P e + I) + omega x J omega
and the SITL inverted the estimated eq. 5 (Euler-angle accelerations, J, inertial and gyroscopic
drift). Both are model-based laws no autopilot flies; an offboard controller designed for the rate
plant meets PX4's law on a real vehicle, so this is the one to test it against. The output is
normalised torque: the caller maps it to N m through the vehicle's torque maxima
(docs/interfaces.md: M = tau * [roll, pitch, yaw]_torque_max_nm), so the gains are PX4's
(MC_ROLLRATE_P ...) and no inertia appears. A gain K in normalised units gives an angular
acceleration K tau_max / J per rad/s of error; :func:`normalised_gain` converts.

The *same* kernel, gains and rate fly ``simulate --plant rates`` (:mod:`quad_offboard.sim.rate_loop`)
and the SITL behind ``fly --output rates`` (:mod:`sitl.flight_control`), and the ``pid`` baseline.

One addition to PX4's law, switchable (``drift_compensation``, default on): the torque that cancels
eq. 5's inertial coupling and the rotors' gyroscopic moment J_r Omega_r from the estimated vehicle, the
body rates and the net rotor speed of the last mixer output. On the paper's vehicle a yaw torque of a
quarter of its maximum spreads the rotor speeds so far that J_r Omega_r / J_x is about 20 1/s, as large
as the roll/pitch loop's bandwidth; without the term (PX4's law alone, measured on the SITL) a 90 deg
heading change while translating overshoots by 13 deg and a combined roll/pitch/yaw rate step is left
0.3 rad/s off after 0.7 s, with any gains that keep the 250 Hz loop stable. A real PX4 vehicle has a
small J_r; set it to false to fly PX4's law exactly.

Everything runs as one compiled call per update (:func:`rate_torque_kernel`) on preallocated arrays:
no allocation, no numpy dispatch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quad_offboard.jit import njit
from quad_offboard.vehicle.params import VehicleParams

Vec3 = tuple[float, float, float]

#: PX4's I-term attenuation: the integrator's gain falls off with the square of the rate error over this
I_FACTOR_RATE = math.radians(400.0)

#: layout of the state vector of :func:`rate_control_kernel`
STATE_SIZE = 10  # [0:3] integral, [3:6] previous rate, [6:9] filtered angular acceleration, [9] has previous


@dataclass(frozen=True)
class RateControlGains:
    """Gains of :func:`rate_control_kernel` in PX4's units (normalised torque per rad/s error), per axis
    [roll, pitch, yaw]; PX4 parameter names in brackets.

    The defaults are tuned for the paper's vehicle at 250 Hz (the SITL's control period): roll/pitch
    P 0.2755 = 20 (rad/s^2)/(rad/s) x J_x / tau_max (0.02 / 1.452), I 0.826 = 60 x that, D 0.00413 =
    0.3 x that (the SITL's former tuning in acceleration units); yaw P 5.165 = 12 x J_z / tau_z,max
    (0.05 / 0.116), I 8.609 = 20 x that (retuned for this law: a yaw-rate step settles without the 8 %
    overshoot of 10 / 25). Bandwidths about 20 rad/s roll/pitch, 12 rad/s yaw: far above the offboard
    loops.
    """

    p: Vec3 = (0.2755, 0.2755, 5.165)             # MC_ROLLRATE_P, MC_PITCHRATE_P, MC_YAWRATE_P
    i: Vec3 = (0.8264, 0.8264, 8.609)             # MC_*RATE_I, 1/s
    d: Vec3 = (0.00413, 0.00413, 0.0)             # MC_*RATE_D, s
    ff: Vec3 = (0.0, 0.0, 0.0)                    # MC_*RATE_FF
    int_lim: Vec3 = (0.3, 0.3, 0.3)               # MC_RR_INT_LIM ... (normalised torque)
    #: clamp of the output (normalised torque); the mixer does the rest
    out_lim: Vec3 = (1.0, 1.0, 1.0)
    #: cut-off of the low-pass filter on the rate derivative of the D term, Hz (IMU_DGYRO_CUTOFF); 0 = none
    d_cutoff_hz: float = 30.0
    #: add the torque cancelling eq. 5's inertial and rotor-gyroscopic drift (see the module docstring)
    drift_compensation: bool = True
    #: time constant (s) of the rotor-speed lag the gyroscopic compensation assumes while the mixer
    #: saturates roll or pitch (mixer.gyro_net_rotor_speed); unsaturated it uses the command itself
    rotor_lag_s: float = 0.02

    def __post_init__(self) -> None:
        for name in ("p", "i", "d", "ff", "int_lim", "out_lim"):
            v = getattr(self, name)
            if len(v) != 3 or any(not math.isfinite(x) or x < 0 for x in v):
                raise ValueError(f"rate control {name}: need 3 finite values >= 0, got {list(v)}")
        if not all(x > 0 for x in self.out_lim):
            raise ValueError(f"rate control out_lim must be positive, got {list(self.out_lim)}")
        if not (math.isfinite(self.d_cutoff_hz) and self.d_cutoff_hz >= 0):
            raise ValueError(f"rate control d_cutoff_hz must be >= 0, got {self.d_cutoff_hz}")
        if not (math.isfinite(self.rotor_lag_s) and 0 <= self.rotor_lag_s <= 1):
            raise ValueError(f"rate control rotor_lag_s must be in [0, 1] s, got {self.rotor_lag_s}")

    def as_array(self) -> np.ndarray:
        """The (6, 3) gain matrix of the kernels: rows p, i, d, ff, int_lim, out_lim."""
        return np.array([self.p, self.i, self.d, self.ff, self.int_lim, self.out_lim], dtype=np.float64)


def normalised_gain(accel_gain: float, inertia: float, torque_max: float) -> float:
    """The normalised-torque gain giving *accel_gain* (rad/s^2 per unit of input) on a vehicle with
    this *inertia* (kg m^2) and *torque_max* (N m): K = accel_gain J / tau_max."""
    return accel_gain * inertia / torque_max


@njit(cache=True)
def rate_control_kernel(rate: np.ndarray, rate_sp: np.ndarray, gains: np.ndarray, d_cutoff_hz: float,
                        dt: float, landed: bool, sat_pos: np.ndarray, sat_neg: np.ndarray,
                        state: np.ndarray, out: np.ndarray) -> None:
    """One update of the law of the module docstring: normalised torque into *out* (3), *state* (10)
    updated in place. *sat_pos* / *sat_neg* (3, 0 or 1): the mixer could not give more / less torque."""
    alpha = 1.0 if d_cutoff_hz <= 0.0 else 1.0 - math.exp(-2.0 * math.pi * d_cutoff_hz * dt)
    has_prev = state[9] > 0.5
    for i in range(3):
        if has_prev:  # derivative of the measured rate, low-pass filtered (PX4: the gyro derivative)
            state[6 + i] += alpha * ((rate[i] - state[3 + i]) / dt - state[6 + i])
        state[3 + i] = rate[i]
        err = rate_sp[i] - rate[i]
        tau = gains[0, i] * err + state[i] - gains[2, i] * state[6 + i] + gains[3, i] * rate_sp[i]
        lim = gains[5, i]
        # integrate with the integrator of *before* this output (PX4 order), never further into a limit
        pos = sat_pos[i] > 0.5 or tau >= lim
        neg = sat_neg[i] > 0.5 or tau <= -lim
        out[i] = min(max(tau, -lim), lim)
        if landed:
            continue
        if pos:
            err = min(err, 0.0)
        if neg:
            err = max(err, 0.0)
        f = err / I_FACTOR_RATE
        f = max(0.0, 1.0 - f * f)
        v = state[i] + f * gains[1, i] * err * dt
        if math.isfinite(v):
            state[i] = min(max(v, -gains[4, i]), gains[4, i])
    state[9] = 1.0


@njit(cache=True)
def body_rates_kernel(x_p: np.ndarray, out: np.ndarray) -> None:
    """Body rates [p, q, r] (the gyro) of the 12-state x_p of eq. 6 (ZYX Euler angles and their rates)."""
    sf, cf = math.sin(x_p[3]), math.cos(x_p[3])
    st, ct = math.sin(x_p[4]), math.cos(x_p[4])
    out[0] = x_p[9] - x_p[11] * st
    out[1] = x_p[10] * cf + x_p[11] * sf * ct
    out[2] = -x_p[10] * sf + x_p[11] * cf * ct


@njit(cache=True)
def drift_compensation(phi: float, theta: float, rate: np.ndarray, omega_r: float, jv: np.ndarray,
                       out: np.ndarray) -> None:
    """Torque (N m) cancelling the rate-independent drift of eq. 5 -- inertial coupling and the
    gyroscopic moment J_r Omega_r of the rotors -- from the attitude, the body rates and the net rotor
    speed. *jv* = [J_x, J_y, J_z, J_r] of the estimated vehicle."""
    sf, cf = math.sin(phi), math.cos(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    a = rate[1] * sf + rate[2] * cf
    phid = rate[0] + a * tt
    thetad = rate[1] * cf - rate[2] * sf
    psid = a / ct
    out[0] = -(thetad * psid * (jv[1] - jv[2]) - jv[3] * thetad * omega_r)
    out[1] = -(phid * psid * (jv[2] - jv[0]) + jv[3] * phid * omega_r)
    out[2] = -(phid * thetad * (jv[0] - jv[1]))


@njit(cache=True)
def rate_torque_kernel(phi: float, theta: float, rate: np.ndarray, rate_sp: np.ndarray, gains: np.ndarray,
                       d_cutoff_hz: float, dt: float, landed: bool, omega_r: float, jv: np.ndarray,
                       torque_max: np.ndarray, compensate: bool, flags: np.ndarray, state: np.ndarray,
                       work: np.ndarray, out: np.ndarray) -> None:
    """The autopilot's rate loop: :func:`rate_control_kernel` (normalised, into ``work[0:3]``) times the
    torque maxima, plus :func:`drift_compensation` if *compensate*, clamped to +-torque_max: N m into
    *out*. *flags* (6): [0:3] saturated upwards, [3:6] downwards, from the previous period (the mixer's
    report and this clamp, PX4's allocator feedback); the clamp's part is refreshed here."""
    tau = work[0:3]
    rate_control_kernel(rate, rate_sp, gains, d_cutoff_hz, dt, landed, flags[0:3], flags[3:6], state, tau)
    comp = work[3:6]
    comp[:] = 0.0
    if compensate:
        drift_compensation(phi, theta, rate, omega_r, jv, comp)
    for i in range(3):
        m = tau[i] * torque_max[i] + comp[i]
        out[i] = min(max(m, -torque_max[i]), torque_max[i])
        flags[i] = 1.0 if m >= torque_max[i] else 0.0
        flags[3 + i] = 1.0 if m <= -torque_max[i] else 0.0


class RateController:
    """The autopilot's rate loop with its state: :func:`rate_torque_kernel` for one vehicle (the SITL's
    and the in-process loop's, so both are one object type stepping one kernel)."""

    def __init__(self, params: VehicleParams, gains: RateControlGains | None = None) -> None:
        self.gains = gains or RateControlGains()
        self._g = self.gains.as_array()
        self._cut = float(self.gains.d_cutoff_hz)
        self._comp = bool(self.gains.drift_compensation)
        self.torque_max = np.array([params.roll_torque_max_nm, params.pitch_torque_max_nm,
                                    params.yaw_torque_max_nm])
        self._jv = np.array([params.jx, params.jy, params.jz, params.jr])
        self.state = np.zeros(STATE_SIZE)
        #: saturation flags for the next update: [0:3] upwards, [3:6] downwards
        self.flags = np.zeros(6)
        self._work = np.zeros(6)
        self._out = np.zeros(3)

    def reset(self) -> None:
        """Forget the integrator, the derivative memory and the saturation flags."""
        self.state[:] = 0.0
        self.flags[:] = 0.0

    def reset_integral(self) -> None:
        """Zero the integrators only (PX4 resets them on the ground)."""
        self.state[0:3] = 0.0

    @property
    def integral(self) -> np.ndarray:
        """The integrator (normalised torque), a view."""
        return self.state[0:3]

    @property
    def torque_sp(self) -> np.ndarray:
        """The last output of PX4's law before the N m mapping (normalised torque), a view."""
        return self._work[0:3]

    def mixer_limited(self, limited: np.ndarray) -> None:
        """The mixer's report (+1 / -1 / 0 per torque axis) for the next update's anti-windup."""
        for i in range(3):
            if limited[i] > 0:
                self.flags[i] = 1.0
            elif limited[i] < 0:
                self.flags[3 + i] = 1.0

    def update(self, phi: float, theta: float, rate: np.ndarray, rate_sp: np.ndarray, dt: float,
               landed: bool = False, omega_r: float = 0.0) -> np.ndarray:
        """Torque (N m, the internal buffer: copy it to keep it) for the measured body *rate* and the
        setpoint *rate_sp* (rad/s) at roll *phi*, pitch *theta*, with net rotor speed *omega_r*."""
        rate_torque_kernel(float(phi), float(theta), rate, rate_sp, self._g, self._cut, float(dt), bool(landed),
                           float(omega_r), self._jv, self.torque_max, self._comp, self.flags, self.state,
                           self._work, self._out)
        return self._out
