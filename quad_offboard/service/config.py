"""Configuration of ``quad-offboard fly`` (``config/fly/*.yaml``), loaded with the shared YAML code.

Command-line flags override the file; every key is checked by :func:`quad_offboard.config.build_dataclass`
(unknown keys get a did-you-mean hint).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from quad_offboard.config import ConfigError, build_dataclass, load_yaml, resolve_config
from quad_offboard.link.polling import check_spin_s
from quad_offboard.service.outputs import OutputKind, OutputLimits
from quad_offboard.service.supervisor import SafetyConfig


@dataclass(frozen=True)
class TakeoffConfig:
    """Climb to the scenario's start point when the vehicle starts on the ground (PX4: position setpoints)."""

    #: The vehicle counts as "on the ground" below this altitude above home, m.
    ground_altitude_m: float = 0.3
    #: Reached when within this distance of the origin and slower than ``settle_speed_m_s``.
    tolerance_m: float = 0.1
    settle_speed_m_s: float = 0.1
    timeout_s: float = 30.0


@dataclass(frozen=True)
class FlyConfig:
    """Everything ``fly`` needs besides the link URL and the scenario."""

    controller: str = "recommended"
    #: Estimated vehicle parameters (the design model; the truth lives in the SITL).
    vehicle: str = "paper"
    output: OutputKind = "thrust-torque"
    autopilot: Literal["auto", "px4", "ardupilot"] = "auto"
    #: the autopilot's MAVLink system id; None: the first autopilot heard, and a flight refused if
    #: another one answers on the same link (which one to command is the user's choice, not the link's)
    target_system: int | None = None
    rate_hz: float = 250.0
    #: Telemetry rate requested with SET_MESSAGE_INTERVAL (ODOMETRY, or LOCAL_POSITION_NED + ATTITUDE), Hz.
    telemetry_hz: float = 250.0
    #: Where the state comes from: ``odometry`` (one message a tick), ``split`` (LOCAL_POSITION_NED +
    #: ATTITUDE, two) or ``auto``: ODOMETRY if the autopilot accepts the stream at telemetry_hz (PX4), else
    #: split (ArduPilot sends no ODOMETRY). With ODOMETRY the duplicates are switched off (docs/fly.md).
    telemetry_source: Literal["auto", "odometry", "split"] = "auto"
    #: SCHED_FIFO priority of the flight loop (1-99; 0 = ordinary scheduling), taken after start-up and
    #: given back after the flight. On a loaded machine an ordinary process is preempted for a whole time
    #: slice (about 3 ms here), which is the loop's jitter p99; needs root or CAP_SYS_NICE (docs/fly.md).
    rt_priority: int = 0
    #: Heading of the operating point: ``scenario`` (its heading_deg) or ``current``.
    heading: Literal["scenario", "current"] = "scenario"
    #: Safe hover setpoints streamed before asking for OFFBOARD (PX4 wants > 2 Hz for >= 1 s).
    prearm_stream_s: float = 1.0
    #: After the scenario: hand the vehicle back in ``hold`` or ``land`` (then disarm once landed).
    end_action: Literal["hold", "land"] = "land"
    disarm_after_land: bool = True
    land_timeout_s: float = 60.0
    connect_timeout_s: float = 15.0
    #: Handshake confirmation timeout (ACK and heartbeat), s.
    confirm_timeout_s: float = 3.0
    #: Delay compensation (quad_offboard/control/predictor.py): the controller is given the state its
    #: command will meet, predicted over the measured TIMESYNC round trip with the commands in flight.
    #: ``auto``: on in real time once the round trip exceeds delay_compensation_min_ms; ``off``; ``on``.
    #: Never in lockstep (there the link costs no simulated time).
    delay_compensation: Literal["auto", "on", "off"] = "auto"
    delay_compensation_min_ms: float = 5.0
    #: An estimator frame reset (ODOMETRY reset_counter, or a jump the reported velocities cannot explain)
    #: is taken out of the state the controller sees (``rebase``, quad_offboard/service/estimator.py), or
    #: flown as it comes (``ignore``: the jump becomes a tracking error).
    estimator_reset: Literal["rebase", "ignore"] = "rebase"
    #: Lockstep: poll the link for the SITL's next tick up to this long (wall s) before sleeping; None:
    #: 2 ms with two or more CPUs, else 0 (service/timing.py, docs/lockstep.md "Waiting").
    lockstep_spin_s: float | None = None
    takeoff: TakeoffConfig = field(default_factory=TakeoffConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    limits: OutputLimits = field(default_factory=OutputLimits)

    def __post_init__(self) -> None:
        if self.target_system is not None and not 1 <= self.target_system <= 255:
            raise ConfigError(f"target_system: a MAVLink system id is 1..255, got {self.target_system}")
        if not 1.0 <= self.rate_hz <= 2000.0:
            raise ConfigError(f"rate_hz: must be in [1, 2000] Hz, got {self.rate_hz:g}")
        if not 0 <= self.rt_priority <= 99:
            raise ConfigError(f"rt_priority: must be in 0..99 (0 = ordinary scheduling), got {self.rt_priority}")
        if not 0.0 <= self.delay_compensation_min_ms <= 1000.0:
            raise ConfigError("delay_compensation_min_ms: must be in [0, 1000], got "
                              f"{self.delay_compensation_min_ms:g}")
        check_spin_s(self.lockstep_spin_s, "lockstep_spin_s")
        if self.telemetry_hz <= 0:
            raise ConfigError(f"telemetry_hz: must be positive, got {self.telemetry_hz:g}")
        if self.prearm_stream_s < 1.0:
            raise ConfigError("prearm_stream_s: PX4 needs the setpoint stream for at least 1 s before "
                              f"OFFBOARD, got {self.prearm_stream_s:g}")


def load_fly_config(name_or_path: str | Path = "default") -> FlyConfig:
    """Load ``config/fly/NAME.yaml`` or a path."""
    path = resolve_config(name_or_path, "fly")
    try:
        return build_dataclass(FlyConfig, load_yaml(path))
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
