"""``campaign-report``: what a campaign's table says, as robustness maps (PNG), a markdown summary and
the worst runs with the ``simulate`` command that replays each.

A map puts two axes of the campaign on x and y (grid axes at their values, random axes in equal bins
over the drawn range) and shows, per preset side by side, the success rate of the runs in each cell
(top row) and their median RMS horizontal error over the last 4 s (bottom row, log colour scale up to 10 m,
diverged runs counted as infinite: black where most of a cell's runs diverged). Pure functions build the
numbers (:func:`cell_grid`, :func:`summary_rows`, :func:`worst_runs`); only :func:`write_report` does I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from quad_offboard.campaign.run import load_copy, read_results
from quad_offboard.campaign.spec import CampaignSpec, MapSpec

RMS_VMIN_M = 1e-4
#: top of the RMS colour scale: larger finite errors take its top colour, a diverged cell the 'over' black
RMS_VMAX_M = 10.0


@dataclass(frozen=True)
class Cells:
    """A map's cells: edges on x and y, and per cell (ny, nx) the run count, success rate and median RMS."""

    x_edges: np.ndarray
    y_edges: np.ndarray
    count: np.ndarray
    success: np.ndarray
    rms_median: np.ndarray


def _edges(values: np.ndarray, grid: bool, bins: int) -> np.ndarray:
    """Cell edges: midpoints between the grid values, or *bins* equal bins over the drawn range."""
    if grid:
        u = np.unique(values)
        if u.size == 1:
            return np.array([u[0] - 0.5, u[0] + 0.5])
        mid = 0.5 * (u[1:] + u[:-1])
        return np.concatenate([[u[0] - (mid[0] - u[0])], mid, [u[-1] + (u[-1] - mid[-1])]])
    lo, hi = float(np.min(values)), float(np.max(values))
    if hi <= lo:
        hi = lo + 1.0
    return np.linspace(lo, hi, bins + 1)


def cell_grid(x: np.ndarray, y: np.ndarray, success: np.ndarray, rms: np.ndarray, x_grid: bool, y_grid: bool,
              bins: int = 10, edges: tuple[np.ndarray, np.ndarray] | None = None) -> Cells:
    """The cells of one map for one preset (*rms* is inf for a diverged run, NaN never); *edges* (x, y)
    given, else from the values."""
    xe, ye = edges if edges is not None else (_edges(x, x_grid, bins), _edges(y, y_grid, bins))
    ix = np.clip(np.searchsorted(xe, x, side="right") - 1, 0, xe.size - 2)
    iy = np.clip(np.searchsorted(ye, y, side="right") - 1, 0, ye.size - 2)
    shape = (ye.size - 1, xe.size - 1)
    count = np.zeros(shape, dtype=int)
    ok = np.zeros(shape)
    med = np.full(shape, np.nan)
    np.add.at(count, (iy, ix), 1)
    np.add.at(ok, (iy, ix), success.astype(float))
    order = np.lexsort((ix, iy))
    keys = iy[order] * shape[1] + ix[order]
    starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
    for a, b in zip(starts, np.r_[starts[1:], keys.size]):
        k = keys[a]
        med[k // shape[1], k % shape[1]] = np.median(rms[order[a:b]])
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(count > 0, ok / np.maximum(count, 1), np.nan)
    return Cells(xe, ye, count, rate, med)


def _columns(table) -> dict[str, np.ndarray]:
    out = {}
    for name in table.column_names:
        col = table.column(name).to_pylist()
        out[name] = np.asarray(col, dtype=object)
    return out


def _rms_or_inf(cols: dict[str, np.ndarray]) -> np.ndarray:
    """RMS per run, inf for a diverged run or one without an RMS."""
    rms = np.array([math.inf if (d or r is None) else float(r)
                    for r, d in zip(cols["rms_error_last4s_m"], cols["diverged"])])
    return rms


def judge(spec: CampaignSpec, cols: dict[str, np.ndarray]) -> np.ndarray:
    """Success of every run by the campaign file's thresholds (as they are now)."""
    return np.array([spec.success.judge(bool(d), r, a) for d, r, a in
                     zip(cols["diverged"], cols["rms_error_last4s_m"], cols["altitude_rms_last4s_m"])], dtype=object)


def summary_rows(cols: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """Per scenario and preset: runs, success and divergence rates, RMS percentiles (of the runs that
    did not diverge)."""
    rows = []
    rms = _rms_or_inf(cols)
    for sc in dict.fromkeys(cols["scenario"]):
        for p in dict.fromkeys(cols["preset"]):
            sel = (cols["scenario"] == sc) & (cols["preset"] == p)
            n = int(sel.sum())
            if not n:
                continue
            finite = rms[sel][np.isfinite(rms[sel])]
            rows.append({"scenario": sc, "preset": p, "runs": n,
                         "success_pct": 100.0 * float(np.mean(cols["success"][sel].astype(bool))),
                         "diverged_pct": 100.0 * float(np.mean(cols["diverged"][sel].astype(bool))),
                         "rms_median_mm": float(np.median(finite)) * 1e3 if finite.size else None,
                         "rms_p95_mm": float(np.percentile(finite, 95)) * 1e3 if finite.size else None,
                         "rms_max_mm": float(np.max(finite)) * 1e3 if finite.size else None})
    return rows


def worst_runs(cols: dict[str, np.ndarray], per_preset: int = 3) -> list[dict[str, Any]]:
    """The worst runs of each preset: diverged ones first (earliest divergence first), then the largest
    RMS error."""
    rms = _rms_or_inf(cols)
    t_div = np.array([math.inf if t is None else float(t) for t in cols["diverged_at_s"]]) \
        if "diverged_at_s" in cols else np.full(rms.size, math.inf)
    out = []
    for p in dict.fromkeys(cols["preset"]):
        idx = np.flatnonzero(cols["preset"] == p)
        # sort: diverged (inf RMS) by time of divergence, then by RMS descending
        key = sorted(idx, key=lambda i: (0, t_div[i]) if not np.isfinite(rms[i]) else (1, -rms[i]))
        for i in key[:per_preset]:
            out.append({k: cols[k][i] for k in cols})
    return out


def _fmt_mm(v) -> str:
    return "—" if v is None else f"{v:.3g}"


def summary_markdown(spec: CampaignSpec, cols: dict[str, np.ndarray], figures: list[str], per_preset: int) -> str:
    """The summary page: the table per scenario and preset, the maps, the worst runs and their replays."""
    lines = [f"# Campaign `{spec.name}`", ""]
    if spec.description:
        lines += [spec.description, ""]
    lines += [f"{len(cols['run_id'])} runs of {spec.n_runs}; success = {spec.success.describe()}. RMS figures "
              "over the runs that did not diverge.", "",
              "| scenario | preset | runs | success | diverged | RMS median (mm) | RMS p95 (mm) | RMS max (mm) |",
              "|---|---|---|---|---|---|---|---|"]
    for r in summary_rows(cols):
        lines.append(f"| {r['scenario']} | {r['preset']} | {r['runs']} | {r['success_pct']:.1f} % | "
                     f"{r['diverged_pct']:.1f} % | {_fmt_mm(r['rms_median_mm'])} | {_fmt_mm(r['rms_p95_mm'])} | "
                     f"{_fmt_mm(r['rms_max_mm'])} |")
    lines.append("")
    for f in figures:
        lines += [f"![{Path(f).stem}]({f})", ""]
    lines += [f"## Worst runs ({per_preset} per preset) and their replay", ""]
    axes = list(spec.axes)
    for w in worst_runs(cols, per_preset):
        what = (f"diverged at {w['diverged_at_s']:.2f} s ({w['divergence']})" if w["diverged"]
                else f"RMS {float(w['rms_error_last4s_m']) * 1e3:.3g} mm" if w["rms_error_last4s_m"] is not None
                else "no RMS")
        vals = ", ".join(f"{a} = {float(w[a]):.4g}" for a in axes)
        lines += [f"* run {w['run_id']}, {w['preset']} on {w['scenario']}: {what}; {vals}", "",
                  f"  ```\n  {w['replay']}\n  ```", ""]
    return "\n".join(lines)


def draw_map(spec: CampaignSpec, cols: dict[str, np.ndarray], scenario: str, m: MapSpec, path: Path) -> Path:
    """One robustness map (success rate and median RMS per preset, side by side) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    presets = list(dict.fromkeys(cols["preset"]))
    fig, axs = plt.subplots(2, len(presets), figsize=(3.2 * len(presets) + 1.2, 6.2), squeeze=False,
                            constrained_layout=True)
    rms_all = _rms_or_inf(cols)
    cmap_rms = matplotlib.colormaps["viridis"].copy()
    cmap_rms.set_over("black")
    cmap_rms.set_bad("lightgrey")
    cmap_ok = matplotlib.colormaps["RdYlGn"].copy()
    cmap_ok.set_bad("lightgrey")
    im_ok = im_rms = None
    here = cols["scenario"] == scenario  # the same cells for every preset
    edges = (_edges(cols[m.x][here].astype(float), not spec.axes[m.x].random, m.bins),
             _edges(cols[m.y][here].astype(float), not spec.axes[m.y].random, m.bins))
    for j, p in enumerate(presets):
        sel = (cols["scenario"] == scenario) & (cols["preset"] == p)
        if not sel.any():
            continue
        c = cell_grid(cols[m.x][sel].astype(float), cols[m.y][sel].astype(float), cols["success"][sel].astype(bool),
                      rms_all[sel], not spec.axes[m.x].random, not spec.axes[m.y].random, m.bins, edges)
        rms = np.where(np.isinf(c.rms_median), RMS_VMAX_M * 10, np.clip(c.rms_median, RMS_VMIN_M, RMS_VMAX_M))
        im_ok = axs[0, j].pcolormesh(c.x_edges, c.y_edges, c.success, cmap=cmap_ok, vmin=0, vmax=1)
        im_rms = axs[1, j].pcolormesh(c.x_edges, c.y_edges, rms, cmap=cmap_rms,
                                      norm=LogNorm(vmin=RMS_VMIN_M, vmax=RMS_VMAX_M))
        rate = 100.0 * float(np.mean(cols["success"][sel].astype(bool)))
        axs[0, j].set_title(f"{p}: {rate:.0f} % success", fontsize=10)
        axs[1, j].set_title(f"{p}: median RMS", fontsize=10)
        for i in range(2):
            axs[i, j].set_xlabel(m.x)
            if j == 0:
                axs[i, j].set_ylabel(m.y)
    if im_ok is not None:
        fig.colorbar(im_ok, ax=axs[0, :], label="success rate", shrink=0.9)
        cb = fig.colorbar(im_rms, ax=axs[1, :], label=f"RMS last 4 s (m, top >= {RMS_VMAX_M:g}); black: diverged",
                          extend="max", shrink=0.9)
        cb.ax.axhline(spec.success.rms_error_max_m, color="red", lw=1.5)
    fig.suptitle(f"{spec.name}: {scenario}; success = {spec.success.describe()}", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def default_maps(spec: CampaignSpec) -> tuple[MapSpec, ...]:
    """The maps a campaign names, else its first two axes."""
    if spec.maps:
        return spec.maps
    axes = list(spec.axes)
    return (MapSpec(axes[0], axes[1]),) if len(axes) >= 2 else ()


def write_report(directory: str | Path, out: str | Path | None = None, per_preset: int = 3,
                 link_prefix: str | None = None) -> tuple[Path, list[Path]]:
    """Write the maps and ``<name>.md`` of the campaign in *directory* into *out* (default
    ``DIRECTORY/report``); returns (markdown path, figure paths). *link_prefix* is put before the figure
    file names in the markdown (default: none, the figures sit beside it)."""
    directory = Path(directory)
    spec = load_copy(directory)
    out = Path(out) if out is not None else directory / "report"
    cols = _columns(read_results(directory))
    cols["success"] = judge(spec, cols)
    figures = []
    for sc in dict.fromkeys(cols["scenario"]):
        for m in default_maps(spec):
            figures.append(draw_map(spec, cols, sc, m, out / f"{spec.name}-{sc}-{m.x}-{m.y}.png"))
    links = [f"{link_prefix or ''}{f.name}" for f in figures]
    md = out / f"{spec.name}.md"
    md.write_text(summary_markdown(spec, cols, links, per_preset))
    return md, figures
