"""Paper-style figures of flown records (matplotlib, Agg backend: no display needed).

* step scenarios -- like the paper's Fig. 2: altitude (-z, up positive) against the desired and the
  reference-model altitude, and the force input F_z;
* path scenarios -- like Fig. 3: north and east positions against the desired path, the ground
  track, and the inputs [F_z, M_x, M_y, M_z] (or [F_z, p, q, r] for the rate plant);
* both get an adaptation row (||Theta - Theta_0||_F and epsilon/m) when the record carries them.

Several records (e.g. ``recommended`` and ``fixed`` on the same scenario) share the same axes: the
first is drawn solid, the others dashed; the desired signal is drawn once, in black.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from quad_offboard.logs.controller_log import FlightRecord  # noqa: E402

ADAPT_KEYS = (("theta_dev_norm", r"$\|\Theta - \Theta_0\|_F$"), ("eps_over_m", r"$\|\epsilon\| / m$"))
INPUT_UNITS = {"F_z": "N", "M_x": "N m", "M_y": "N m", "M_z": "N m", "p": "rad/s", "q": "rad/s", "r": "rad/s"}


def _style(k: int) -> dict:
    return {"lw": 1.6 if k == 0 else 1.2, "ls": "-" if k == 0 else "--", "color": f"C{k}"}


def _has_adaptation(records: Mapping[str, FlightRecord]) -> bool:
    """True when some record carries adaptation diagnostics that move (not a PID, not only `fixed`)."""
    for r in records.values():
        v = r.diagnostics.get("theta_dev_norm")
        if v is not None and np.any(np.isfinite(v)) and np.nanmax(np.abs(v)) > 0:
            return True
    return False


def _title(records: Mapping[str, FlightRecord], what: str) -> str:
    first = next(iter(records.values()))
    scen = first.meta.get("scenario", "")
    kind = first.meta.get("plant_kind", "")
    flags = [f"{lbl} DIVERGED" for lbl, r in records.items() if r.summary.get("diverged")]
    return f"{scen}: {what} ({kind})" + (" - " + ", ".join(flags) if flags else "")


def _adaptation_row(axes, records: Mapping[str, FlightRecord]) -> None:
    for ax, (key, label) in zip(axes, ADAPT_KEYS):
        drawn = False
        for k, (lbl, rec) in enumerate(records.items()):
            if key in rec.diagnostics:
                ax.plot(rec.t, rec.diagnostics[key], label=lbl, **_style(k))
                drawn = True
        ax.set_ylabel(label)
        ax.set_xlabel("time (s)")
        ax.grid(True, alpha=0.3)
        if drawn:
            ax.legend(fontsize=8)


def plot_step(records: Mapping[str, FlightRecord], path: str | Path) -> Path:
    """Fig. 2 style: altitude and F_z against time for each record."""
    adapt = _has_adaptation(records)
    fig, axes = plt.subplots(3 if adapt else 2, 1, figsize=(8, 9 if adapt else 6.5), squeeze=False)
    ax_alt, ax_f = axes[0, 0], axes[1, 0]
    first = next(iter(records.values()))
    ax_alt.plot(first.t, -first.y_d[:, 0], "k-", lw=0.9, label="desired")
    for k, (lbl, rec) in enumerate(records.items()):
        ax_alt.plot(rec.t, -rec.y[:, 0], label=lbl, **_style(k))
        if k == 0 and not np.allclose(rec.y_m[:, 0], rec.y_d[:, 0]):
            ax_alt.plot(rec.t, -rec.y_m[:, 0], ":", color="grey", lw=1.0, label=f"{lbl} reference model")
        ax_f.plot(rec.t, rec.u[:, 0], label=lbl, **_style(k))
    ax_alt.set_ylabel("altitude -z (m)")
    ax_alt.set_title(_title(records, "altitude and force input (cf. paper Fig. 2)"))
    ax_f.set_ylabel("F_z (N)")
    ax_f.set_xlabel("time (s)")
    for ax in (ax_alt, ax_f):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    if adapt:
        fig.delaxes(axes[2, 0])
        gs = axes[2, 0].get_gridspec()
        sub = gs[2, 0].subgridspec(1, 2)
        _adaptation_row([fig.add_subplot(sub[0, 0]), fig.add_subplot(sub[0, 1])], records)
    return _save(fig, path)


def plot_path(records: Mapping[str, FlightRecord], path: str | Path) -> Path:
    """Fig. 3 style: north/east positions (and altitude), the ground track and the four inputs."""
    adapt = _has_adaptation(records)
    rows = 5 if adapt else 4
    fig = plt.figure(figsize=(11, 2.8 * rows + 1))
    gs = fig.add_gridspec(rows, 4)
    ax_n, ax_e, ax_a = (fig.add_subplot(gs[i, 0:2]) for i in range(3))
    ax_xy = fig.add_subplot(gs[0:3, 2:4])
    ax_u = [fig.add_subplot(gs[3, j]) for j in range(4)]
    first = next(iter(records.values()))
    ax_n.plot(first.t, first.y_d[:, 2], "k-", lw=0.9, label="desired")
    ax_e.plot(first.t, first.y_d[:, 1], "k-", lw=0.9, label="desired")
    ax_a.plot(first.t, -first.y_d[:, 0], "k-", lw=0.9, label="desired")
    ax_xy.plot(first.y_d[:, 1], first.y_d[:, 2], "k-", lw=0.9, label="desired")
    names = first.input_names
    for k, (lbl, rec) in enumerate(records.items()):
        st = _style(k)
        ax_n.plot(rec.t, rec.x[:, 0], label=lbl, **st)
        ax_e.plot(rec.t, rec.x[:, 1], label=lbl, **st)
        ax_a.plot(rec.t, -rec.x[:, 2], label=lbl, **st)
        ax_xy.plot(rec.x[:, 1], rec.x[:, 0], label=lbl, **st)
        for j, ax in enumerate(ax_u):
            ax.plot(rec.t, rec.u[:, j], label=lbl, **st)
    ax_n.set_ylabel("north x (m)")
    ax_e.set_ylabel("east y (m)")
    ax_a.set_ylabel("altitude -z (m)")
    ax_a.set_xlabel("time (s)")
    ax_n.set_title(_title(records, "positions and inputs (cf. paper Fig. 3)"), loc="left")
    ax_xy.set_xlabel("east y (m)")
    ax_xy.set_ylabel("north x (m)")
    ax_xy.set_aspect("equal", adjustable="datalim")
    for j, ax in enumerate(ax_u):
        name = names[j] if j < len(names) else f"u{j}"
        ax.set_title(f"{name} ({INPUT_UNITS.get(name, '')})", fontsize=9)
        ax.set_xlabel("time (s)")
        _no_noise_scale(ax)
    for ax in (ax_n, ax_e, ax_a, ax_xy, *ax_u):
        ax.grid(True, alpha=0.3)
    for ax in (ax_n, ax_e, ax_a, ax_xy):
        ax.legend(fontsize=8)
    if adapt:
        _adaptation_row([fig.add_subplot(gs[4, 0:2]), fig.add_subplot(gs[4, 2:4])], records)
    return _save(fig, path)


def _no_noise_scale(ax) -> None:
    """A channel that is constant up to rounding is drawn on a readable scale, not magnified noise."""
    lo, hi = ax.get_ylim()
    if hi - lo < 1e-9 * max(1.0, abs(lo), abs(hi)) + 1e-12 or hi - lo < 1e-9:
        mid = 0.5 * (lo + hi)
        ax.set_ylim(mid - 1e-3, mid + 1e-3)


def plot_records(records: Mapping[str, FlightRecord], path: str | Path, kind: str | None = None) -> Path:
    """Draw *records* (label -> record, same scenario) into the PNG *path*; *kind* ``step`` or
    ``path`` (default: from the first record's metric spec)."""
    if not records:
        raise ValueError("plot_records: nothing to plot")
    first = next(iter(records.values()))
    kind = kind or first.meta.get("metric_spec", {}).get("kind", "path")
    return plot_step(records, path) if kind == "step" else plot_path(records, path)


def _save(fig, path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
