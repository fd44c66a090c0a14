"""Campaign files (``config/campaigns/*.yaml``): which scenarios, which controller presets, which
parameter axes (grids or seeded random draws), which metrics to keep, and the runs they make.

A campaign is the product  scenarios x presets x points; a *point* is one value of every axis. Grid axes
(``values`` or ``linspace``) combine as a Cartesian product; random axes (``uniform``, ``normal``,
``choice``) are drawn ``samples`` times, the same draws for every grid point, scenario and preset (so the
presets are compared on identical vehicles). Each axis has its own random stream, seeded by the campaign
``seed`` and the axis name: adding an axis does not change the values drawn for the others, and the same
file always gives the same runs. Per point a seed for the gust and noise streams is drawn the same way.

Axes (what a point sets, :class:`~quad_offboard.campaign.variation.Variation`):

==================== ===========================================================================
``mass_scale``        true mass over the estimate (paper §5 flies 1.1)
``inertia_scale``     true inertia over the estimate
``wind_speed_m_s``    mean horizontal wind speed; ``wind_direction_deg`` where the air goes (0 = north)
``gust_m_s``          Dryden gust intensity sigma_u = sigma_v (sigma_w half of it)
``rotor_efficiency``  thrust fraction of rotor ``environment.weak_rotor`` from ``efficiency_from_s``
``noise_scale``       multiple of ``environment.noise`` (sensor noise standard deviations)
``delay_s``           measurement delay; ``motor_tau_s`` first-order motor lag
``offset_north_m``    initial position offsets, also ``offset_east_m``, ``offset_down_m``
==================== ===========================================================================

Every key is checked as in :mod:`quad_offboard.config`: an unknown one gets a "did you mean".
"""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from quad_offboard.campaign.variation import Variation
from quad_offboard.config import ConfigError, build_dataclass, load_yaml, resolve_config
from quad_offboard.vehicle.environment import DragConfig, NoiseConfig, WindConfig

AXES = ("mass_scale", "inertia_scale", "wind_speed_m_s", "wind_direction_deg", "gust_m_s", "rotor_efficiency",
        "noise_scale", "delay_s", "motor_tau_s", "offset_north_m", "offset_east_m", "offset_down_m")
#: the figures a run keeps (those of the batch runner: path metrics without storing traces)
METRICS = ("rms_error_last4s_m", "altitude_rms_last4s_m", "max_error_m", "diverged", "divergence", "diverged_at_s")

MetricName = Literal["rms_error_last4s_m", "altitude_rms_last4s_m", "max_error_m", "diverged", "divergence",
                     "diverged_at_s"]


@dataclass(frozen=True)
class Axis:
    """One axis: exactly one of ``values`` (a list), ``linspace`` ([start, stop, count], ends included),
    ``uniform`` ([low, high]), ``normal`` ([mean, standard deviation]) or ``choice`` (a list drawn from)."""

    values: tuple[float, ...] | None = None
    linspace: tuple[float, float, int] | None = None
    uniform: tuple[float, float] | None = None
    normal: tuple[float, float] | None = None
    choice: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        given = [k for k in ("values", "linspace", "uniform", "normal", "choice") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ConfigError("an axis needs exactly one of values, linspace, uniform, normal, choice; got "
                              + (", ".join(given) if given else "none"))
        if self.linspace is not None and self.linspace[2] < 1:
            raise ConfigError(f"linspace: the count must be >= 1, got {self.linspace[2]}")
        if self.uniform is not None and not self.uniform[0] <= self.uniform[1]:
            raise ConfigError(f"uniform: need low <= high, got {list(self.uniform)}")
        if self.normal is not None and self.normal[1] < 0:
            raise ConfigError(f"normal: the standard deviation must be >= 0, got {self.normal[1]}")
        for k in ("values", "choice"):
            if getattr(self, k) is not None and not getattr(self, k):
                raise ConfigError(f"{k}: needs at least one value")

    @property
    def random(self) -> bool:
        return self.uniform is not None or self.normal is not None or self.choice is not None

    def grid(self) -> np.ndarray:
        """The values of a grid axis."""
        if self.values is not None:
            return np.asarray(self.values, dtype=float)
        assert self.linspace is not None
        a, b, n = self.linspace
        return np.linspace(a, b, int(n))

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """*n* draws of a random axis from *rng*."""
        if self.uniform is not None:
            return rng.uniform(self.uniform[0], self.uniform[1], n)
        if self.normal is not None:
            return rng.normal(self.normal[0], self.normal[1], n)
        assert self.choice is not None
        return np.asarray(self.choice, dtype=float)[rng.integers(0, len(self.choice), n)]


@dataclass(frozen=True)
class Environment:
    """What the axes' values are applied to: the drag the wind acts through, the gust scale lengths, the
    reference sensor noise ``noise_scale`` multiplies, which rotor ``rotor_efficiency`` weakens and from
    when, and whether each point gets its own gust/noise seed (``seed_per_run``; false: the scenario's;
    unset: when the campaign varies gusts or noise)."""

    drag: DragConfig | None = None
    gust_length_scale_m: tuple[float, float, float] = (30.0, 30.0, 5.0)
    noise: NoiseConfig = field(default_factory=lambda: NoiseConfig(position_m=0.002, velocity_m_s=0.01,
                                                                   attitude_rad=0.0017, gyro_rad_s=0.005))
    weak_rotor: int = 1
    efficiency_from_s: float = 0.0
    seed_per_run: bool | None = None

    def __post_init__(self) -> None:
        if self.weak_rotor not in (1, 2, 3, 4):
            raise ConfigError(f"environment.weak_rotor: a rotor 1..4, got {self.weak_rotor}")
        if self.efficiency_from_s < 0:
            raise ConfigError(f"environment.efficiency_from_s: must be >= 0, got {self.efficiency_from_s}")


@dataclass(frozen=True)
class Success:
    """A run succeeds when it does not diverge, its RMS horizontal error over the last 4 s is at most
    ``rms_error_max_m`` and (when given) its altitude RMS over the last 4 s at most ``altitude_rms_max_m``.
    A judgement, not a computation: ``campaign-report`` judges again with the file's thresholds, so a
    change here needs no run flown again (it is not part of the campaign's digest)."""

    rms_error_max_m: float = 0.05
    altitude_rms_max_m: float | None = None

    def __post_init__(self) -> None:
        if not self.rms_error_max_m > 0 or (self.altitude_rms_max_m is not None and not self.altitude_rms_max_m > 0):
            raise ConfigError("success: the thresholds must be positive")

    def judge(self, diverged: bool, rms: float | None, altitude_rms: float | None) -> bool:
        """Whether one run succeeded (an undefined figure fails)."""
        if diverged or rms is None or rms > self.rms_error_max_m:
            return False
        return self.altitude_rms_max_m is None or (altitude_rms is not None and altitude_rms <= self.altitude_rms_max_m)

    def describe(self) -> str:
        text = f"no divergence and RMS horizontal error over the last 4 s at most {self.rms_error_max_m * 1e3:g} mm"
        if self.altitude_rms_max_m is not None:
            text += f", altitude RMS at most {self.altitude_rms_max_m * 1e3:g} mm"
        return text


@dataclass(frozen=True)
class MapSpec:
    """A robustness map of ``campaign-report``: success rate and RMS error over axis ``x`` by axis ``y``
    (grid axes at their values, random ones in ``bins`` equal bins)."""

    x: str
    y: str
    bins: int = 10


@dataclass(frozen=True)
class CampaignSpec:
    """A campaign file; see the module docstring."""

    name: str
    scenarios: tuple[str, ...]
    presets: tuple[str, ...]
    axes: dict[str, Axis]
    description: str = ""
    samples: int = 0
    seed: int = 0
    duration_s: float | None = None
    environment: Environment = field(default_factory=Environment)
    metrics: tuple[MetricName, ...] = METRICS
    success: Success = field(default_factory=Success)
    maps: tuple[MapSpec, ...] = ()
    #: runs per task (one task flies them in one batch; the unit of retry and of a checkpointed part)
    batch_size: int = 64

    def __post_init__(self) -> None:
        if not self.scenarios:
            raise ConfigError("scenarios: name at least one scenario")
        if not self.presets:
            raise ConfigError("presets: name at least one controller preset")
        if len(set(self.presets)) != len(self.presets) or len(set(self.scenarios)) != len(self.scenarios):
            raise ConfigError("scenarios and presets: each name once")
        for name in self.axes:
            if name not in AXES:
                hint = difflib.get_close_matches(name, AXES, n=1)
                raise ConfigError(f"axes.{name}: unknown axis" + (f" (did you mean {hint[0]!r}?)" if hint
                                                                  else f"; known: {', '.join(AXES)}"))
        randoms = [k for k, a in self.axes.items() if a.random]
        if randoms and self.samples < 1:
            raise ConfigError(f"axes {', '.join(randoms)} are random: give samples (the number of draws, >= 1)")
        if self.samples and not randoms:
            raise ConfigError("samples is set but no axis is random (uniform, normal or choice)")
        if self.samples < 0:
            raise ConfigError(f"samples: must be >= 0, got {self.samples}")
        if self.batch_size < 1:
            raise ConfigError(f"batch_size: must be >= 1, got {self.batch_size}")
        if self.duration_s is not None and self.duration_s <= 0:
            raise ConfigError(f"duration_s: must be positive, got {self.duration_s}")
        for need in ("rms_error_last4s_m", "altitude_rms_last4s_m", "diverged"):
            if need not in self.metrics:
                raise ConfigError(f"metrics: keep {need} (success and the report read it)")
        wind = any(k in self.axes for k in ("wind_speed_m_s", "gust_m_s"))
        if wind and (self.environment.drag is None or not self.environment.drag.translational):
            raise ConfigError("axes: the wind acts through drag; give environment.drag (e.g. "
                              "{linear_n_s_m: [0.2, 0.2, 0.3]})")
        for i, m in enumerate(self.maps):
            for k in (m.x, m.y):
                if k not in self.axes:
                    hint = difflib.get_close_matches(k, list(self.axes), n=1)
                    raise ConfigError(f"maps[{i}]: {k!r} is not an axis of this campaign"
                                      + (f" (did you mean {hint[0]!r}?)" if hint else ""))
            if m.bins < 1:
                raise ConfigError(f"maps[{i}].bins: must be >= 1")

    # --- the runs -----------------------------------------------------------------------------------

    @property
    def n_points(self) -> int:
        n = max(1, self.samples)
        for a in self.axes.values():
            if not a.random:
                n *= len(a.grid())
        return n

    @property
    def n_runs(self) -> int:
        return len(self.scenarios) * len(self.presets) * self.n_points

    def points(self) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
        """({axis: value of every point}, the gust/noise seed of every point or None), pure and seeded."""
        per_run = self.environment.seed_per_run
        if per_run is None:
            per_run = "gust_m_s" in self.axes or "noise_scale" in self.axes
        return draw_points(self.axes, self.samples, self.seed, per_run)

    def variation(self, values: dict[str, float], seed: int | None) -> Variation:
        """The :class:`Variation` of one point (its axis *values* and stream *seed*)."""
        env = self.environment
        wind = None
        if "wind_speed_m_s" in values or "gust_m_s" in values:
            speed = values.get("wind_speed_m_s", 0.0)
            heading = math.radians(values.get("wind_direction_deg", 0.0))
            g = values.get("gust_m_s", 0.0)
            wind = WindConfig(mean_ned_m_s=(speed * math.cos(heading), speed * math.sin(heading), 0.0),
                              gust_intensity_m_s=(g, g, 0.5 * g), gust_length_scale_m=env.gust_length_scale_m)
        noise = None
        if "noise_scale" in values:
            s = values["noise_scale"]
            n = env.noise
            noise = NoiseConfig(position_m=s * n.position_m, velocity_m_s=s * n.velocity_m_s,
                                attitude_rad=s * n.attitude_rad, gyro_rad_s=s * n.gyro_rad_s)
        eff = None
        if "rotor_efficiency" in values:
            e = [1.0, 1.0, 1.0, 1.0]
            e[env.weak_rotor - 1] = values["rotor_efficiency"]
            eff = tuple(e)
        offsets = [values.get(k) for k in ("offset_north_m", "offset_east_m", "offset_down_m")]
        return Variation(mass_scale=values.get("mass_scale"), inertia_scale=values.get("inertia_scale"),
                         motor_tau_s=values.get("motor_tau_s"), delay_s=values.get("delay_s"), wind=wind,
                         drag=env.drag if wind is not None else None, noise=noise, seed=seed,
                         rotor_efficiency=eff, efficiency_from_s=env.efficiency_from_s if eff else 0.0,
                         initial_offset_m=None if all(o is None for o in offsets)
                         else tuple(o or 0.0 for o in offsets))

    def digest(self) -> str:
        """A hash of everything that decides the runs and their results (``--resume`` refuses another)."""
        import dataclasses

        data = dataclasses.asdict(self)
        for judgement in ("name", "description", "maps", "success"):  # labels and what campaign-report reads
            data.pop(judgement)
        return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _stream(seed: int, name: str) -> np.random.Generator:
    """The random stream of one axis: seeded by the campaign seed and the axis name (crc32), so axes
    are independent of each other and of their order in the file."""
    return np.random.default_rng([int(seed), zlib.crc32(name.encode())])


def draw_points(axes: dict[str, Axis], samples: int, seed: int, seed_per_run: bool = True
                ) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
    """Every point of the axes: grid axes as a Cartesian product (in file order, the last fastest),
    times *samples* random draws (the draw index fastest). Returns the value of each axis at each point
    and, with *seed_per_run*, a gust/noise seed per point (else None: the scenario's seed)."""
    grid_names = [k for k, a in axes.items() if not a.random]
    rand_names = [k for k, a in axes.items() if a.random]
    n_s = max(1, samples)
    grids = [axes[k].grid() for k in grid_names]
    combos = list(itertools.product(*[range(len(g)) for g in grids]))
    n = len(combos) * n_s
    out: dict[str, np.ndarray] = {}
    for j, k in enumerate(grid_names):
        idx = np.repeat([c[j] for c in combos], n_s)
        out[k] = grids[j][idx]
    for k in rand_names:
        out[k] = np.tile(axes[k].sample(_stream(seed, k), n_s), len(combos))
    seeds = None
    if seed_per_run:
        seeds = _stream(seed, "environment seed").integers(0, 2**31 - 1, n)
    for k in out:
        assert out[k].shape == (n,)
    return {k: out[k] for k in axes}, seeds


def load_campaign(name_or_path: str | Path) -> CampaignSpec:
    """A campaign by name (``config/campaigns/NAME.yaml``) or path, every key checked; the scenarios and
    presets it names must exist (checked now, not in a worker hours later)."""
    from quad_offboard.control.factory import load_preset
    from quad_offboard.scenario import load_scenario

    path = resolve_config(name_or_path, "campaigns")
    return parse_campaign(load_yaml(path), path.stem, str(path), check=(load_scenario, load_preset))


def parse_campaign(data: dict[str, Any], default_name: str = "campaign", where: str = "campaign",
                   check=None) -> CampaignSpec:
    """A :class:`CampaignSpec` from a mapping (a loaded YAML), errors prefixed with *where*."""
    data = dict(data)
    data.setdefault("name", default_name)
    try:
        spec = build_dataclass(CampaignSpec, data)
        if check is not None:
            load_scenario, load_preset = check
            for s in spec.scenarios:
                sc = load_scenario(s)
                if "rotor_efficiency" in spec.axes:
                    Variation(rotor_efficiency=(1.0, 1.0, 1.0, 1.0)).check(sc)
            for p in spec.presets:
                load_preset(p)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from exc
    return spec
