"""Scenario files (``config/scenarios/*.yaml``): one description read by ``quad-offboard simulate``,
``quad-offboard fly`` (the reference side) and ``quad-sitl --scenario`` (the truth side).

Frames: positions are NED metres in the *scenario frame*, whose origin is the point the paper calls
"the origin"; in the SITL that point is ``spawn_altitude_m`` above the ground below home, i.e. at
local NED (0, 0, -spawn_altitude_m). Scenario time t = 0 is the instant the controller takes over
(in-process: the start of the run; on a vehicle: when the vehicle is both armed and in OFFBOARD).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from quad_offboard.config import ConfigError, build_dataclass, load_yaml, resolve_config
from quad_offboard.vehicle.environment import DragConfig, NoiseConfig, WindConfig

EventKind = Literal["force_pulse", "force_step", "torque_pulse", "torque_step", "mass_step", "motor_efficiency"]


@dataclass(frozen=True)
class TruthSpec:
    """The true plant relative to the controller's estimates (paper §5: m and J at 110 %), and what
    surrounds it (issue 8: the in-process truth as rich as the SITL's).

    ``motor_tau_s`` a first-order rotor-speed lag; ``drag`` body-axis drag on the air-relative velocity;
    ``wind`` a mean NED wind plus Dryden gusts (it acts through ``drag`` only, so it needs a translational
    drag coefficient); ``noise`` white noise on the state the controller reads (position, velocity,
    attitude, gyro); ``delay_s`` the age of that state (the controller sees the truth of ``delay_s`` ago,
    quantised to physics steps); ``seed`` the random streams of the gusts and the noise. The models are
    the SITL's (:mod:`quad_offboard.vehicle.environment`). None means "the simulator's own": in-process
    ideal motors, no drag, still air, exact and current state, seed 0; in the SITL its ``physics:``
    settings (there a value given here replaces the physics one, ``delay_s`` its ``latency_s``).
    """

    vehicle: str = "paper"
    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    motor_tau_s: float | None = None
    drag: DragConfig | None = None
    wind: WindConfig | None = None
    noise: NoiseConfig | None = None
    delay_s: float | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        if not self.mass_scale > 0 or not self.inertia_scale > 0:
            raise ConfigError(f"truth: mass_scale and inertia_scale must be positive, got {self.mass_scale}, "
                              f"{self.inertia_scale}")
        if self.motor_tau_s is not None and self.motor_tau_s < 0:
            raise ConfigError(f"truth.motor_tau_s: must be >= 0 (0 = ideal motors), got {self.motor_tau_s}")
        if self.delay_s is not None and not 0 <= self.delay_s <= 1.0:
            raise ConfigError(f"truth.delay_s: must be in [0, 1] s, got {self.delay_s}")
        if self.wind is not None and self.wind.active and (self.drag is None or not self.drag.translational):
            # the same rule as the SITL's physics config: wind without drag would silently do nothing
            raise ConfigError("truth.wind: the wind acts through drag, but truth.drag has no linear_n_s_m or "
                              "quadratic_n_s2_m2 coefficient; set one (e.g. drag: {linear_n_s_m: [0.3, 0.3, "
                              "0.5]}) or remove the wind")


@dataclass(frozen=True)
class InitialState:
    """Initial state in the scenario frame (NED, degrees for angles)."""

    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler_rates_deg_s: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def as_state(self) -> np.ndarray:
        """x_p (eq. 6) in SI units: [pos, att (rad), vel, Euler rates (rad/s)]."""
        return np.concatenate([
            np.asarray(self.position_m, float), np.radians(self.attitude_deg),
            np.asarray(self.velocity_m_s, float), np.radians(self.euler_rates_deg_s),
        ])


@dataclass(frozen=True)
class Event:
    """A scripted event at scenario time ``t_s``.

    kinds and ``value``:
      * ``force_pulse`` / ``force_step``: [Fx, Fy, Fz] N in NED (z down), pulse lasts ``duration_s``;
      * ``torque_pulse`` / ``torque_step``: [Mx, My, Mz] N m in the body frame;
      * ``mass_step``: [factor], true mass multiplied by factor from t_s on (payload);
      * ``motor_efficiency``: [motor index 1..4, efficiency 0..1], thrust and torque of that rotor scaled.
    """

    t_s: float
    kind: EventKind
    value: tuple[float, ...]
    duration_s: float = 0.0

    def __post_init__(self) -> None:
        need = {"force_pulse": 3, "force_step": 3, "torque_pulse": 3, "torque_step": 3,
                "mass_step": 1, "motor_efficiency": 2}[self.kind]
        if len(self.value) != need:
            raise ConfigError(f"event {self.kind} at t={self.t_s}: value needs {need} numbers, got {list(self.value)}")
        if self.kind.endswith("_pulse") and self.duration_s <= 0:
            raise ConfigError(f"event {self.kind} at t={self.t_s}: a pulse needs duration_s > 0")
        if self.kind == "mass_step" and self.value[0] <= 0:
            raise ConfigError(f"event mass_step at t={self.t_s}: factor must be positive")
        if self.kind == "motor_efficiency" and (int(self.value[0]) not in (1, 2, 3, 4) or not 0 <= self.value[1] <= 1):
            raise ConfigError(f"event motor_efficiency at t={self.t_s}: value is [motor 1..4, efficiency 0..1]")


@dataclass(frozen=True)
class EstimatorReset:
    """At scenario time ``t_s`` the autopilot's estimator resets its local frame (a new GPS or vision
    fix, a heading alignment): what it reports jumps by ``shift_m`` (NED, m) and turns by ``yaw_deg``
    about the local origin while the vehicle itself does not move (:mod:`quad_offboard.vehicle.frames`).
    Only the bundled SITL enacts it (its ODOMETRY's reset_counter counts it); ``simulate``'s controller
    reads the truth, which no reset moves, so there it changes nothing."""

    t_s: float
    shift_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0

    def __post_init__(self) -> None:
        if not self.t_s >= 0.0 or len(self.shift_m) != 3:
            raise ConfigError(f"estimator_resets at t={self.t_s}: needs t_s >= 0 and shift_m [dx, dy, dz]")

    @property
    def shift(self):
        """The frame jump as a :class:`quad_offboard.vehicle.frames.FrameShift`."""
        import math

        from quad_offboard.vehicle.frames import FrameShift

        return FrameShift(math.radians(self.yaw_deg), tuple(float(v) for v in self.shift_m), 1)


@dataclass(frozen=True)
class Disturbance:
    """What the scripted events impose at one instant."""

    force_ned: np.ndarray
    torque_body: np.ndarray
    mass_factor: float
    motor_efficiency: np.ndarray


def disturbance_at(events: tuple[Event, ...] | list[Event], t: float) -> Disturbance:
    """Evaluate the scripted events at scenario time *t* (the single implementation used by the
    in-process simulation and the SITL)."""
    force = np.zeros(3)
    torque = np.zeros(3)
    mass = 1.0
    eff = np.ones(4)
    for ev in events:
        if t < ev.t_s:
            continue
        active_pulse = t < ev.t_s + ev.duration_s
        if ev.kind == "force_step" or (ev.kind == "force_pulse" and active_pulse):
            force += ev.value
        elif ev.kind == "torque_step" or (ev.kind == "torque_pulse" and active_pulse):
            torque += ev.value
        elif ev.kind == "mass_step":
            mass *= ev.value[0]
        elif ev.kind == "motor_efficiency":
            eff[int(ev.value[0]) - 1] = ev.value[1]
    return Disturbance(force, torque, mass, eff)


#: Width of a row of :func:`disturbance_rows`: force_ned (3), torque_body (3), mass_factor, efficiency (4).
N_DIST = 11


def disturbance_rows(events: tuple[Event, ...] | list[Event], t: np.ndarray) -> np.ndarray:
    """:func:`disturbance_at` at each of the times *t*, vectorised: an (n, 11) C-contiguous array of rows
    [force_ned (3), torque_body (3), mass_factor, motor_efficiency (4)] (the layout the compiled truth
    stepper :mod:`quad_offboard.vehicle.truth` reads). Same arithmetic in the same event order, so the
    rows equal :func:`disturbance_at` exactly."""
    t = np.asarray(t, dtype=float).reshape(-1)
    rows = np.zeros((t.size, N_DIST))
    rows[:, 6:] = 1.0
    for ev in events:
        on = t >= ev.t_s
        if ev.kind.endswith("_pulse"):
            on &= t < ev.t_s + ev.duration_s
        if ev.kind in ("force_step", "force_pulse"):
            rows[on, 0:3] += ev.value
        elif ev.kind in ("torque_step", "torque_pulse"):
            rows[on, 3:6] += ev.value
        elif ev.kind == "mass_step":
            rows[on, 6] *= ev.value[0]
        elif ev.kind == "motor_efficiency":
            rows[on, 6 + int(ev.value[0])] = ev.value[1]
    return rows


@dataclass(frozen=True)
class Scenario:
    """A flight: the true plant, where it starts, what it is asked to do, what happens to it.

    ``reference`` is parsed by :mod:`quad_offboard.trajectories` (``type`` selects the trajectory);
    ``metrics`` selects the step or path metric set; ``heading_deg`` is the design operating point.
    """

    name: str
    description: str = ""
    duration_s: float = 20.0
    metrics: Literal["step", "path"] = "path"
    heading_deg: float = 0.0
    spawn_altitude_m: float = 10.0
    truth: TruthSpec = field(default_factory=TruthSpec)
    initial_state: InitialState = field(default_factory=InitialState)
    reference: dict[str, Any] = field(default_factory=lambda: {"type": "hover"})
    events: tuple[Event, ...] = ()
    estimator_resets: tuple[EstimatorReset, ...] = ()

    def __post_init__(self) -> None:
        if self.duration_s <= 0:
            raise ConfigError(f"scenario {self.name}: duration_s must be positive")
        if self.spawn_altitude_m < 0:
            raise ConfigError(f"scenario {self.name}: spawn_altitude_m must be >= 0")
        if "type" not in self.reference:
            raise ConfigError(f"scenario {self.name}: reference needs a 'type'")
        from quad_offboard.trajectories import parse_reference  # checks the reference's keys now, not mid-run

        parse_reference(self.reference, f"scenario {self.name}: reference")

    def trajectory(self):
        """The :class:`quad_offboard.trajectories.Trajectory` of ``reference`` (headings default to
        ``heading_deg``)."""
        from quad_offboard.trajectories import build_trajectory

        return build_trajectory(self.reference, self.heading_deg, f"scenario {self.name}: reference")

    @property
    def origin_local_ned(self) -> np.ndarray:
        """The scenario origin in the vehicle's local NED frame (home on the ground)."""
        return np.array([0.0, 0.0, -self.spawn_altitude_m])


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario by name (``config/scenarios/NAME.yaml``) or path, with actionable errors."""
    path = resolve_config(name_or_path, "scenarios")
    data = load_yaml(path)
    data.setdefault("name", path.stem)
    try:
        return build_dataclass(Scenario, data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


#: the largest fingerprint: 24 bits, an integer a float32 (PARAM_VALUE.param_value) holds exactly
FINGERPRINT_BITS = 24


def scenario_fingerprint(scenario: Scenario) -> int:
    """A 24-bit fingerprint (1 .. 2^24 - 1) of everything a scenario says but its name and description.

    The SITL publishes it as the read-only parameter ``SITL_SCEN_ID`` (0: no scenario) and ``fly`` compares
    it with its own before it engages: a flight against a SITL that runs another scenario (other truth,
    events or start point) would otherwise fly, and report figures of a run that never happened."""
    import dataclasses
    import hashlib
    import json

    def plain(v: Any) -> Any:
        if isinstance(v, np.ndarray):
            return v.tolist()
        if isinstance(v, float):
            return repr(v)  # exact: 0.1 and 0.1000000001 differ
        return str(v)

    fields = dataclasses.asdict(scenario)
    del fields["name"], fields["description"]  # a copy under another name is the same flight
    text = json.dumps(fields, sort_keys=True, default=plain)
    digest = int(hashlib.sha256(text.encode()).hexdigest(), 16)
    return digest % ((1 << FINGERPRINT_BITS) - 1) + 1
