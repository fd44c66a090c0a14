"""The SITL's truth model: the shared nonlinear quadrotor (eq. 1-5) driven through its motors.

Per physics sub-step (``physics_rate_hz``) the commanded wrench u = [F_z, M_x, M_y, M_z] goes through

1. the inverse of eq. 4 (:func:`quad_offboard.vehicle.inverse_motor_map`), clipped at the rotor-speed
   limits, so thrust and torques saturate as on a real vehicle;
2. a first-order motor lag on each rotor speed (time constant ``motor_tau_s``, exact exponential
   update; 0 = ideal motors);
3. eq. 4 (:func:`quad_offboard.vehicle.motor_map`) with the scripted ``motor_efficiency`` losses;
4. eq. 5 (:func:`quad_offboard.vehicle.dynamics`) with the gyroscopic term of the net rotor speed
   (:func:`quad_offboard.vehicle.net_rotor_speed`), aerodynamic drag on the air-relative velocity
   (mean wind plus Dryden gusts, :mod:`sitl.wind`), the scripted forces and torques and payload mass
   steps (:func:`quad_offboard.scenario.disturbance_at`), integrated by RK4 (as
   :func:`quad_offboard.vehicle.rk4_step`);
5. ground contact at z = 0 (local NED, z down): the vehicle rests on the ground until the thrust
   exceeds its weight, never falls through, and reports ``landed``; a touchdown that is too fast or too
   tilted, or a near-ground tilt beyond ``crash_tilt_deg``, is a crash (``crashed``, ``crash_reason``).

Steps 1-4 are the compiled truth stepper of :mod:`quad_offboard.vehicle.truth`, the same
kernels ``quad_offboard simulate`` integrates (there with the scenario's ``truth:`` options, by default
ideal motors, no drag and no wind). A scenario's ``truth:`` options replace the ``physics:`` ones here
(:func:`with_truth_options`), so it flies the same environment in both. A step call
runs them once for all its sub-steps while the vehicle is airborne above ``crash_tilt_height_m``; on the
ground, held, crashed or near the ground each sub-step goes through the same kernels one by one so that
step 5 is checked after every sub-step.

Sensor noise and telemetry latency are applied in :meth:`TruthVehicle.measurement`.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque

import numpy as np

from quad_offboard.scenario import Disturbance, EstimatorReset, Event, TruthSpec, disturbance_at
from quad_offboard.vehicle import VehicleParams, euler_rates_to_body_rates, rotation_matrix
from quad_offboard.vehicle.environment import DragConfig, DrydenWind, NoiseConfig, WindConfig
from quad_offboard.vehicle.frames import FrameShift
from quad_offboard.vehicle.truth import (
    OUT_ACCEL,
    OUT_U,
    OUT_XNEW,
    DisturbanceSchedule,
    TruthStepper,
    no_disturbance_row,
    truth_derivative,
    truth_motor_command,
    truth_motor_step,
    truth_rk4,
    truth_substeps,
)
from sitl.measurement import Measurement, euler_to_quaternion
from sitl.physics_config import (
    GroundConfig,
    HomeConfig,
    SitlPhysicsConfig,
    physics_config_from_dict,
    with_truth_options,
)

GRAVITY_NED = np.array([0.0, 0.0, 1.0])

# DragConfig, NoiseConfig, WindConfig and DrydenWind: one model shared with the in-process simulation
# (quad_offboard.vehicle.environment); they, the physics configuration and the measurement importable from here
__all__ = ["DragConfig", "DrydenWind", "GroundConfig", "HomeConfig", "Measurement", "NoiseConfig",
           "SitlPhysicsConfig", "TruthVehicle", "WindConfig", "euler_to_quaternion", "physics_config_from_dict",
           "with_truth_options"]


class TruthVehicle:
    """The simulated vehicle. ``estimated`` is what the autopilot believes (the vehicle YAML);
    ``truth`` scales it to the true plant (mass and inertia, paper §5)."""

    def __init__(self, estimated: VehicleParams, truth: TruthSpec | None = None,
                 config: SitlPhysicsConfig | None = None, events: tuple[Event, ...] | list[Event] = (),
                 seed: int | None = None, estimator_resets: tuple[EstimatorReset, ...] = ()) -> None:
        truth = truth or TruthSpec()
        # a scenario's truth options (motor lag, drag, wind, noise, delay, seed) replace the physics ones
        self.config = with_truth_options(config or SitlPhysicsConfig(), truth)
        self.estimated = estimated
        #: the true plant (eq. 5 parameters)
        self.params = estimated.scaled(truth.mass_scale, truth.inertia_scale)
        self.events = tuple(events)
        #: the estimator's frame resets, in scenario time order, with the composed shift from each on
        self._frames: list[tuple[float, FrameShift]] = []
        shift = FrameShift()
        for r in sorted(estimator_resets, key=lambda r: r.t_s):
            shift = shift.then(r.shift)
            self._frames.append((r.t_s, shift))
        # independent streams for the wind and the sensor noise: how often telemetry is read must not
        # change the wind the vehicle flies through
        wind_seed, noise_seed = np.random.SeedSequence(self.config.seed if seed is None else seed).spawn(2)
        self._rng = np.random.default_rng(noise_seed)
        self.substep_s = 1.0 / self.config.physics_rate_hz
        self._wind = DrydenWind(self.config.wind, self.substep_s, np.random.default_rng(wind_seed))
        self._no_disturbance = Disturbance(np.zeros(3), np.zeros(3), 1.0, np.ones(4))
        # the compiled truth (eq. 4 + lag + eq. 5 + drag, RK4); its z guard hands the sub-steps that end
        # within crash_tilt_height_m of the ground back to the per-sub-step ground and crash logic
        self._stepper = TruthStepper(self.params, self.config.motor_tau_s, self.config.drag,
                                     z_guard=-self.config.ground.crash_tilt_height_m)
        self._tc, self._work = self._stepper.tc, self._stepper.out
        self._u_view = self._work[OUT_U:OUT_U + 4]
        self._xdot = np.zeros(12)
        self._schedule = DisturbanceSchedule(self.events)
        self._no_dist_rows = no_disturbance_row()
        # without gusts the wind is its constant mean: one row the kernels broadcast
        self._still_wind = None if self.config.wind.gusty else np.ascontiguousarray(
            np.asarray(self.config.wind.mean_ned_m_s, dtype=float).reshape(1, 3))
        self.t = 0.0
        self.x = np.zeros(12)
        self.rotor_speeds = np.zeros(4)
        self.u_applied = np.zeros(4)
        self.landed = True
        self.crashed = False
        self.crash_reason: str | None = None
        self.held = False
        self.events_t0: float | None = None
        self.steps = 0
        self._accel_ned = np.zeros(3)
        self._noisy_sensors = any(dataclasses.astuple(self.config.noise))
        #: sensor samples, oldest first: (time, x, rotor speeds, accel NED, landed) or a Measurement
        #: once read (built lazily: most physics steps are never looked at)
        self._samples: deque[tuple | Measurement] = deque()
        self._record()

    # --- set-up -------------------------------------------------------------------------------------

    def spawn(self, x0: np.ndarray, hold: bool = False) -> None:
        """Place the vehicle at state *x0* (eq. 6, local NED). Airborne with *hold*: held still at x0
        until :meth:`release_hold`; at or below z = 0: resting on the ground (landed)."""
        x0 = np.array(x0, dtype=float)
        if x0.shape != (12,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"spawn: x0 must be 12 finite numbers (eq. 6), got {x0.tolist()}")
        self.x = x0
        self.crashed, self.crash_reason = False, None
        if x0[2] >= 0.0:
            self._rest_on_ground()
            self.held = False
        else:
            self.landed = False
            self.held = bool(hold)
        self._accel_ned = np.zeros(3)
        self._samples.clear()
        self._record()

    def release_hold(self) -> None:
        """Let a held vehicle go (offboard has engaged): the integration starts from the spawn state."""
        self.held = False

    def start_events(self, t0: float | None = None) -> None:
        """Scenario t = 0 is now (or sim time *t0*): scripted events are timed from it."""
        self.events_t0 = self.t if t0 is None else float(t0)

    @property
    def scenario_time(self) -> float | None:
        """Seconds since :meth:`start_events`, or None before."""
        return None if self.events_t0 is None else self.t - self.events_t0

    @property
    def wind_ned(self) -> np.ndarray:
        return self._wind.velocity_ned

    # --- stepping -------------------------------------------------------------------------------------

    def disturbance(self, t: float | None = None) -> Disturbance:
        """The scripted events acting at sim time *t* (default now; none before :meth:`start_events`)."""
        if self.events_t0 is None or not self.events:
            return self._no_disturbance
        return disturbance_at(self.events, (self.t if t is None else t) - self.events_t0)

    def _dist_rows(self, t_start: float, h: float, n: int) -> np.ndarray:
        """Disturbance rows (quad_offboard.vehicle.truth layout) for the n sub-steps from *t_start*."""
        if self.events_t0 is None or not self.events:
            return self._no_dist_rows
        # events are sampled at the middle of the sub-step, so an event time that falls on a
        # sub-step boundary is not moved by a rounding error in t
        t = t_start + (np.arange(n) + 0.5) * h
        return self._schedule.rows(t - self.events_t0)

    def step(self, dt: float, u_cmd: np.ndarray) -> None:
        """Advance the truth by *dt* seconds with the wrench *u_cmd* = [F_z, M_x, M_y, M_z] commanded
        (held over dt, integrated in sub-steps of at most 1 / physics_rate_hz)."""
        u_cmd = np.ascontiguousarray(u_cmd, dtype=float)
        if u_cmd.shape != (4,) or not all(map(math.isfinite, u_cmd.tolist())):
            raise ValueError(f"u_cmd must be 4 finite numbers [F_z, M_x, M_y, M_z], got {u_cmd.tolist()}")
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        n = max(1, int(math.ceil(dt * self.config.physics_rate_hz - 1e-9)))
        h = dt / n
        t_start = self.t
        dist_rows = self._dist_rows(t_start, h, n)
        # the wind advances every sub-step whatever the vehicle does (its stream must not depend on it)
        wind_rows = self._still_wind if self._still_wind is not None else self._wind.sample(n)
        done = 0
        if not (self.held or self.crashed or self.landed):
            # airborne: one compiled call; it stops before a sub-step that would end near the ground
            x, w = self.x.copy(), self.rotor_speeds.copy()
            done = truth_substeps(self._tc, x, w, u_cmd, dist_rows, wind_rows, h, n, self._work)
            if done:
                self.x, self.rotor_speeds = x, w
                self.u_applied = self._u_view.copy()
                self._accel_ned = self._work[OUT_ACCEL:OUT_ACCEL + 3].copy()
                self.steps += done
        else:
            truth_motor_command(self._tc, u_cmd, self._work)  # inverse of eq. 4, saturated
        if done < n:
            self.rotor_speeds = self.rotor_speeds.copy()  # updated in place below; snapshots hold copies
            for i in range(done, n):
                self._substep(h, dist_rows[i if dist_rows.shape[0] > 1 else 0],
                              wind_rows[i if wind_rows.shape[0] > 1 else 0])
                self.steps += 1
        self.t = t_start + n * h
        self._record()

    def _substep(self, h: float, dist_row: np.ndarray, wind_row: np.ndarray) -> None:
        """One sub-step with ground contact and crash checks (the same kernels, one sub-step at a time)."""
        omega_r = truth_motor_step(self._tc, self.rotor_speeds, dist_row, h, self._work)
        self.u_applied = self._u_view.copy()
        if self.held or self.crashed:
            self._accel_ned = np.zeros(3)
            return
        if self.landed:
            truth_derivative(self._tc, self.x, self._u_view, omega_r, dist_row, wind_row, self._xdot)
            if self._xdot[8] >= 0.0:
                # resting on the ground: the ground carries the weight until the thrust exceeds it
                self._accel_ned = np.zeros(3)
                return
        x_prev = self.x
        truth_rk4(self._tc, x_prev, self._u_view, omega_r, dist_row, wind_row, h, self._work)
        x_new = self._work[OUT_XNEW:OUT_XNEW + 12].copy()
        self._accel_ned = (x_new[6:9] - x_prev[6:9]) / h
        if x_new[2] >= 0.0:
            self._touchdown(x_new)
        else:
            self.x = x_new
            self.landed = False
            self._check_tilt_crash()

    def _tilt_deg(self, x: np.ndarray) -> float:
        c = math.cos(x[3]) * math.cos(x[4])
        return math.degrees(math.acos(max(-1.0, min(1.0, c))))

    def _touchdown(self, x_new: np.ndarray) -> None:
        g = self.config.ground
        was_airborne = not self.landed
        vz, tilt = float(x_new[8]), self._tilt_deg(x_new)
        self.x = x_new
        if was_airborne and vz > g.crash_touchdown_speed_m_s:
            self._crash(f"touchdown at {vz:.2f} m/s vertical (limit {g.crash_touchdown_speed_m_s:g} m/s)")
        elif was_airborne and tilt > g.crash_touchdown_tilt_deg:
            self._crash(f"touchdown tilted {tilt:.0f} deg (limit {g.crash_touchdown_tilt_deg:g} deg)")
        else:
            self._rest_on_ground()
        self._accel_ned = np.zeros(3)

    def _check_tilt_crash(self) -> None:
        g = self.config.ground
        if -self.x[2] < g.crash_tilt_height_m:
            tilt = self._tilt_deg(self.x)
            if tilt > g.crash_tilt_deg:
                self._crash(f"tilted {tilt:.0f} deg at {-self.x[2]:.2f} m above ground "
                            f"(limit {g.crash_tilt_deg:g} deg)")

    def _rest_on_ground(self) -> None:
        x = self.x.copy()
        x[2] = 0.0
        x[3:5] = 0.0
        x[6:12] = 0.0
        self.x = x
        self.landed = True

    def _crash(self, reason: str) -> None:
        x = self.x.copy()
        x[2] = 0.0
        x[6:12] = 0.0
        self.x = x
        self.crashed = True
        self.crash_reason = reason
        self.landed = True

    # --- sensing --------------------------------------------------------------------------------------

    def _snapshot(self) -> tuple:
        # a vehicle held at its spawn point is supported as on the ground: the autopilot's landed
        # logic (integrators frozen, no hover-thrust learning) applies until it is released
        return (self.t, self.x.copy(), self.rotor_speeds.copy(), self._accel_ned.copy(),
                self.landed or self.held)

    def _frame_at(self, t: float) -> FrameShift | None:
        """The estimator's frame shift at sim time *t* (None before the first reset)."""
        if not self._frames or self.events_t0 is None:
            return None
        shift = None
        for t_s, s in self._frames:
            if t - self.events_t0 >= t_s - 1e-9:
                shift = s
        return shift

    def _measurement_of(self, snap: tuple) -> Measurement:
        t, x, rotor_speeds, accel_ned, landed = snap
        R = rotation_matrix(x[3], x[4], x[5])
        accel = R.T @ (accel_ned - self.params.g * GRAVITY_NED)
        body_rates = euler_rates_to_body_rates(x[3], x[4], x[9:12])
        shift = self._frame_at(t)
        if shift is not None:  # the estimate in the reset frame; the body-frame quantities are unchanged
            x = shift.to_autopilot(x)
        # the state's angles are continuous (psi keeps counting turns); telemetry wraps to (-pi, pi]
        euler = np.array([_wrap_pi(x[3]), x[4], _wrap_pi(x[5])])
        return Measurement(
            time_s=t, position=x[0:3], velocity=x[6:9], euler=euler,
            q=euler_to_quaternion(x[3:6]), body_rates=body_rates,
            accel=accel, rotor_speeds=rotor_speeds, landed=landed,
            reset_counter=0 if shift is None else shift.count,
        )

    def truth(self) -> Measurement:
        """The exact current state as a :class:`Measurement` (no noise, no latency)."""
        return self._measurement_of(self._snapshot())

    def _noisy(self, m: Measurement) -> Measurement:
        nz = self.config.noise
        if not self._noisy_sensors:
            return m
        r = self._rng
        euler = m.euler + nz.attitude_rad * r.standard_normal(3)
        return dataclasses.replace(
            m, position=m.position + nz.position_m * r.standard_normal(3),
            velocity=m.velocity + nz.velocity_m_s * r.standard_normal(3), euler=euler,
            q=euler_to_quaternion(euler), body_rates=m.body_rates + nz.gyro_rad_s * r.standard_normal(3),
            accel=m.accel + nz.accel_m_s2 * r.standard_normal(3),
        )

    def _record(self) -> None:
        self._samples.append(self._snapshot())
        cutoff = self.t - self.config.latency_s + 1e-9
        while len(self._samples) > 1 and _sample_time(self._samples[1]) <= cutoff:
            self._samples.popleft()

    def measurement(self) -> Measurement:
        """The sensor reading the autopilot has now: noisy as configured and ``latency_s`` old
        (``time_s`` is the instant it describes). Repeated calls between steps return the same reading."""
        i = -1 if self.config.latency_s <= 0 else 0
        s = self._samples[i]
        if not isinstance(s, Measurement):
            s = self._noisy(self._measurement_of(s))
            self._samples[i] = s
        return s


def _wrap_pi(a: float) -> float:
    """Angle *a* wrapped to (-pi, pi]."""
    return float(-((math.pi - a) % (2.0 * math.pi)) + math.pi)


def _sample_time(s: tuple | Measurement) -> float:
    return s.time_s if isinstance(s, Measurement) else s[0]
