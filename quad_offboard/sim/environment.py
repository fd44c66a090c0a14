"""What surrounds the in-process truth: motor lag, drag, mean wind + Dryden gusts, sensor noise
and measurement delay, for both loops of :func:`quad_offboard.sim.closed_loop.simulate` (the Python tick
loop and the compiled :func:`quad_offboard.sim.batch.fly_one`).

The models are the SITL's (:mod:`quad_offboard.vehicle.environment`, the kernels of
:mod:`quad_offboard.vehicle.truth`); only their random streams are drawn here, once, in Python with numpy
generators, so that both loops consume the *same arrays* and stay bit-equal:

* the wind at every physics sub-step, ``(n_steps, 3)`` NED m/s (one row when there are no gusts), as
  :meth:`DrydenWind.sample` gives it to the SITL's truth (wind enters eq. 5 only through the drag on the
  air-relative velocity);
* the sensor noise of every controller tick, ``(n_ticks, 12)`` (one zero row when there is none):
  position, attitude, velocity and body-rate (gyro) noise, applied by :func:`measure_state`;
* the delay as a whole number of physics steps (the controller at tick k reads the truth of step
  k n_sub - D, the initial state before t = 0: the vehicle held there, as the SITL's spawn hold).

Seeds: ``SeedSequence(seed).spawn(2)`` gives the wind and the noise streams, the split the SITL's
:class:`sitl.vehicle.TruthVehicle` uses, so how often the state is read never changes the wind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quad_offboard.jit import njit
from quad_offboard.scenario import TruthSpec
from quad_offboard.vehicle.environment import DragConfig, DrydenWind, NoiseConfig, WindConfig
from quad_offboard.vehicle.truth import N_OUT, N_WIND, OUT_WCMD, TC_G, TC_MASS, truth_motor_command

#: measure_state modes: the exact state; additive noise; additive noise with the gyro / attitude
#: round trip of the Euler rates (body rates measured, Euler rates recomputed at the measured attitude)
MEASURE_EXACT, MEASURE_ADDITIVE, MEASURE_GYRO = 0, 1, 2


@dataclass(frozen=True)
class TruthOptions:
    """The environment of one in-process flight: a scenario's ``truth:`` options with the in-process
    defaults filled in (ideal motors, no drag, still air, exact and current state, seed 0)."""

    motor_tau_s: float = 0.0
    drag: DragConfig | None = None
    wind: WindConfig | None = None
    noise: NoiseConfig | None = None
    delay_s: float = 0.0
    seed: int = 0

    @classmethod
    def of(cls, truth: TruthSpec, **overrides) -> TruthOptions:
        """The options of *truth*; each keyword that is not None replaces the scenario's (a campaign
        draw, :class:`quad_offboard.sim.batch.Draw`)."""
        vals = {"motor_tau_s": truth.motor_tau_s, "drag": truth.drag, "wind": truth.wind, "noise": truth.noise,
                "delay_s": truth.delay_s, "seed": truth.seed}
        vals.update({k: v for k, v in overrides.items() if v is not None})
        opts = cls(motor_tau_s=float(vals["motor_tau_s"] or 0.0), drag=vals["drag"], wind=vals["wind"],
                   noise=vals["noise"], delay_s=float(vals["delay_s"] or 0.0), seed=int(vals["seed"] or 0))
        if opts.wind is not None and opts.wind.active and (opts.drag is None or not opts.drag.translational):
            raise ValueError("wind acts through drag: give a translational drag coefficient with the wind")
        return opts

    def streams(self) -> tuple[np.random.Generator, np.random.Generator]:
        """(wind, noise) generators, independent, from ``seed`` (as the SITL splits its seed)."""
        wind_ss, noise_ss = np.random.SeedSequence(self.seed).spawn(2)
        return np.random.default_rng(wind_ss), np.random.default_rng(noise_ss)

    def delay_steps(self, physics_hz: float) -> int:
        """The delay in physics steps (rounded to the nearest; 0: the current state)."""
        return int(round(self.delay_s * physics_hz))

    def wind_rows(self, physics_hz: float, n_steps: int) -> np.ndarray:
        """The wind (NED, m/s) of each of *n_steps* physics sub-steps, C-contiguous: one row without
        gusts (the kernels broadcast it), else the Dryden stream of :class:`DrydenWind`."""
        if self.wind is None or not self.wind.active:
            return np.zeros((1, N_WIND))
        if not self.wind.gusty:
            return np.ascontiguousarray(np.asarray(self.wind.mean_ned_m_s, dtype=float).reshape(1, N_WIND))
        wind = DrydenWind(self.wind, 1.0 / physics_hz, self.streams()[0])
        return np.ascontiguousarray(wind.sample(max(1, n_steps)))

    def measure_mode(self) -> int:
        """How :func:`measure_state` treats the state (MEASURE_*)."""
        nz = self.noise
        if nz is None or not (nz.position_m or nz.velocity_m_s or nz.attitude_rad or nz.gyro_rad_s):
            return MEASURE_EXACT
        return MEASURE_GYRO if (nz.attitude_rad or nz.gyro_rad_s) else MEASURE_ADDITIVE

    def noise_rows(self, n_ticks: int) -> np.ndarray:
        """The sensor noise of every controller tick, (n_ticks, 12) in the layout of x_p (eq. 6) with the
        gyro (body-rate) noise in the rate slots; one zero row without noise."""
        if self.measure_mode() == MEASURE_EXACT:
            return np.zeros((1, 12))
        nz = self.noise
        assert nz is not None
        sigma = np.repeat([nz.position_m, nz.attitude_rad, nz.velocity_m_s, nz.gyro_rad_s], 3)
        return np.ascontiguousarray(self.streams()[1].standard_normal((max(1, n_ticks), 12)) * sigma)


def initial_rotor_speeds(tc: np.ndarray) -> np.ndarray:
    """Rotor speeds of hover (eq. 4 inverted for F_z = -m g) of the truth constants *tc*: the controller
    takes over a flying vehicle, so with motor lag the rotors must not start from rest. (With ideal
    motors the first sub-step overwrites them, so this changes nothing there.)"""
    out = np.zeros(N_OUT)
    truth_motor_command(tc, np.array([-tc[TC_MASS] * tc[TC_G], 0.0, 0.0, 0.0]), out)
    return out[OUT_WCMD:OUT_WCMD + 4].copy()


@njit(cache=True)
def measure_state(x: np.ndarray, noise_row: np.ndarray, mode: int, dst: np.ndarray) -> None:
    """dst[0:12] = what the controller reads of the (possibly delayed) true state *x* (eq. 6).

    MEASURE_EXACT: x itself. MEASURE_ADDITIVE: x + noise_row (position, attitude, velocity).
    MEASURE_GYRO: as additive for position, attitude and velocity, while the rates are measured as body
    rates (the gyro, eq. 2: [p, q, r] = W(phi, theta) [phi', theta', psi'] at the true attitude) plus the
    gyro noise, and turned back into Euler rates at the *measured* attitude, as the service does with the
    autopilot's telemetry. One compiled function for both loops, so they stay bit-equal.
    """
    if mode == 0:
        for j in range(12):
            dst[j] = x[j]
        return
    for j in range(9):
        dst[j] = x[j] + noise_row[j]
    if mode == 1:
        for j in range(9, 12):
            dst[j] = x[j]
        return
    phi, theta = x[3], x[4]
    cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    phid, thetad, psid = x[9], x[10], x[11]
    p = phid - psid * st + noise_row[9]
    q = thetad * cf + psid * sf * ct + noise_row[10]
    r = -thetad * sf + psid * cf * ct + noise_row[11]
    cfm, sfm = math.cos(dst[3]), math.sin(dst[3])
    ctm, ttm = math.cos(dst[4]), math.tan(dst[4])
    a = q * sfm + r * cfm
    dst[9] = p + a * ttm
    dst[10] = q * cfm - r * sfm
    dst[11] = a / ctm


__all__ = ["MEASURE_ADDITIVE", "MEASURE_EXACT", "MEASURE_GYRO", "TruthOptions", "initial_rotor_speeds",
           "measure_state"]
