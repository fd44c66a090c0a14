"""Figures of merit of a flown trajectory , the same for ``simulate``, ``fly`` and
``report LOG``.

Step scenarios (paper §5, Fig. 2), on the stepped output (z for the elevation change):
``rise_time_s`` (10 % to 90 % of the step), ``t90_s`` (from the step time to 90 %), ``overshoot_pct``,
``settling_time_s`` (from the step until the output stays within 2 cm of the final value, judged
before any disturbance), ``steady_state_error_m`` (mean |y - y_d| over the last 1 s before the
disturbance), ``disturbance_peak_m`` (largest |y - y_d| after it) and ``disturbance_recovery_s`` (from
the disturbance until |y - y_d| is back within 2 cm and stays there).

Path scenarios (paper §5, Fig. 3), on the horizontal error ||(x, y) - (x_d, y_d)||: ``max_error_m``,
``error_at_3s_m``, ``time_to_1cm_s`` (the first time after which the error stays below 1 cm),
``rms_error_last4s_m``; and ``altitude_rms_last4s_m`` (RMS of z - z_d over the last 4 s).

Every result has ``scenario``, ``controller`` and ``diverged``. A figure that cannot be determined
(never reached, run too short, run diverged before it) is None, never a made-up number.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

if TYPE_CHECKING:
    from quad_offboard.logs.controller_log import FlightRecord
    from quad_offboard.scenario import Scenario

#: Output index of y = [z, y, x, psi] (paper §2.3).
OUTPUT_INDEX = {"z": 0, "y": 1, "x": 2, "psi": 3}
STEP_BAND_M = 0.02
PATH_BAND_M = 0.01
STEADY_WINDOW_S = 1.0
LAST_WINDOW_S = 4.0
ERROR_AT_S = 3.0

STEP_KEYS = ("rise_time_s", "t90_s", "overshoot_pct", "settling_time_s", "steady_state_error_m",
             "disturbance_peak_m", "disturbance_recovery_s")
PATH_KEYS = ("max_error_m", "error_at_3s_m", "time_to_1cm_s", "rms_error_last4s_m", "altitude_rms_last4s_m")


@dataclass(frozen=True)
class MetricSpec:
    """What a record is judged on: the metric set, the step and disturbance times, the stepped output."""

    kind: Literal["step", "path"]
    scenario: str = ""
    t_step_s: float | None = None
    t_disturbance_s: float | None = None
    axis: str = "z"

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MetricSpec:
        return cls(**{k: d[k] for k in ("kind", "scenario", "t_step_s", "t_disturbance_s", "axis") if k in d})


def metric_spec(scenario: Scenario) -> MetricSpec:
    """The :class:`MetricSpec` of a scenario: the step time of a (smooth) step reference, the first
    force or torque event as the disturbance, and the output whose reference changes most."""
    ref = scenario.reference
    t_step = None
    axis = "z"
    if ref.get("type") in ("step", "smooth_step"):
        t_step = float(ref.get("t_step_s", 1.0))
        traj = scenario.trajectory()
        dy = np.abs(traj.derivatives(t_step + float(ref.get("duration_s", 0.0)) + 1e-6)[:, 0]
                    - traj.derivatives(t_step - 1e-6)[:, 0])
        axis = ("z", "y", "x", "psi")[int(np.argmax(dy[:3]))]
    dist = [ev.t_s for ev in scenario.events if ev.kind.startswith(("force", "torque"))]
    return MetricSpec(kind=scenario.metrics, scenario=scenario.name, t_step_s=t_step,
                      t_disturbance_s=min(dist) if dist else None, axis=axis)


def _f(v: float | None) -> float | None:
    return None if v is None or not np.isfinite(v) else float(v)


def time_entering_band_for_good(t: np.ndarray, err: np.ndarray, band: float, t_from: float,
                                t_to: float | None = None) -> float | None:
    """First time in [t_from, t_to) after which |err| < band for the rest of the window (None if the
    window ends outside the band or is empty)."""
    sel = (t >= t_from) if t_to is None else (t >= t_from) & (t < t_to)
    ts, es = t[sel], np.abs(err[sel])
    if ts.size == 0 or es[-1] >= band:
        return None
    outside = np.nonzero(es >= band)[0]
    return float(ts[0] if outside.size == 0 else ts[outside[-1] + 1])


def step_metrics(t: np.ndarray, y: np.ndarray, y_d: np.ndarray, t_step: float,
                 t_disturbance: float | None = None, t_end: float | None = None) -> dict[str, float | None]:
    """Step figures of one output *y* against its desired value *y_d* (arrays over time *t*)."""
    t, y, y_d = (np.asarray(a, float) for a in (t, y, y_d))
    t_end = float(t[-1]) if t_end is None else t_end
    before = t < t_step
    y0 = float(y_d[before][-1]) if np.any(before) else float(y_d[0])
    t_pre = t_disturbance if t_disturbance is not None else np.inf
    win = (t >= t_step) & (t < t_pre)
    y1 = float(y_d[win][-1]) if np.any(win) else float(y_d[-1])
    out: dict[str, float | None] = dict.fromkeys(STEP_KEYS)
    amp = y1 - y0
    if amp == 0 or not np.any(win):
        return out
    prog = (y[win] - y0) / amp
    tw = t[win]

    def first(level: float) -> float | None:
        idx = np.nonzero(prog >= level)[0]
        if idx.size == 0:
            return None
        i = idx[0]
        if i == 0:
            return float(tw[0])
        # linear interpolation between samples for sub-tick resolution
        p0, p1 = prog[i - 1], prog[i]
        return float(tw[i - 1] + (level - p0) / (p1 - p0) * (tw[i] - tw[i - 1]))

    t10, t90 = first(0.1), first(0.9)
    out["rise_time_s"] = _f(t90 - t10) if t10 is not None and t90 is not None else None
    out["t90_s"] = _f(t90 - t_step) if t90 is not None else None
    out["overshoot_pct"] = float(max(0.0, np.max(prog) - 1.0) * 100.0)
    settle = time_entering_band_for_good(t, y - y1, STEP_BAND_M, t_step, t_disturbance)
    out["settling_time_s"] = _f(settle - t_step) if settle is not None else None
    t_ss_end = t_disturbance if t_disturbance is not None else t_end + 1e-12
    ss = (t >= t_ss_end - STEADY_WINDOW_S) & (t < t_ss_end) & (t >= t_step)
    out["steady_state_error_m"] = _f(float(np.mean(np.abs(y[ss] - y_d[ss])))) if np.any(ss) else None
    if t_disturbance is not None and np.any(t >= t_disturbance):
        after = t >= t_disturbance
        out["disturbance_peak_m"] = float(np.max(np.abs(y[after] - y_d[after])))
        back = time_entering_band_for_good(t, y - y_d, STEP_BAND_M, t_disturbance)
        out["disturbance_recovery_s"] = _f(back - t_disturbance) if back is not None else None
    return out


def path_metrics(t: np.ndarray, pos: np.ndarray, pos_d: np.ndarray) -> dict[str, float | None]:
    """Path figures from NED positions *pos* and desired *pos_d* (N, 3) over time *t*."""
    t, pos, pos_d = (np.asarray(a, float) for a in (t, pos, pos_d))
    out: dict[str, float | None] = dict.fromkeys(PATH_KEYS)
    if t.size == 0:
        return out
    eh = np.hypot(pos[:, 0] - pos_d[:, 0], pos[:, 1] - pos_d[:, 1])
    ez = pos[:, 2] - pos_d[:, 2]
    out["max_error_m"] = float(np.max(eh))
    out["error_at_3s_m"] = float(np.interp(ERROR_AT_S, t, eh)) if t[-1] >= ERROR_AT_S else None
    out["time_to_1cm_s"] = time_entering_band_for_good(t, eh, PATH_BAND_M, float(t[0]))
    if t[-1] - t[0] >= LAST_WINDOW_S:
        last = t > t[-1] - LAST_WINDOW_S
        out["rms_error_last4s_m"] = float(np.sqrt(np.mean(eh[last] ** 2)))
        out["altitude_rms_last4s_m"] = float(np.sqrt(np.mean(ez[last] ** 2)))
    return out


def compute_metrics(record: FlightRecord, spec: MetricSpec | None = None) -> dict[str, Any]:
    """The metric dictionary of a flown record (``simulate --json``, ``report``, ``fly --json``)."""
    spec = spec or MetricSpec.from_dict(record.meta.get("metric_spec", {"kind": "path"}))
    diverged = bool(record.summary.get("diverged", False))
    res: dict[str, Any] = {
        "scenario": record.meta.get("scenario", spec.scenario),
        "controller": record.meta.get("controller", ""),
        "diverged": diverged,
    }
    if spec.kind == "step":
        i = OUTPUT_INDEX[spec.axis]
        res.update(step_metrics(record.t, record.y[:, i], record.y_d[:, i],
                                spec.t_step_s if spec.t_step_s is not None else 0.0, spec.t_disturbance_s))
    else:
        pos = record.x[:, 0:3]
        pos_d = record.y_d[:, [2, 1, 0]]
        res.update(path_metrics(record.t, pos, pos_d))
    if diverged:
        res["divergence"] = record.summary.get("divergence")
        res["diverged_at_s"] = record.summary.get("diverged_at_s")
        res["t_end_s"] = float(record.t[-1]) if len(record) else 0.0
    return res
