"""The controller log: one CSV row per controller tick, written by ``simulate --log`` and by the MAVLink
service alike, read back by ``quad-offboard plot`` and ``quad-offboard report``.

File layout (text, UTF-8)::

    # quad-offboard controller log v1
    # meta {"scenario": "circle", "controller": "recommended", "plant_kind": "thrust-torque", ...}
    t,xp_x,xp_y,...,y_z,...,ym_z,...,yd_z,...,e_z,...,r_z,...,u_F_z,...,diag_theta_dev_norm,...,loop_dt_ms,...
    0.000,0.65,...
    ...
    # summary {"diverged": false, "failsafe": null, ...}

``meta`` is one JSON object (scenario, controller, plant kind, rates, input names and the metric
spec needed to recompute the metrics without the scenario file); ``summary`` is written on close.
Rows are flushed every ``flush_every`` rows (default: every row) so that a crash loses at most the
row being written; the reader skips a truncated last line. Empty fields are NaN.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from quad_offboard.control.base import ControlOutput
from quad_offboard.vehicle.dynamics import OUTPUT_NAMES, STATE_NAMES

MAGIC = "# quad-offboard controller log v1"
#: Loop-timing columns (milliseconds; NaN where a loop does not measure them, e.g. latency in-process).
TIMING_FIELDS = ("loop_dt_ms", "compute_ms", "latency_ms")


class LogFormatError(ValueError):
    """A file is not a controller log, or is damaged beyond its last row."""


@dataclass
class FlightRecord:
    """A flown trajectory, one entry per controller tick (from the simulation or from a log).

    Arrays: ``t`` (N,), ``x`` (N, 12) the full state x_p in the scenario frame, ``y``, ``y_m``,
    ``y_d``, ``e``, ``r``, ``u`` (N, 4) in the paper's output order [z, y, x, psi];
    ``diagnostics`` and ``timing`` map names to (N,) arrays.
    """

    meta: dict[str, Any]
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    y_m: np.ndarray
    y_d: np.ndarray
    e: np.ndarray
    r: np.ndarray
    u: np.ndarray
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)
    timing: dict[str, np.ndarray] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def input_names(self) -> tuple[str, ...]:
        """Names of the input columns (plant-kind dependent)."""
        return tuple(self.meta.get("input_names", ("u0", "u1", "u2", "u3")))


def _columns(input_names: Sequence[str], diagnostic_keys: Sequence[str]) -> list[str]:
    cols = ["t"] + [f"xp_{n}" for n in STATE_NAMES]
    for prefix in ("y", "ym", "yd", "e", "r"):
        cols += [f"{prefix}_{n}" for n in OUTPUT_NAMES]
    cols += [f"u_{n}" for n in input_names]
    cols += [f"diag_{k}" for k in diagnostic_keys]
    cols += list(TIMING_FIELDS)
    return cols


def column_floats(arr: Any, n: int) -> list[float]:
    """Exactly *n* floats of *arr* (truncated, or padded with NaN), so every row has every column: the
    values as float64 holds them (a float64 vector of that size is taken as it is)."""
    if type(arr) is np.ndarray and arr.ndim == 1 and arr.dtype == np.float64 and arr.size == n:
        return arr.tolist()
    v = np.asarray(arr, float).ravel().tolist()
    if len(v) >= n:
        return v[:n]
    return v + [math.nan] * (n - len(v))


class ControllerLogWriter:
    """Write a controller log; use as a context manager or call :meth:`close`.

    *diagnostic_keys*: the diagnostic columns; if None they are taken (sorted) from the first row's
    ``ControlOutput.diagnostics`` — keys that appear only later are not logged.
    """

    def __init__(self, path: str | Path | TextIO, meta: Mapping[str, Any], input_names: Sequence[str],
                 diagnostic_keys: Sequence[str] | None = None, flush_every: int = 1) -> None:
        if flush_every < 1:
            raise ValueError("flush_every must be >= 1")
        if isinstance(path, (str, Path)):
            self.path: Path | None = Path(path)
            if self.path.parent and not self.path.parent.exists():
                self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh: TextIO = open(self.path, "w", encoding="utf-8", newline="")
        else:
            self.path, self._fh = None, path
        self.meta = dict(meta)
        self.meta["input_names"] = list(input_names)
        self.input_names = tuple(input_names)
        self.diagnostic_keys = None if diagnostic_keys is None else tuple(diagnostic_keys)
        self.flush_every = flush_every
        self.rows = 0
        self._header_written = False
        self._closed = False
        self._template = ""          # one '%.10g' per column, set with the header
        self._fh.write(MAGIC + "\n")
        self._fh.write("# meta " + json.dumps(self.meta, default=_json_default) + "\n")
        self._fh.flush()

    def _write_header(self, out: ControlOutput) -> None:
        if self.diagnostic_keys is None:
            self.diagnostic_keys = tuple(sorted(k for k, v in out.diagnostics.items() if np.isscalar(v)))
        self.meta["diagnostic_keys"] = list(self.diagnostic_keys)
        cols = _columns(self.input_names, self.diagnostic_keys)
        self._fh.write(",".join(cols) + "\n")
        # one %-format of a precomputed template per row (not one format call per value): '%.10g' is
        # exactly f'{v:.10g}', and the NaN fields ('nan') are emptied afterwards
        self._template = ",".join(["%.10g"] * len(cols)) + "\n"
        self._header_written = True

    def write_tick(self, t: float, x_p: np.ndarray, y_d: np.ndarray, out: ControlOutput,
                   timing: Mapping[str, float] | None = None) -> None:
        """One row: time, the full state x_p (12), the controller's output and optional loop timing."""
        if self._closed:
            raise ValueError("controller log is closed")
        n = len(STATE_NAMES)  # a 9-state x_p leaves the rates NaN
        self.write_columns(t, column_floats(x_p, n), column_floats(out.y, 4), column_floats(out.y_m, 4),
                           column_floats(y_d, 4), column_floats(out.e, 4), column_floats(out.r, 4),
                           column_floats(out.u, 4), out, timing)

    def write_columns(self, t: float, x_p: list[float], y: list[float], y_m: list[float], y_d: list[float],
                      e: list[float], r: list[float], u: list[float], out: ControlOutput,
                      timing: Mapping[str, float] | None = None) -> None:
        """:meth:`write_tick` with the vectors already as :func:`column_floats` (12 floats for x_p, 4 for
        each of the others): the flight's recorder has them for its own columns."""
        if self._closed:
            raise ValueError("controller log is closed")
        if not self._header_written:
            self._write_header(out)
        timing = timing or {}
        # the row as a list of floats, formatted by one template
        row = [float(t), *x_p, *y, *y_m, *y_d, *e, *r, *u]
        diag = out.diagnostics
        for k in self.diagnostic_keys or ():
            row.append(float(diag.get(k, math.nan)))
        for k in TIMING_FIELDS:
            row.append(float(timing.get(k, math.nan)))
        line = self._template % tuple(row)
        if "n" in line:  # 'nan' (digits, '.', '-', '+', 'e' and 'inf' hold no other 'n'): an empty field
            line = ",".join("" if f == "nan" else f for f in line[:-1].split(",")) + "\n"
        self._fh.write(line)
        self.rows += 1
        if self.rows % self.flush_every == 0:
            self._fh.flush()

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        """Write the summary line (if any) and close the file."""
        if self._closed:
            return
        if summary is not None:
            self._fh.write("# summary " + json.dumps(dict(summary), default=_json_default) + "\n")
        self._fh.flush()
        if self.path is not None:
            self._fh.close()
        self._closed = True

    def __enter__(self) -> ControllerLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_record(path: str | Path, record: FlightRecord) -> None:
    """Write a whole :class:`FlightRecord` (e.g. a finished simulation) as a controller log."""
    keys = list(record.diagnostics)
    with ControllerLogWriter(path, record.meta, record.input_names, keys) as w:
        for k in range(len(record)):
            out = ControlOutput(u=record.u[k], y=record.y[k], y_m=record.y_m[k], e=record.e[k], r=record.r[k],
                                diagnostics={n: record.diagnostics[n][k] for n in keys})
            w.write_tick(record.t[k], record.x[k], record.y_d[k], out,
                         {n: record.timing[n][k] for n in record.timing})
        w.close(record.summary)


def read_controller_log(path: str | Path) -> FlightRecord:
    """Read a controller log back into a :class:`FlightRecord` (a truncated last row is skipped)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise LogFormatError(f"{p}: cannot read ({exc.strerror or exc})") from exc
    lines = text.splitlines(keepends=True)
    if not lines or lines[0].strip() != MAGIC:
        raise LogFormatError(f"{p}: not a quad-offboard controller log (first line must be {MAGIC!r})")
    meta: dict[str, Any] = {}
    summary: dict[str, Any] = {}
    header: list[str] | None = None
    rows: list[list[float]] = []
    for n, line in enumerate(lines[1:], start=2):
        if line.startswith("# meta "):
            meta = _parse_json(line[7:], p, n)
        elif line.startswith("# summary "):
            summary = _parse_json(line[10:], p, n)
        elif line.startswith("#") or not line.strip():
            continue
        elif header is None:
            header = next(csv.reader(io.StringIO(line)))
        else:
            if not line.endswith("\n") and n == len(lines):
                break  # the row being written when the process stopped
            fields = line.rstrip("\r\n").split(",")
            if len(fields) != len(header):
                if n == len(lines):
                    break
                raise LogFormatError(f"{p}:{n}: {len(fields)} fields, header has {len(header)}")
            try:
                rows.append([float(f) if f else math.nan for f in fields])
            except ValueError as exc:
                raise LogFormatError(f"{p}:{n}: not a number ({exc})") from exc
    if header is None:
        raise LogFormatError(f"{p}: no column header (the run stopped before its first tick)")
    data = np.array(rows, dtype=float).reshape(len(rows), len(header))
    col = {name: i for i, name in enumerate(header)}

    def block(names: Sequence[str]) -> np.ndarray:
        missing = [c for c in names if c not in col]
        if missing:
            raise LogFormatError(f"{p}: missing columns {missing}")
        return data[:, [col[c] for c in names]]

    input_names = meta.get("input_names") or [h[2:] for h in header if h.startswith("u_")]
    meta.setdefault("input_names", input_names)
    return FlightRecord(
        meta=meta, t=block(["t"])[:, 0],
        x=block([f"xp_{s}" for s in STATE_NAMES]),
        y=block([f"y_{s}" for s in OUTPUT_NAMES]), y_m=block([f"ym_{s}" for s in OUTPUT_NAMES]),
        y_d=block([f"yd_{s}" for s in OUTPUT_NAMES]), e=block([f"e_{s}" for s in OUTPUT_NAMES]),
        r=block([f"r_{s}" for s in OUTPUT_NAMES]), u=block([f"u_{s}" for s in input_names]),
        diagnostics={h[5:]: data[:, i] for h, i in col.items() if h.startswith("diag_")},
        timing={h: data[:, col[h]] for h in TIMING_FIELDS if h in col},
        summary=summary,
    )


def _parse_json(text: str, p: Path, n: int) -> dict[str, Any]:
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise LogFormatError(f"{p}:{n}: damaged JSON ({exc})") from exc
    if not isinstance(obj, dict):
        raise LogFormatError(f"{p}:{n}: expected a JSON object")
    return obj
