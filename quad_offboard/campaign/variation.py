"""One run's departure from its scenario: the physical quantities a campaign varies, in one dataclass
that both execution paths and the ``simulate`` replay options read.

* :meth:`Variation.draw` gives the batch runner's :class:`~quad_offboard.sim.batch.Draw` (truth and
  environment; the compiled path of the MRAC presets);
* :meth:`Variation.apply` gives a :class:`~quad_offboard.scenario.Scenario` with the same truth,
  environment, events and initial state (the ``simulate`` path: the ``pid`` preset, and the replay of
  any run with ``quad-offboard simulate ... --mass-scale ...``);
* :meth:`Variation.cli_args` / :func:`add_arguments` / :func:`from_args` are the ``simulate`` options,
  floats written with ``repr`` so that a replay flies exactly the campaign's numbers.

A campaign test checks that the two paths agree (metrics to 1e-9), which is what makes a replayed
worst run the run the campaign flew. Every field is optional: None keeps the scenario's own value.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass

from quad_offboard.config import ConfigError
from quad_offboard.scenario import Event, InitialState, Scenario
from quad_offboard.vehicle.environment import DragConfig, NoiseConfig, WindConfig

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


@dataclass(frozen=True)
class Variation:
    """Truth, environment and initial-state changes of one run (None: the scenario's).

    ``mass_scale`` / ``inertia_scale`` replace ``truth.mass_scale`` / ``truth.inertia_scale`` (true m and
    J over the estimates, paper §5); ``motor_tau_s`` the first-order rotor lag; ``delay_s`` the
    measurement delay; ``wind`` the mean wind and Dryden gusts, acting through ``drag``; ``noise`` the
    sensor noise; ``seed`` the gust and noise streams; ``rotor_efficiency`` the thrust fraction of each
    rotor from ``efficiency_from_s`` on; ``initial_offset_m`` is added to the initial NED position.
    """

    mass_scale: float | None = None
    inertia_scale: float | None = None
    motor_tau_s: float | None = None
    delay_s: float | None = None
    wind: WindConfig | None = None
    drag: DragConfig | None = None
    noise: NoiseConfig | None = None
    seed: int | None = None
    rotor_efficiency: Vec4 | None = None
    efficiency_from_s: float = 0.0
    initial_offset_m: Vec3 | None = None

    def __post_init__(self) -> None:
        for name in ("mass_scale", "inertia_scale"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ConfigError(f"{name} must be positive, got {v}")
        if self.motor_tau_s is not None and self.motor_tau_s < 0:
            raise ConfigError(f"motor_tau_s must be >= 0, got {self.motor_tau_s}")
        if self.delay_s is not None and not 0 <= self.delay_s <= 1.0:
            raise ConfigError(f"delay_s must be in [0, 1] s, got {self.delay_s}")
        if self.rotor_efficiency is not None and any(not 0 < e <= 1.0 for e in self.rotor_efficiency):
            raise ConfigError(f"rotor efficiencies must be in (0, 1], got {list(self.rotor_efficiency)}")
        if self.efficiency_from_s < 0:
            raise ConfigError(f"efficiency_from_s must be >= 0, got {self.efficiency_from_s}")

    def draw(self):
        """The batch runner's :class:`~quad_offboard.sim.batch.Draw` of this variation (the initial
        offset is not a draw: :meth:`initial_state` gives it to the scenario)."""
        from quad_offboard.sim.batch import Draw

        return Draw(mass_scale=self.mass_scale, inertia_scale=self.inertia_scale, motor_tau_s=self.motor_tau_s,
                    rotor_efficiency=self.rotor_efficiency or (1.0, 1.0, 1.0, 1.0),
                    efficiency_from_s=self.efficiency_from_s, drag=self.drag, wind=self.wind, noise=self.noise,
                    delay_s=self.delay_s, seed=self.seed)

    def initial_state(self, scenario: Scenario) -> InitialState:
        """The scenario's initial state moved by ``initial_offset_m``."""
        s = scenario.initial_state
        if self.initial_offset_m is None:
            return s
        pos = tuple(p + o for p, o in zip(s.position_m, self.initial_offset_m))
        return dataclasses.replace(s, position_m=pos)

    def check(self, scenario: Scenario) -> None:
        """Refuse what the two paths would fly differently: a rotor efficiency on a scenario that
        scripts its own (the batch multiplies the two, an added event would replace one)."""
        if self.rotor_efficiency is not None and any(e.kind == "motor_efficiency" for e in scenario.events):
            raise ConfigError(f"scenario {scenario.name} scripts its own motor_efficiency event; vary the rotor "
                              "efficiency on a scenario without one")

    def apply(self, scenario: Scenario) -> Scenario:
        """The scenario this variation flies (the ``simulate`` path)."""
        self.check(scenario)
        truth = scenario.truth
        changes = {k: getattr(self, k) for k in ("mass_scale", "inertia_scale", "motor_tau_s", "delay_s", "wind",
                                                  "drag", "noise", "seed") if getattr(self, k) is not None}
        truth = dataclasses.replace(truth, **changes) if changes else truth
        events = tuple(scenario.events)
        if self.rotor_efficiency is not None:
            events += tuple(Event(t_s=self.efficiency_from_s, kind="motor_efficiency", value=(i + 1, e))
                            for i, e in enumerate(self.rotor_efficiency) if e != 1.0)
        return dataclasses.replace(scenario, truth=truth, events=events, initial_state=self.initial_state(scenario))

    def cli_args(self) -> list[str]:
        """The ``simulate`` options that give this variation (see :func:`add_arguments`), each as one
        ``--option=value`` word (a value may start with a minus sign)."""
        out: list[str] = []

        def opt(flag: str, v) -> None:
            text = ",".join(repr(float(x)) for x in v) if isinstance(v, tuple) else repr(v)
            out.append(f"{flag}={text}")

        for name, flag in (("mass_scale", "--mass-scale"), ("inertia_scale", "--inertia-scale"),
                           ("motor_tau_s", "--motor-tau"), ("delay_s", "--delay")):
            v = getattr(self, name)
            if v is not None:
                opt(flag, float(v))
        if self.wind is not None:
            w = self.wind
            opt("--wind", w.mean_ned_m_s)
            if w.gusty:
                opt("--gusts", w.gust_intensity_m_s)
                opt("--gust-length", w.gust_length_scale_m)
        if self.drag is not None:
            opt("--drag", self.drag.linear_n_s_m)
            if any(self.drag.quadratic_n_s2_m2):
                opt("--drag-quadratic", self.drag.quadratic_n_s2_m2)
            if any(self.drag.angular_nm_s_rad):
                opt("--drag-angular", self.drag.angular_nm_s_rad)
        if self.noise is not None:
            n = self.noise
            opt("--noise", (n.position_m, n.velocity_m_s, n.attitude_rad, n.gyro_rad_s))
        if self.rotor_efficiency is not None:
            opt("--rotor-efficiency", self.rotor_efficiency)
            if self.efficiency_from_s:
                opt("--efficiency-from", float(self.efficiency_from_s))
        if self.initial_offset_m is not None:
            opt("--initial-offset", self.initial_offset_m)
        if self.seed is not None:
            opt("--seed", int(self.seed))
        return out

    @property
    def empty(self) -> bool:
        return self == Variation()


def _floats(n: int):
    def parse(text: str) -> tuple[float, ...]:
        try:
            vals = tuple(float(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, got {text!r}") from None
        if len(vals) != n:
            raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, got {text!r}")
        return vals
    return parse


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``simulate`` options of a variation (each replaces the scenario's value; a campaign's
    ``campaign-report`` writes them for its worst runs)."""
    g = p.add_argument_group("truth and environment (replace the scenario's; a campaign run's replay)")
    g.add_argument("--mass-scale", type=float, metavar="X", help="true mass over the estimate")
    g.add_argument("--inertia-scale", type=float, metavar="X", help="true inertia over the estimate")
    g.add_argument("--motor-tau", type=float, metavar="S", help="first-order motor lag (s, 0 = ideal)")
    g.add_argument("--delay", type=float, metavar="S", help="measurement delay (s)")
    g.add_argument("--wind", type=_floats(3), metavar="N,E,D", help="mean wind (m/s, NED, where the air goes)")
    g.add_argument("--gusts", type=_floats(3), metavar="SU,SV,SW", help="Dryden gust intensities (m/s)")
    g.add_argument("--gust-length", type=_floats(3), metavar="LU,LV,LW", help="Dryden scale lengths (m)")
    g.add_argument("--drag", type=_floats(3), metavar="X,Y,Z", help="linear body drag (N s/m); wind needs it")
    g.add_argument("--drag-quadratic", type=_floats(3), metavar="X,Y,Z", help="quadratic body drag (N s^2/m^2)")
    g.add_argument("--drag-angular", type=_floats(3), metavar="X,Y,Z", help="angular drag (N m s/rad)")
    g.add_argument("--noise", type=_floats(4), metavar="POS,VEL,ATT,GYRO",
                   help="sensor noise standard deviations (m, m/s, rad, rad/s)")
    g.add_argument("--rotor-efficiency", type=_floats(4), metavar="E1,E2,E3,E4",
                   help="thrust fraction of each rotor (0-1]")
    g.add_argument("--efficiency-from", type=float, default=0.0, metavar="S",
                   help="time the rotor efficiencies apply from (s, default 0)")
    g.add_argument("--initial-offset", type=_floats(3), metavar="N,E,D", help="added to the initial position (m)")
    g.add_argument("--seed", type=int, help="seed of the gust and noise streams")


def from_args(args: argparse.Namespace) -> Variation:
    """The :class:`Variation` of the options of :func:`add_arguments`."""
    wind = drag = noise = None
    gl = args.gust_length if args.gust_length is not None else WindConfig().gust_length_scale_m
    if args.wind is not None or args.gusts is not None:
        wind = WindConfig(mean_ned_m_s=tuple(args.wind or (0.0, 0.0, 0.0)),
                          gust_intensity_m_s=tuple(args.gusts or (0.0, 0.0, 0.0)), gust_length_scale_m=tuple(gl))
    if args.drag is not None or args.drag_quadratic is not None or args.drag_angular is not None:
        drag = DragConfig(linear_n_s_m=tuple(args.drag or (0.0,) * 3),
                          quadratic_n_s2_m2=tuple(args.drag_quadratic or (0.0,) * 3),
                          angular_nm_s_rad=tuple(args.drag_angular or (0.0,) * 3))
    if args.noise is not None:
        noise = NoiseConfig(*args.noise)
    return Variation(mass_scale=args.mass_scale, inertia_scale=args.inertia_scale, motor_tau_s=args.motor_tau,
                     delay_s=args.delay, wind=wind, drag=drag, noise=noise, seed=args.seed,
                     rotor_efficiency=args.rotor_efficiency, efficiency_from_s=args.efficiency_from,
                     initial_offset_m=args.initial_offset)
