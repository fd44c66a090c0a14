"""The SITL's configuration (``config/sitl/*.yaml``), loaded through :mod:`quad_offboard.config` so that
unknown keys and bad values are reported with the file, the key and a did-you-mean hint."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from quad_offboard.config import ConfigError, build_dataclass, load_yaml, resolve_config
from quad_offboard.link.polling import check_spin_s, default_spin_s
from sitl.endpoint import parse_hostport
from sitl.flight_control import FlightControlGains, gains_from_dict
from sitl.streams import stream_rates_from_config
from sitl.vehicle import SitlPhysicsConfig, physics_config_from_dict

#: Streams of the offboard API link when the config names none (PX4's "onboard" flavour of rates).
DEFAULT_OFFBOARD_STREAMS: dict[str, float] = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "EXTENDED_SYS_STATE": 2.0, "ATTITUDE": 50.0,
    "ATTITUDE_QUATERNION": 50.0, "LOCAL_POSITION_NED": 50.0, "ODOMETRY": 50.0, "GLOBAL_POSITION_INT": 10.0,
    "HOME_POSITION": 0.5, "HIGHRES_IMU": 50.0, "ATTITUDE_TARGET": 10.0, "ACTUATOR_OUTPUT_STATUS": 10.0,
    "SYSTEM_TIME": 1.0, "GPS_RAW_INT": 5.0, "BATTERY_STATUS": 1.0, "ALTITUDE": 10.0, "VFR_HUD": 10.0,
}
#: Streams of the GCS link when the config names none (PX4's "normal" rates).
DEFAULT_GCS_STREAMS: dict[str, float] = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "EXTENDED_SYS_STATE": 1.0, "ATTITUDE": 20.0,
    "LOCAL_POSITION_NED": 10.0, "GLOBAL_POSITION_INT": 5.0, "HOME_POSITION": 0.5, "ATTITUDE_TARGET": 2.0,
    "ACTUATOR_OUTPUT_STATUS": 2.0, "SYSTEM_TIME": 1.0, "GPS_RAW_INT": 1.0, "BATTERY_STATUS": 0.5,
    "ALTITUDE": 1.0, "VFR_HUD": 4.0,
}


@dataclass(frozen=True)
class LinkConfig:
    """One UDP link: ``bind`` HOST:PORT, ``remote`` HOST:PORT it sends to ("" = only reply to peers),
    ``streams`` {MESSAGE_NAME: Hz}."""

    bind: str
    remote: str = ""
    streams: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_OFFBOARD_STREAMS))


@dataclass(frozen=True)
class LockstepConfig:
    """``lockstep:`` (docs/lockstep.md)."""

    enabled: bool = False
    period_s: float = 0.004
    release_s: float = 2.0
    keepalive_s: float = 1.0
    #: link blackouts in simulated time: (start, duration) in s of scenario time (from offboard engagement).
    #: Nothing passes between the SITL and its clients in a window while the simulation goes on by itself
    #: (the autopilot's offboard-loss failsafe included): a lost link counted in ticks, not in wall time.
    blackouts_s: tuple[tuple[float, float], ...] = ()
    #: wait for the client's answer by polling the sockets for up to this long (wall s) before sleeping
    #: in ``select`` (quad_offboard/link/polling.py: a sleeping process is woken 50-150 us late on this
    #: kind of machine, twice per tick; polling stops while another task wants the CPU). None: 2 ms when
    #: the process may run on two or more CPUs, else 0. docs/lockstep.md "Waiting".
    spin_s: float | None = None

    def __post_init__(self) -> None:
        check_period(self.period_s, "lockstep.period_s")
        if self.release_s <= 0 or self.keepalive_s <= 0:
            raise ConfigError("lockstep.release_s and lockstep.keepalive_s must be positive")
        check_spin_s(self.spin_s, "lockstep.spin_s")
        for start, dur in self.blackouts_s:
            if not (start >= 0 and dur > 0):
                raise ConfigError(f"lockstep.blackouts_s: ({start}, {dur}) needs start >= 0 and duration > 0 (s)")

    @property
    def spin_budget_s(self) -> float:
        """The polling budget in use (``spin_s``, or its default for this machine)."""
        return default_spin_s(self.spin_s)

    def in_blackout(self, scenario_t: float | None) -> bool:
        """Is scenario time *scenario_t* (None: not started) inside a blackout window?"""
        return scenario_t is not None and any(s <= scenario_t < s + d for s, d in self.blackouts_s)


def check_period(period_s: float, where: str) -> int:
    """A control period must be a whole number of microseconds, >= 1 ms; returns it in us."""
    us = round(period_s * 1e6)
    if not 1000 <= us <= 1_000_000 or abs(us - period_s * 1e6) > 1e-3:
        raise ConfigError(f"{where}: must be a whole number of microseconds in [0.001, 1] s, "
                          f"got {period_s!r}")
    return int(us)


@dataclass(frozen=True)
class SitlConfig:
    """Everything ``quad-sitl`` needs; see config/sitl/default.yaml for the documented keys."""

    flavour: Literal["px4", "ardupilot"] = "px4"
    system_id: int = 1
    component_id: int = 1
    vehicle: str = "paper"
    #: real-time tick: the internal controllers run and streams are scheduled every control period
    control_period_s: float = 0.004
    speed: float = 1.0
    allow_non_loopback: bool = False
    peer_timeout_s: float = 10.0
    #: SCHED_FIFO priority of the simulation loop once started (1-99; 0 = ordinary scheduling): on a loaded
    #: machine an ordinary process loses whole time slices (about 3 ms), i.e. late ticks; needs root
    rt_priority: int = 0
    links: dict[str, LinkConfig] = field(default_factory=lambda: {
        "offboard": LinkConfig("127.0.0.1:14580", "127.0.0.1:14540", dict(DEFAULT_OFFBOARD_STREAMS)),
        "gcs": LinkConfig("127.0.0.1:18570", "127.0.0.1:14550", dict(DEFAULT_GCS_STREAMS)),
    })
    lockstep: LockstepConfig = field(default_factory=LockstepConfig)
    #: overrides of the flavour's MAVLink parameters, by MAVLink name (COM_OF_LOSS_T: 0.5)
    params: dict[str, float] = field(default_factory=dict)
    physics: dict[str, Any] = field(default_factory=dict)
    flight_control: dict[str, Any] = field(default_factory=dict)
    #: MAVLink 2 signing: a key file (64 hex digits or 32 raw bytes, mode 600; `quad-offboard keygen`);
    #: with it every frame sent is signed and signed frames are checked
    signing_key_file: str | None = None
    #: with a key: reject unsigned, wrongly signed and replayed frames (RADIO_STATUS excepted)
    require_signing: bool = False

    def __post_init__(self) -> None:
        if not 1 <= self.system_id <= 255:
            raise ConfigError(f"system_id: must be in 1..255, got {self.system_id}")
        if self.component_id != 1:
            raise ConfigError(f"component_id: the autopilot must be component 1 (MAVSDK and MAVProxy look "
                              f"for it there), got {self.component_id}")
        check_period(self.control_period_s, "control_period_s")
        if not 0 <= self.rt_priority <= 99:
            raise ConfigError(f"rt_priority: must be in 0..99 (0 = ordinary scheduling), got {self.rt_priority}")
        if not 0.01 <= self.speed <= 1000:
            raise ConfigError(f"speed: must be in [0.01, 1000], got {self.speed}")
        if not self.links:
            raise ConfigError("links: at least one link is needed")
        for name, link in self.links.items():
            parse_hostport(link.bind, f"links.{name}.bind", self.allow_non_loopback)
            if link.remote:
                parse_hostport(link.remote, f"links.{name}.remote", self.allow_non_loopback)
            stream_rates_from_config(link.streams, f"links.{name}.streams")
        if self.peer_timeout_s <= 0:
            raise ConfigError("peer_timeout_s: must be positive")
        if self.require_signing and not self.signing_key_file:
            raise ConfigError("require_signing: needs signing_key_file (or --signing-key FILE)")

    def physics_config(self) -> SitlPhysicsConfig:
        return physics_config_from_dict(self.physics, where="physics")

    def gains(self) -> FlightControlGains:
        return gains_from_dict(self.flight_control, where="flight_control")

    def replace(self, **changes: Any) -> SitlConfig:
        return dataclasses.replace(self, **changes)


def load_sitl_config(name_or_path: str | Path = "default") -> SitlConfig:
    """Load ``config/sitl/NAME.yaml`` or a path; every error names the file and the key."""
    path = resolve_config(name_or_path, "sitl")
    data = load_yaml(path)
    try:
        cfg = build_dataclass(SitlConfig, data)
        cfg.physics_config()
        cfg.gains()
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
    return cfg
