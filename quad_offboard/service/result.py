"""How a flight ends: the exit codes, :class:`FlightAbort`, the :class:`FlightResult` with its metrics,
the stop message, and the ``fly --json`` document. Pure functions of what the flight left behind."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quad_offboard.logs.controller_log import FlightRecord
from quad_offboard.metrics import compute_metrics
from quad_offboard.service.recorder import TickRecorder
from quad_offboard.service.supervisor import Trigger

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_CONFIG = 2
EXIT_FAILSAFE = 3
EXIT_LINK_LOST = 4
EXIT_HANDSHAKE = 5
#: the autopilot left the offboard mode or disarmed mid-flight (an RC switch, a ground station, its
#: own failsafe): the app stopped commanding at once and did not re-engage
EXIT_TAKEOVER = 6
EXIT_SIGINT = 130
EXIT_SIGTERM = 143

#: stop kinds that are the pilot's, not the supervisor's (no failsafe; exit 0 / 130 / 143)
PILOT_KINDS = ("pilot", "signal", "takeover")


class FlightAbort(RuntimeError):
    """Ends a flight early with an exit code and a message for the user."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


@dataclass
class FlightResult:
    """The outcome of one flight (:meth:`quad_offboard.service.runner.FlightRunner.run`)."""

    exit_code: int
    message: str
    record: FlightRecord | None
    metrics: dict[str, Any] = field(default_factory=dict)
    failsafe: Trigger | None = None
    failsafe_time_unix: float | None = None
    stopped_by: str | None = None  # a pilot (key) or signal stop: not a failsafe
    timing: dict[str, float] = field(default_factory=dict)
    link_latency_ms: dict[str, float] = field(default_factory=dict)
    hand_back_confirmed: bool | None = None
    completed: bool = False
    #: what the link and the telemetry refused during the flight, by reason (docs/fly.md)
    rejected: dict[str, int] = field(default_factory=dict)
    #: estimator frame resets taken out of the controller's state
    estimator_resets: int = 0


def stop_message(trig: Trigger, engaged: bool, confirmed: bool | None) -> str:
    """What a stopped flight says: the cause, and whether the hand-back (*confirmed*: True, False, or
    None when there was nothing to hand back) was confirmed. A stop before engagement never claims a
    land or hold it did not command."""
    if confirmed is None:
        outcome = ("nothing to hand back (neither armed nor in offboard)" if engaged else
                   "before engagement, nothing to hand back (neither armed nor in offboard)")
    else:
        outcome = f"{trig.action} " + ("confirmed" if confirmed else "NOT confirmed")
        if not engaged:
            outcome = f"before engagement: {outcome}"
    if trig.kind == "signal":
        return f"interrupted ({trig.cause}): {outcome}"
    if trig.kind == "pilot":
        return f"stopped by the pilot ({trig.cause}): {outcome}"
    return f"failsafe {trig.describe()}" + (" (NOT confirmed)" if confirmed is False else "")


def split_stop(stop_reason: Trigger | None) -> tuple[Trigger | None, str | None]:
    """(failsafe, stopped_by): a stop by the pilot (dashboard key), a signal or a takeover is not a
    failsafe; it is kept in ``stopped_by``, so ``--json`` and ``report`` (exit 1 = failsafe) agree with
    exit 0 / 130 / 143."""
    if stop_reason is None:
        return None, None
    if stop_reason.kind not in PILOT_KINDS:
        return stop_reason, None
    return None, stop_reason.describe()


def rejected_counts(conn, session, telemetry) -> dict[str, int]:
    """Everything refused on the way in, by reason: undecodable bytes (bad CRC, truncated, garbage),
    valid frames from another address or another system, state messages out of order, with a time
    stamp far ahead, or with non-finite or absurd values, frames refused by signing."""
    st = conn.stats
    out = {"undecodable": st.parse_errors, "other_address": st.foreign_rx,
           "other_system": sum(session.ignored.values()),
           "state_out_of_order": telemetry.out_of_order,
           "state_time_implausible": telemetry.implausible}
    for reason, n in telemetry.rejected.items():
        out[f"state {reason}" if isinstance(reason, str) else f"ODOMETRY frames {reason}"] = n
    sig = conn.signing
    if sig is not None:
        for reason, n in sig.rejected.items():
            out[f"signing: {reason}"] = n
    return {k: int(v) for k, v in out.items()}


def close_record(recorder: TickRecorder | None, summary: dict[str, Any], scenario: str,
                 controller: str) -> tuple[FlightRecord | None, dict[str, Any]]:
    """(record, metrics) of the flown ticks; the controller log is closed with *summary*. No tick flown:
    the metrics say only what was meant to fly."""
    empty = {"scenario": scenario, "controller": controller, "diverged": False}
    if recorder is None:
        return None, empty
    record = recorder.record(summary)
    recorder.close(summary)
    return record, (compute_metrics(record) if len(record) else empty)


def result_json(result: FlightResult, req) -> dict[str, Any]:
    """The ``fly --json`` document: the simulate metric keys + loop/latency figures + failsafe."""
    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, np.generic):
            return clean(v.item())
        return v
    doc = {k: clean(v) for k, v in result.metrics.items()}
    doc.update({
        "loop_jitter_p99_ms": clean(result.timing.get("loop_jitter_p99_ms", math.nan)),
        "latency_p50_ms": clean(result.timing.get("latency_p50_ms", math.nan)),
        "latency_p99_ms": clean(result.timing.get("latency_p99_ms", math.nan)),
        "failsafe": result.failsafe.describe() if result.failsafe else None,
        "failsafe_kind": result.failsafe.kind if result.failsafe else None,
        "stop_time_unix": result.failsafe_time_unix,
        "stopped_by": result.stopped_by,
        "exit_code": result.exit_code,
        "message": result.message,
        "completed": result.completed,
        "hand_back_confirmed": result.hand_back_confirmed,
        "lockstep": req.lockstep,
        "output": req.cfg.output,
        "rate_hz": req.cfg.rate_hz,
        "ticks": len(result.record) if result.record is not None else 0,
        "timing": {k: clean(v) for k, v in result.timing.items()},
        "link_latency": {k: clean(v) for k, v in result.link_latency_ms.items()},
        "rejected": dict(result.rejected),
        "estimator_resets": result.estimator_resets,
    })
    return doc


def write_json(path: str | Path, doc: dict[str, Any]) -> None:
    """Write *doc* to *path* (``-`` = stdout)."""
    text = json.dumps(doc, indent=2, sort_keys=False)
    if str(path) == "-":
        print(text, flush=True)
    else:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text + "\n")
