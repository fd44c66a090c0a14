"""The controller log of a flight, kept as it flies: one row per controller tick, written (and flushed)
at once, and the same ticks kept in flat columns for the :class:`FlightRecord` and its metrics."""

from __future__ import annotations

import math
from array import array
from pathlib import Path
from typing import Any

import numpy as np

from quad_offboard.control.base import ControlOutput
from quad_offboard.logs.controller_log import TIMING_FIELDS, ControllerLogWriter, FlightRecord, column_floats
from quad_offboard.logs.record import flight_record
from quad_offboard.service.outputs import Setpoint


class TickRecorder:
    """Collects the control phase, one entry per controller tick, and writes each tick to the
    controller log (:class:`ControllerLogWriter`, flushed every row) at once.

    Kept as flat ``array('d')`` columns, not one object per tick: a 20 s flight at 250 Hz used to keep
    5000 :class:`ControlOutput` objects, dicts and arrays (memory, and objects for the garbage collector
    to walk); now an append copies a few doubles."""

    def __init__(self, meta: dict[str, Any], input_names: tuple[str, ...],
                 log_path: Path | None = None) -> None:
        self.meta = meta
        self.input_names = input_names
        self.writer = ControllerLogWriter(log_path, meta, input_names) if log_path else None
        self.t = array("d")
        self._x = array("d")
        self._cols = {k: array("d") for k in ("y_d", "y_m", "e", "r", "u")}
        self.diagnostics: dict[str, array] = {}
        self.timing = {k: array("d") for k in TIMING_FIELDS}
        self.saturated = array("B")  # bit i: input i was clipped by the output limits

    def append(self, t: float, x: np.ndarray, y_d: np.ndarray, out: ControlOutput, sp: Setpoint,
               timing: dict[str, float]) -> None:
        n = len(self.t)
        self.t.append(t)
        # each vector as floats once, for the columns here and for the log row
        xs = column_floats(x, 12)
        yd, ym, e, r, u = (column_floats(y_d, 4), column_floats(out.y_m, 4), column_floats(out.e, 4),
                           column_floats(out.r, 4), column_floats(out.u, 4))
        self._x.extend(xs)
        cols = self._cols
        cols["y_d"].extend(yd)
        cols["y_m"].extend(ym)
        cols["e"].extend(e)
        cols["r"].extend(r)
        cols["u"].extend(u)
        for k, v in out.diagnostics.items():
            if type(v) is not float and not np.isscalar(v):  # a float is a scalar: no numpy call for it
                continue
            col = self.diagnostics.get(k)
            if col is None:  # a key first seen now: NaN for the ticks before
                col = self.diagnostics[k] = array("d", [math.nan]) * n
            col.append(float(v))
        for col in self.diagnostics.values():
            if len(col) == n:  # a key this tick did not report
                col.append(math.nan)
        for k, col in self.timing.items():
            col.append(float(timing.get(k, math.nan)))
        s0, s1, s2, s3 = sp.saturated
        self.saturated.append((1 if s0 else 0) | (2 if s1 else 0) | (4 if s2 else 0) | (8 if s3 else 0))
        if self.writer is not None:
            self.writer.write_columns(t, xs, column_floats(out.y, 4), ym, yd, e, r, u, out, timing)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def last_y_d(self) -> np.ndarray | None:
        """y_d of the newest tick (the dashboard's)."""
        return np.array(self._cols["y_d"][-4:]) if len(self.t) else None

    def recent_loop_dt_ms(self, n: int) -> list[float]:
        """loop_dt_ms of the last *n* ticks."""
        return list(self.timing["loop_dt_ms"][-n:])

    def record(self, summary: dict[str, Any]) -> FlightRecord:
        """The flown ticks as the shared :class:`FlightRecord` (what ``compute_metrics`` reads)."""
        return flight_record(dict(self.meta, input_names=list(self.input_names)), self.t, self._x,
                             **self._cols, diagnostics=dict(sorted(self.diagnostics.items())), timing=self.timing,
                             summary=summary)

    def close(self, summary: dict[str, Any]) -> None:
        if self.writer is not None:
            self.writer.close(summary)
            self.writer = None
