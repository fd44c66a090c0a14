"""The one assembly of a :class:`~quad_offboard.logs.controller_log.FlightRecord` from per-tick columns,
for ``simulate`` (its Python loop and its compiled loop) and for ``fly``: the same meta keys, the outputs
y read off the state x_p (eq. 6 order, ``OUTPUT_INDICES``), every block its own float array."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from quad_offboard.logs.controller_log import FlightRecord
from quad_offboard.metrics import metric_spec
from quad_offboard.scenario import Scenario
from quad_offboard.vehicle.dynamics import OUTPUT_INDICES


def flight_meta(source: str, scenario: Scenario, controller: str, plant_kind: str, rate_hz: float,
                duration_s: float, input_names: Sequence[str], *, physics_hz: float | None = None,
                **extra: Any) -> dict[str, Any]:
    """What a record says about its flight: where it was flown (``simulate`` or ``fly``), the scenario and
    its metric set, the controller, the plant kind and the rates; *extra* keys follow (``fly``: the URL,
    lockstep, the output path, the autopilot)."""
    meta: dict[str, Any] = {"source": source, "scenario": scenario.name, "controller": controller,
                            "plant_kind": plant_kind, "rate_hz": rate_hz}
    if physics_hz is not None:
        meta["physics_hz"] = physics_hz
    meta.update(duration_s=duration_s, input_names=list(input_names), metric_spec=metric_spec(scenario).as_dict())
    meta.update(extra)
    return meta


def divergence_summary(reason: str | None, diverged_at: float | None, t: np.ndarray) -> dict[str, Any]:
    """The summary of a simulated flight: whether and why it diverged, and the last tick's time."""
    return {"diverged": reason is not None, "divergence": reason, "diverged_at_s": diverged_at,
            "t_end_s": float(t[-1]) if len(t) else 0.0}


def flight_record(meta: Mapping[str, Any], t, x, *, y_d, y_m, e, r, u, diagnostics: Mapping[str, Any],
                  timing: Mapping[str, Any], summary: dict[str, Any]) -> FlightRecord:
    """A :class:`FlightRecord` of N ticks: *t* (N,), *x* N x 12 states (a list, an ``array('d')`` or an
    array), *y_d*, *y_m*, *e*, *r*, *u* N x 4 each, *diagnostics* and *timing* name -> N values."""
    t = np.array(t, float)
    n = t.size
    x = np.array(x, float).reshape(n, 12)

    def block(v) -> np.ndarray:
        return np.array(v, float).reshape(n, 4)

    return FlightRecord(
        meta=dict(meta), t=t, x=x, y=x[:, list(OUTPUT_INDICES)], y_m=block(y_m), y_d=block(y_d), e=block(e),
        r=block(r), u=block(u), diagnostics={k: np.array(v, float) for k, v in diagnostics.items()},
        timing={k: np.array(v, float) for k, v in timing.items()}, summary=summary)
