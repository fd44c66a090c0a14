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
from quad_offboard.vehicle.events import N_DIST, Disturbance, Event, EventKind, disturbance_at, disturbance_rows

__all__ = ["N_DIST", "Disturbance", "Event", "EventKind", "InitialState", "Scenario", "TruthSpec",
           "disturbance_at", "disturbance_rows", "load_scenario"]

@dataclass(frozen=True)
class TruthSpec:
    """The true plant relative to the controller's estimates (paper §5: m and J at 110 %), and what
    surrounds it, modelled in-process as in the SITL.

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
