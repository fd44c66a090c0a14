"""Safety supervisor of the offboard service: pure checks, one latched trigger with its cause.

Every check returns a :class:`Trigger` (what happened, in words a pilot can act on, and the action:
``hold``, ``land`` or ``warn``) or ``None``. The runner turns the first non-warning trigger into
"stop driving, command hold/land and confirm it"; warnings (e.g. the adaptation alarm) are logged
once per kind and shown on the dashboard. Checks:

* telemetry timeout: a source (LOCAL_POSITION_NED/ODOMETRY, ATTITUDE/...) older than
  ``telemetry_timeout_s`` (default 0.3 s) -> never control from stale data;
* geofence: a horizontal box about the scenario origin and an altitude window above home;
* tilt: |phi| or |theta| above ``tilt_max_deg``;
* NaN/Inf guard: a non-finite state or plant input (the setpoint is then never sent);
* adaptation: ``ControlOutput.diagnostics['alarm']`` set by the controller's parameter bounds, or
  ``||Theta - Theta_0||`` above ``theta_dev_max``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

#: what a stop does: hand back in hold or land, only warn, or release (someone else has the vehicle)
Action = Literal["hold", "land", "warn", "release"]


@dataclass(frozen=True)
class SafetyConfig:
    """Limits and reactions of the supervisor (``safety:`` in ``config/fly/*.yaml``)."""

    telemetry_timeout_s: float = 0.3
    #: Lockstep only: the telemetry timeout above counts simulated time there (a SITL that is slow to
    #: answer is slow, not lost); the link counts as lost after this much *wall* time without any message
    #: at all from the autopilot. The loop re-sends its answer every 50 ms while it waits and the SITL
    #: answers that with the tick burst again, so a live SITL is never silent this long; a killed one is
    #: detected within it.
    lockstep_link_timeout_s: float = 0.4
    #: Half-widths (north, east) of the geofence box about the scenario origin, m.
    geofence_half_extent_m: tuple[float, float] = (10.0, 10.0)
    #: Altitude window above home, m (the minimum applies only once the scenario is being flown).
    altitude_min_m: float = 1.0
    altitude_max_m: float = 40.0
    tilt_max_deg: float = 35.0
    #: Bound on ||Theta - Theta_0||_F; ``null`` leaves it to the controller's own alarm.
    theta_dev_max: float | None = None
    on_telemetry_loss: Literal["hold", "land"] = "land"
    on_geofence: Literal["hold", "land"] = "hold"
    on_tilt: Literal["hold", "land"] = "hold"
    on_nonfinite: Literal["hold", "land"] = "hold"
    on_adaptation_alarm: Literal["warn", "hold", "land"] = "warn"

    def __post_init__(self) -> None:
        if self.telemetry_timeout_s <= 0:
            raise ValueError(f"telemetry_timeout_s must be positive, got {self.telemetry_timeout_s}")
        if self.lockstep_link_timeout_s <= 0:
            raise ValueError(f"lockstep_link_timeout_s must be positive, got {self.lockstep_link_timeout_s}")
        if min(self.geofence_half_extent_m) <= 0:
            raise ValueError(f"geofence_half_extent_m must be positive, got {self.geofence_half_extent_m}")
        if not self.altitude_min_m < self.altitude_max_m:
            raise ValueError(f"altitude_min_m ({self.altitude_min_m}) must be below altitude_max_m "
                             f"({self.altitude_max_m})")
        if not 0 < self.tilt_max_deg < 90:
            raise ValueError(f"tilt_max_deg must be in (0, 90), got {self.tilt_max_deg}")


@dataclass(frozen=True)
class Trigger:
    """One supervisor event: ``kind`` (telemetry, geofence, altitude, tilt, nonfinite, adaptation),
    the ``cause`` in words and the ``action`` taken."""

    kind: str
    cause: str
    action: Action
    t: float = math.nan

    def describe(self) -> str:
        """``"geofence: north 0.61 m ... -> hold"``."""
        return f"{self.kind}: {self.cause} -> {self.action}"


def check_telemetry(ages_s: Mapping[str, float], cfg: SafetyConfig) -> Trigger | None:
    """Telemetry timeout: the stalest source older than ``telemetry_timeout_s``."""
    stale = {k: v for k, v in ages_s.items() if not v <= cfg.telemetry_timeout_s}
    if not stale:
        return None
    name, age = max(stale.items(), key=lambda kv: kv[1] if math.isfinite(kv[1]) else math.inf)
    what = "never received" if not math.isfinite(age) else f"none for {age:.3f} s"
    return Trigger("telemetry", f"telemetry timeout: {name} {what} (limit {cfg.telemetry_timeout_s:.3f} s)",
                   cfg.on_telemetry_loss)


def check_state(x_local: np.ndarray, origin_local: np.ndarray, cfg: SafetyConfig,
                in_scenario: bool) -> Trigger | None:
    """Geofence, altitude window, tilt and finiteness of x_p (local NED, Euler angles in rad)."""
    # on floats (the control loop calls this every tick; numpy on a 12-vector costs more than the checks)
    x = np.asarray(x_local, dtype=float).ravel().tolist()
    if not all(map(math.isfinite, x)):
        bad = [i for i, v in enumerate(x) if not math.isfinite(v)]
        return Trigger("nonfinite", f"non-finite state entries {bad} in telemetry", cfg.on_nonfinite)
    o = np.broadcast_to(np.asarray(origin_local, dtype=float), (3,)).tolist()  # as numpy broadcasts it
    rel = (x[0] - o[0], x[1] - o[1], x[2] - o[2])
    hx, hy = cfg.geofence_half_extent_m
    if abs(rel[0]) > hx or abs(rel[1]) > hy:
        return Trigger("geofence", f"geofence breach: north {rel[0]:+.2f} m, east {rel[1]:+.2f} m from the "
                       f"scenario origin (box +-{hx:g} x +-{hy:g} m)", cfg.on_geofence)
    alt = -x[2]
    if alt > cfg.altitude_max_m:
        return Trigger("altitude", f"altitude {alt:.2f} m above the limit {cfg.altitude_max_m:g} m",
                       cfg.on_geofence)
    if in_scenario and alt < cfg.altitude_min_m:
        return Trigger("altitude", f"altitude {alt:.2f} m below the limit {cfg.altitude_min_m:g} m",
                       cfg.on_geofence)
    tilt = math.degrees(max(abs(x[3]), abs(x[4])))
    if tilt > cfg.tilt_max_deg:
        return Trigger("tilt", f"tilt {tilt:.1f} deg above the limit {cfg.tilt_max_deg:g} deg "
                       f"(roll {math.degrees(x[3]):+.1f}, pitch {math.degrees(x[4]):+.1f})", cfg.on_tilt)
    return None


def check_command(u: np.ndarray, diagnostics: Mapping[str, float], cfg: SafetyConfig) -> Trigger | None:
    """NaN/Inf guard on the plant input and the adaptation alarm."""
    u = np.asarray(u, dtype=float)
    values = u.tolist() if u.ndim == 1 else u.ravel().tolist()
    if not all(map(math.isfinite, values)):
        return Trigger("nonfinite", f"controller produced a non-finite input u = {u.tolist()}; not sent",
                       cfg.on_nonfinite)
    if float(diagnostics.get("alarm", 0.0) or 0.0) > 0:
        dev = diagnostics.get("theta_dev_norm", math.nan)
        return Trigger("adaptation", f"adaptive parameters at their bound (||Theta - Theta_0|| = {dev:.4g})",
                       cfg.on_adaptation_alarm)
    dev = float(diagnostics.get("theta_dev_norm", 0.0) or 0.0)
    if cfg.theta_dev_max is not None and not dev <= cfg.theta_dev_max:
        return Trigger("adaptation", f"||Theta - Theta_0|| = {dev:.4g} above {cfg.theta_dev_max:.4g}",
                       cfg.on_adaptation_alarm)
    return None


@dataclass
class Supervisor:
    """Holds the first stopping trigger and the warnings seen; the checks themselves are pure."""

    cfg: SafetyConfig = field(default_factory=SafetyConfig)
    tripped: Trigger | None = None
    warnings: dict[str, Trigger] = field(default_factory=dict)
    history: list[Trigger] = field(default_factory=list)

    @property
    def state(self) -> str:
        """``ok``, ``warn: <kind>`` or ``<action>: <kind>`` for the dashboard."""
        if self.tripped:
            return f"{self.tripped.action.upper()}: {self.tripped.kind}"
        if self.warnings:
            return "WARN: " + ", ".join(self.warnings)
        return "ok"

    def offer(self, trig: Trigger | None, t: float) -> Trigger | None:
        """Record *trig*; return it when it is new (the first stop, or the first warning of its kind)."""
        if trig is None:
            return None
        trig = Trigger(trig.kind, trig.cause, trig.action, t)
        if trig.action == "warn":
            if trig.kind in self.warnings:
                return None
            self.warnings[trig.kind] = trig
            self.history.append(trig)
            return trig
        if self.tripped is not None:
            return None
        self.tripped = trig
        self.history.append(trig)
        return trig
