"""Ablation of the adaptive-law options (docs/controller.md): each documented option switched on the
paper's law or off the recommended preset, flown on the nonlinear 110 % plant in-process.

Also the figure behind the choice of gamma_i: the effective adaptation rate per channel
(eigenvalues of gain * L^-1 K_p D_theta, 1/s) for the paper's gamma_i = |k_pi| and for ours, against
the explicit-Euler stability bound 2/h at 250 Hz.

Writes ``bench/results/ablation.json``, ``bench/results/ablation.md`` (the markdown table) and
``bench/results/adaptation_rates.png``; prints the table.

    .venv/bin/python bench/ablation.py [--scenarios elevation circle ...] [--variants NAME ...]
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from quad_offboard.config import load_yaml, resolve_config
from quad_offboard.control.factory import build_controller, design_plant
from quad_offboard.control.mrac import effective_adaptation_rates
from quad_offboard.design import nominal_design
from quad_offboard.metrics import compute_metrics
from quad_offboard.scenario import load_scenario
from quad_offboard.sim.closed_loop import simulate
from quad_offboard.vehicle.params import load_vehicle

RESULTS = Path(__file__).resolve().parent / "results"
SCENARIOS = ("elevation", "elevation-persistent", "circle", "payload")
SHOWN = {
    "step": ("t90_s", "overshoot_pct", "steady_state_error_m", "disturbance_recovery_s"),
    "path": ("rms_error_last4s_m", "altitude_rms_last4s_m", "time_to_1cm_s"),
}

#: name -> (base preset, overrides, what it shows)
VARIANTS: dict[str, tuple[str, dict, str]] = {
    "recommended": ("recommended", {}, "the preset we stand behind"),
    "paper": ("paper", {}, "the law as printed"),
    "paper + ref. model at plant": (
        "paper",
        {"reference_model_init": "plant"},
        "eq. 30's dropped IC term no longer read as parameter error",
    ),
    "paper + Euler": ("paper", {"integrator": "euler"}, "explicit Euler of eq. 42-44 at 250 Hz"),
    "rec. - gamma (paper's |k_pi|)": (
        "recommended",
        {"gamma": "hfg", "psi_init": "identity-S"},
        "adaptation rates k_pi^2 instead of ~1",
    ),
    "rec. - regressor scaling": (
        "recommended",
        {"regressor_scaling": "none"},
        "scalar Gamma_theta: velocity/attitude directions adapt slowly",
    ),
    "rec. - bias": ("recommended", {"bias": False}, "no constant entry: trim residual stays"),
    "rec. - mask (full Theta)": ("recommended", {"mask": "full"}, "every entry of Theta adapts"),
    "rec. - ref. model at plant": (
        "recommended",
        {"reference_model_init": "rest"},
        "reference model at rest (as printed)",
    ),
    "rec. - projection": (
        "recommended",
        {"robust": {"theta_bound_rel": None, "bias_bound": None, "psi_min_rel": None}},
        "no parameter bounds",
    ),
    "rec. + sigma 0.05": ("recommended", {"robust": {"sigma": 0.05}}, "leakage toward Theta_0"),
    "rec. + dead-zone 1e-4": ("recommended", {"robust": {"dead_zone": 1e-4}}, "no update for |eps|/m < 1e-4"),
    "rec. - poles (all -2)": ("recommended", {"poles": -2.0}, "the paper's reference model"),
    "rec. + Euler": ("recommended", {"integrator": "euler"}, "explicit Euler with our gamma_i"),
}


def variant_config(base: str, overrides: dict) -> dict:
    """The preset *base* with *overrides* merged (nested for ``robust``)."""
    data = copy.deepcopy(load_yaml(resolve_config(base, "controllers")))
    for k, v in overrides.items():
        if isinstance(v, dict):
            data.setdefault(k, {}).update(v)
        else:
            data[k] = v
    return data


def adaptation_rates() -> dict:
    """Effective adaptation rate per channel (1/s) for paper and recommended on the 110 % plant."""
    est = load_vehicle("paper")
    kp_true = nominal_design(design_plant(est.scaled(1.1, 1.1))).Kp
    out = {"channels": ["z", "y", "x", "psi"], "euler_bound_250hz": 2.0 * 250.0}
    for preset in ("paper", "recommended"):
        c = build_controller(preset, est)
        out[preset] = effective_adaptation_rates(kp_true, c.factors, c.config.theta_gain).tolist()
    return out


def plot_rates(rates: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.arange(4)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.bar(x - 0.2, rates["paper"], 0.4, label="paper: gamma_i = |k_pi|")
    ax.bar(x + 0.2, rates["recommended"], 0.4, label="recommended: gamma_i = 1/|k_pi|, gain 10")
    ax.axhline(
        rates["euler_bound_250hz"], color="k", ls="--", lw=1, label="explicit Euler bound 2/h (250 Hz)"
    )
    ax.set_yscale("log")
    ax.set_xticks(x, rates["channels"])
    ax.set_ylabel("effective adaptation rate (1/s)")
    ax.set_title("eq. 42: rate = gain * eig(L^-1 K_p D), 110 % plant")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.4g}"
    return str(v)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS))
    ap.add_argument("--out", type=Path, default=RESULTS / "ablation.json")
    ap.add_argument("--render-only", action="store_true", help="rewrite the markdown from the existing JSON")
    args = ap.parse_args(argv)
    if args.render_only:
        data = json.loads(args.out.read_text())
        md = markdown_table(data["runs"], args.scenarios, args.variants, data["adaptation_rates"])
        args.out.with_suffix(".md").write_text(md)
        print(md)
        return 0
    est = load_vehicle("paper")
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.variants:
            base, overrides, why = VARIANTS[name]
            path = Path(tmp) / f"v{len(runs)}.yaml"
            path.write_text(yaml.safe_dump(variant_config(base, overrides)))
            for sc_name in args.scenarios:
                sc = load_scenario(sc_name)
                ctrl = build_controller(path, est, heading_rad=math.radians(sc.heading_deg))
                t0 = time.perf_counter()
                rec = simulate(sc, ctrl, estimated=est, controller_name=name)
                wall = time.perf_counter() - t0
                m = compute_metrics(rec)
                m.update(
                    variant=name,
                    base=base,
                    overrides=overrides,
                    why=why,
                    wall_s=wall,
                    t_end_s=float(rec.t[-1]) if len(rec.t) else 0.0,
                    diverged_at_s=rec.summary.get("diverged_at_s"),
                    alarm=bool(np.nanmax(rec.diagnostics["alarm"])) if "alarm" in rec.diagnostics else False,
                )
                runs.append(m)
                print(
                    f"{name:32s} {sc_name:22s} diverged={m['diverged']!s:5s} "
                    + " ".join(f"{k}={fmt(m.get(k))}" for k in SHOWN[sc.metrics]),
                    flush=True,
                )
    rates = adaptation_rates()
    RESULTS.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"runs": runs, "adaptation_rates": rates}, indent=2, default=float))
    plot_rates(rates, RESULTS / "adaptation_rates.png")
    md = markdown_table(runs, args.scenarios, args.variants, rates)
    (args.out.with_suffix(".md")).write_text(md)
    print(md)
    return 0


def _md(text: str) -> str:
    """Escape table separators inside a markdown cell."""
    return text.replace("|", "\\|")


def markdown_table(runs: list[dict], scenarios: list[str], variants: list[str], rates: dict) -> str:
    """One row per variant: the headline figure of each scenario (diverged runs say when)."""
    by = {(r["variant"], r["scenario"]): r for r in runs}
    head = {
        "elevation": (
            "t90 s / SSE mm / back <2 cm s",
            ("t90_s", "steady_state_error_m", "disturbance_recovery_s"),
        ),
        "elevation-persistent": ("back <2 cm s", ("disturbance_recovery_s",)),
        "circle": ("RMS pos / alt mm", ("rms_error_last4s_m", "altitude_rms_last4s_m")),
        "payload": ("RMS pos / alt mm", ("rms_error_last4s_m", "altitude_rms_last4s_m")),
        "heading": ("RMS pos / alt mm", ("rms_error_last4s_m", "altitude_rms_last4s_m")),
    }
    cols = [s for s in scenarios]
    lines = [
        "| variant | " + " | ".join(f"{s}: {head.get(s, ('', ()))[0]}" for s in cols) + " | what it shows |",
        "|---|" + "---|" * len(cols) + "---|",
    ]
    for v in variants:
        cells = []
        why = ""
        for s in cols:
            r = by.get((v, s))
            if r is None:
                cells.append("-")
                continue
            why = r["why"]
            if r["diverged"]:
                cells.append(f"diverged at {r['diverged_at_s']:.2f} s (finite to {r['t_end_s']:.0f} s)")
                continue
            parts = []
            for k in head.get(s, ("", ()))[1]:
                val = r.get(k)
                if val is not None and k.endswith("_m"):
                    val = 1e3 * val
                parts.append(fmt(val))
            cells.append(" / ".join(parts))
        lines.append(f"| {_md(v)} | " + " | ".join(cells) + f" | {_md(why)} |")
    lines.append("")
    lines.append(
        "Effective adaptation rate per channel (1/s; z, y, x, psi), explicit-Euler bound 2/h = "
        f"{rates['euler_bound_250hz']:.0f}/s at 250 Hz: paper "
        + ", ".join(f"{v:.3g}" for v in rates["paper"])
        + "; recommended "
        + ", ".join(f"{v:.3g}" for v in rates["recommended"])
        + "."
    )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
