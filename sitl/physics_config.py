"""The ``physics:`` section of a SITL config (:class:`SitlPhysicsConfig`: truth-model rates, motor lag,
ground contact and crash limits, home, drag, wind, sensor noise, telemetry latency; docs/sitl-physics.md)
and a scenario's ``truth:`` options applied on top of it."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from quad_offboard.config import ConfigError, build_dataclass
from quad_offboard.scenario import TruthSpec
from quad_offboard.vehicle.environment import DragConfig, NoiseConfig, WindConfig


@dataclass(frozen=True)
class GroundConfig:
    """Ground contact and crash detection (``physics.ground``).

    A touchdown faster than ``crash_touchdown_speed_m_s`` (vertical) or more tilted than
    ``crash_touchdown_tilt_deg`` is a crash, as is a tilt above ``crash_tilt_deg`` within
    ``crash_tilt_height_m`` of the ground.
    """

    crash_touchdown_speed_m_s: float = 3.0
    crash_touchdown_tilt_deg: float = 35.0
    crash_tilt_deg: float = 80.0
    crash_tilt_height_m: float = 0.5

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if getattr(self, f.name) <= 0:
                raise ConfigError(f"ground.{f.name}: must be positive, got {getattr(self, f.name)}")


@dataclass(frozen=True)
class HomeConfig:
    """Geodetic position of the local NED origin (home, on the ground); PX4 SITL's default."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0

    def __post_init__(self) -> None:
        if not -90.0 <= self.lat_deg <= 90.0:
            raise ConfigError(f"home.lat_deg: must be in [-90, 90], got {self.lat_deg}")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise ConfigError(f"home.lon_deg: must be in [-180, 180], got {self.lon_deg}")


@dataclass(frozen=True)
class SitlPhysicsConfig:
    """Truth-model settings (``physics:`` in config/sitl/*.yaml); see :func:`physics_config_from_dict`."""

    physics_rate_hz: float = 1000.0
    motor_tau_s: float = 0.02
    drag: DragConfig = field(default_factory=DragConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    latency_s: float = 0.0
    ground: GroundConfig = field(default_factory=GroundConfig)
    home: HomeConfig = field(default_factory=HomeConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        if not 50.0 <= self.physics_rate_hz <= 100000.0:
            raise ConfigError(f"physics_rate_hz: must be in [50, 100000], got {self.physics_rate_hz}")
        if self.motor_tau_s < 0:
            raise ConfigError(f"motor_tau_s: must be >= 0 (0 = ideal motors), got {self.motor_tau_s}")
        if not 0 <= self.latency_s <= 5.0:
            raise ConfigError(f"latency_s: must be in [0, 5] s, got {self.latency_s}")
        if self.wind.active and not self.drag.translational:
            raise ConfigError("wind: the wind acts through drag, but drag.linear_n_s_m and "
                              "drag.quadratic_n_s2_m2 are all zero; set a drag coefficient (e.g. "
                              "drag: {linear_n_s_m: [0.3, 0.3, 0.5]}) or remove the wind")


def physics_config_from_dict(data: dict | None, where: str = "physics") -> SitlPhysicsConfig:
    """Build a :class:`SitlPhysicsConfig` from a YAML mapping (unknown keys are errors with hints)."""
    return build_dataclass(SitlPhysicsConfig, data or {}, where=where)


def with_truth_options(config: SitlPhysicsConfig, truth: TruthSpec) -> SitlPhysicsConfig:
    """*config* with the options a scenario's ``truth:`` sets (None there: keep the physics value), so a
    scenario flies the same motor lag, drag, wind, noise and delay (as ``latency_s``) in the SITL as
    in-process."""
    changes = {name: getattr(truth, name) for name in ("motor_tau_s", "drag", "wind", "noise", "seed")
               if getattr(truth, name) is not None}
    if truth.delay_s is not None:
        changes["latency_s"] = truth.delay_s
    try:
        return dataclasses.replace(config, **changes) if changes else config
    except ConfigError as exc:
        raise ConfigError(f"scenario truth options on the SITL physics: {exc}") from exc

