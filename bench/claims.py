"""The claims of the paper's §4-5 against measured figures.

Runs every bundled scenario with the ``paper``, ``recommended``, ``fixed`` and ``pid`` presets on the
nonlinear 110 % plant (in-process, 1 kHz RK4 truth, 250 Hz controller), recomputes the design numbers of
eq. 47-59 from the vehicle model, and writes ``docs/claims.md`` (the table, each claim marked reproduced
or not with one sentence of why), ``bench/results/claims.json`` (every figure) and the figures
``bench/results/claims_elevation.png`` / ``claims_circle.png`` (like the paper's Fig. 2 and 3).

    .venv/bin/python bench/claims.py [--scenarios NAME ...] [--plant thrust-torque|rates]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
from claims_table import PRESETS, claims_table  # noqa: E402

from quad_offboard.config import config_names
from quad_offboard.control.factory import build_controller, design_plant
from quad_offboard.design import nominal_design
from quad_offboard.design.closed_loop import closed_loop_poles, gc_deviation
from quad_offboard.metrics import compute_metrics
from quad_offboard.scenario import load_scenario
from quad_offboard.sim.closed_loop import simulate
from quad_offboard.vehicle.params import load_vehicle

ROOT = Path(__file__).resolve().parent.parent


def design_figures() -> dict:
    """Eq. 47-59 recomputed from the estimated parameters (§4.1)."""
    est = load_vehicle("paper")
    plant = design_plant(est)
    nd = nominal_design(plant)
    A, B = plant.A, plant.B
    s_test = [0.7 + 1.3j, -0.4 + 2.0j, 3.0]
    g_err = 0.0
    for s in s_test:
        expect = np.diag([1.667 * s**2, 490.0, -490.0, 20.0 * s**2]) / s**4
        g_err = max(g_err, float(np.max(np.abs(plant.transfer_matrix(s) - expect)) / np.max(np.abs(expect))))
    poles = closed_loop_poles(nd)
    return {
        "A_t": A[6:9, 3:6].tolist(),
        "A_r": A[9:12, 9:12].tolist(),
        "B_t": B[6:9, 0].tolist(),
        "B_r": np.diag(B[9:12, 1:4]).tolist(),
        "G_rel_error_vs_eq48": g_err,
        "open_loop_poles_max_abs": float(np.max(np.abs(np.linalg.eigvals(A)))),
        "interactor_degrees": list(nd.degrees),
        "Kp_diag": np.diag(nd.Kp).tolist(),
        "Kp_offdiag_max": float(np.max(np.abs(nd.Kp - np.diag(np.diag(nd.Kp))))),
        "Kp_det": float(np.linalg.det(nd.Kp)),
        "xi_m": [d.tolist() for d in nd.xi_m],
        "closed_loop_poles_max_dev_from_-2": float(np.max(np.abs(poles + 2.0))),
        "Gc_max_dev": float(gc_deviation(nd)),
    }


TRACES: dict[tuple[str, str], dict] = {}
PLOTTED = ("elevation", "circle")


def run_all(scenarios: list[str], plant_kind: str) -> list[dict]:
    runs = []
    for sc_name in scenarios:
        sc = load_scenario(sc_name)
        est = load_vehicle(sc.truth.vehicle)
        for preset in PRESETS:
            ctrl = build_controller(
                preset, est, plant_kind=plant_kind, heading_rad=math.radians(sc.heading_deg)
            )
            t0 = time.perf_counter()
            rec = simulate(sc, ctrl, estimated=est, controller_name=preset)
            m = compute_metrics(rec)
            m["wall_s"] = time.perf_counter() - t0
            m["t_end_s"] = float(rec.t[-1]) if len(rec.t) else 0.0
            m["diverged_at_s"] = rec.summary.get("diverged_at_s")
            m["nan"] = bool(not np.all(np.isfinite(rec.u)))
            runs.append(m)
            if sc_name in PLOTTED:
                TRACES[(sc_name, preset)] = {"t": rec.t, "y": rec.y, "y_d": rec.y_d, "u": rec.u,
                                              "diverged": bool(m["diverged"]),
                                              "diverged_at_s": m["diverged_at_s"]}
            print(
                f"{sc_name:22s} {preset:12s} diverged={m['diverged']!s:5s} wall={m['wall_s']:.1f}s",
                flush=True,
            )
    return runs


def _label(preset: str, tr: dict) -> str:
    return f"{preset} (diverged at {tr['diverged_at_s']:.2f} s)" if tr.get("diverged") else preset


def plot_traces(out_dir: Path, suffix: str = "") -> list[Path]:
    """Figures like the paper's Fig. 2 (altitude and F_z) and Fig. 3 (north/east), every preset on the
    same axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    if any(k[0] == "elevation" for k in TRACES):
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
        for (sc, preset), tr in TRACES.items():
            if sc != "elevation":
                continue
            a1.plot(tr["t"], -tr["y"][:, 0], label=_label(preset, tr))
            a2.plot(tr["t"], tr["u"][:, 0], label=preset)
        tr = max((v for k, v in TRACES.items() if k[0] == "elevation"), key=lambda v: len(v["t"]))
        a1.plot(tr["t"], -tr["y_d"][:, 0], "k--", lw=1, label="desired")
        a1.set_ylabel("altitude -z (m)")
        a2.set_ylabel("F_z (N)")
        a2.set_xlabel("t (s)")
        a1.legend(fontsize=7)
        a1.set_title("elevation (110 % plant): 1 m climb at 1 s, 2 N pulse at 6 s")
        fig.tight_layout()
        paths.append(out_dir / f"claims_elevation{suffix}.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    if any(k[0] == "circle" for k in TRACES):
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
        for (sc, preset), tr in TRACES.items():
            if sc != "circle":
                continue
            err = np.linalg.norm(tr["y"][:, 1:3] - tr["y_d"][:, 1:3], axis=1)
            a1.plot(tr["t"], tr["y"][:, 2], label=_label(preset, tr))
            a2.semilogy(tr["t"], np.maximum(err, 1e-6), label=preset)
        tr = max((v for k, v in TRACES.items() if k[0] == "circle"), key=lambda v: len(v["t"]))
        a1.plot(tr["t"], tr["y_d"][:, 2], "k--", lw=1, label="desired")
        a1.set_ylabel("north x (m)")
        a1.set_ylim(-1.0, 1.0)
        a2.set_ylabel("position error (m)")
        a2.set_xlabel("t (s)")
        a1.legend(fontsize=7)
        a1.set_title("circle (110 % plant): 0.5 m radius, 4 s per lap")
        fig.tight_layout()
        paths.append(out_dir / f"claims_circle{suffix}.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--scenarios", nargs="+", default=config_names("scenarios")
    )
    ap.add_argument("--plant", default="thrust-torque", choices=("thrust-torque", "rates"))
    ap.add_argument("--md", type=Path, default=None,
                    help="markdown out (default docs/claims.md; rates: results/claims_rates.md)")
    ap.add_argument("--json", type=Path, default=None,
                    help="JSON out (default bench/results/claims.json; rates: claims_rates.json)")
    ap.add_argument("--render-only", action="store_true",
                    help="rewrite the markdown from the existing JSON (no simulation, no figures)")
    args = ap.parse_args(argv)
    suffix = "" if args.plant == "thrust-torque" else "_rates"
    if args.md is None:
        args.md = ROOT / "bench" / "results" / "claims_rates.md" if suffix else ROOT / "docs" / "claims.md"
    if args.json is None:
        args.json = ROOT / "bench" / "results" / f"claims{suffix}.json"
    if args.render_only:
        data = json.loads(args.json.read_text())
        args.md.write_text(claims_table(data["design"], data["runs"])[1])
        return 0
    design = design_figures()
    runs = run_all(args.scenarios, args.plant)
    rows, md = claims_table(design, runs)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(
        json.dumps(
            {"plant_kind": args.plant, "design": design, "claims": rows, "runs": runs},
            indent=2,
            default=float,
        )
    )
    args.md.write_text(md)
    plot_traces(args.json.parent, suffix)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
