"""``quad-offboard simulate SCENARIO``: fly a scenario in-process (nonlinear eq. 5 truth, RK4 at 1 kHz,
the controller at 250 Hz) and print its metrics.

Exit status: 0 when the run reaches the end, 1 when it diverged (NaN, |pos| > 100 m or tilt > 80 deg;
the metrics are still printed and written), 2 for bad arguments or configuration.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from quad_offboard.config import ConfigError
from quad_offboard.logs.controller_log import ControllerLogWriter, FlightRecord
from quad_offboard.metrics import PATH_KEYS, STEP_KEYS, compute_metrics, metric_spec
from quad_offboard.scenario import Scenario, load_scenario
from quad_offboard.sim.closed_loop import SimConfig, simulate
from quad_offboard.vehicle.dynamics import INPUT_NAMES, RATE_INPUT_NAMES
from quad_offboard.vehicle.params import VehicleParams, load_vehicle

HELP = "fly a scenario in-process on the nonlinear model and print its metrics (paper §5)"

#: The controller drawn on the same axes by --plot (the paper compares with "a fixed controller").
COMPARISON_PRESET = "fixed"

UNITS = {"_s": "s", "_m": "m", "_pct": "%"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario",
                   help="a bundled scenario (e.g. elevation, circle; a wrong name lists them) or a YAML path")
    p.add_argument("--controller", default="recommended",
                   help="controller preset: recommended, paper, fixed, pid or a YAML path "
                        "(default: recommended)")
    p.add_argument("--duration", type=float, metavar="S", help="override the scenario's duration (s)")
    p.add_argument("--json", metavar="FILE", help="write the metrics as JSON to FILE ('-' = stdout)")
    p.add_argument("--plot", metavar="FILE.png",
                   help="draw paper-style figures (with the fixed controller too)")
    p.add_argument("--no-compare", action="store_true", help="with --plot: do not fly the fixed controller")
    p.add_argument("--log", metavar="FILE", help="write the per-tick controller log (CSV) to FILE")
    p.add_argument("--rate", type=float, default=250.0, metavar="HZ", help="controller rate (default 250)")
    p.add_argument("--physics-hz", type=float, default=1000.0, metavar="HZ",
                   help="RK4 integration rate of the truth, a multiple of --rate (default 1000)")
    p.add_argument("--plant", choices=("thrust-torque", "rates"), default="thrust-torque",
                   help="controller output: thrust+torques, or thrust+body rates behind a PX4-like rate loop")
    p.add_argument("--vehicle", metavar="FILE",
                   help="estimated vehicle parameters (default: the scenario's truth.vehicle)")
    from quad_offboard.campaign import variation

    variation.add_arguments(p)


def build(preset: str, estimated: VehicleParams, scenario: Scenario, plant: str, rate_hz: float):
    """The controller of *preset* for *scenario* (designed at its heading)."""
    from quad_offboard.control.factory import build_controller

    return build_controller(preset, estimated, plant_kind=plant,
                            heading_rad=math.radians(scenario.heading_deg), rate_hz=rate_hz)


def preset_label(preset: str) -> str:
    """'recommended' for a name, the file stem for a path."""
    return Path(preset).stem if preset.endswith((".yaml", ".yml")) else preset


def fly(scenario: Scenario, preset: str, estimated: VehicleParams, plant: str, rate_hz: float,
        cfg: SimConfig, log_path: str | None = None) -> FlightRecord:
    """Build the controller of *preset* and simulate *scenario* with it (optionally logging)."""
    ctl = build(preset, estimated, scenario, plant, rate_hz)
    label = preset_label(preset)
    if not log_path:
        return simulate(scenario, ctl, estimated=estimated, config=cfg, controller_name=label)
    names = RATE_INPUT_NAMES if plant == "rates" else INPUT_NAMES
    meta = {"source": "simulate", "scenario": scenario.name, "controller": label, "plant_kind": plant,
            "rate_hz": rate_hz, "physics_hz": cfg.physics_hz, "metric_spec": metric_spec(scenario).as_dict()}
    with ControllerLogWriter(log_path, meta, names) as log:
        rec = simulate(scenario, ctl, estimated=estimated, config=cfg, log=log, controller_name=label)
        log.close(rec.summary)
    return rec


def _unit(key: str) -> str:
    for suffix, unit in UNITS.items():
        if key.endswith(suffix):
            return unit
    return ""


def metrics_table(metrics: dict[str, Any], title: str) -> Table:
    """A rich table of a metric dictionary (None shown as 'n/a': not reached or not applicable)."""
    table = Table(title=title, title_justify="left")
    table.add_column("metric")
    table.add_column("value", justify="right")
    table.add_column("unit")
    keys = [k for k in (*STEP_KEYS, *PATH_KEYS) if k in metrics]
    for k in ("scenario", "controller", "diverged", "divergence"):
        if k in metrics and metrics[k] is not None:
            table.add_row(k, str(metrics[k]).lower() if isinstance(metrics[k], bool) else str(metrics[k]), "")
    for k in keys:
        v = metrics[k]
        text = "n/a" if v is None else (f"{v * 1e3:.3f}" if _unit(k) == "m" else f"{v:.3f}")
        table.add_row(k, text, "mm" if _unit(k) == "m" else _unit(k))
    for k, v in metrics.items():
        if k not in keys and k not in ("scenario", "controller", "diverged", "divergence") and v is not None:
            table.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v), "")
    return table


def write_json(metrics: dict[str, Any], dest: str) -> None:
    """Write *metrics* to *dest* ('-' = stdout)."""
    text = json.dumps(metrics, indent=2, allow_nan=False, default=float)
    if dest == "-":
        sys.stdout.write(text + "\n")
    else:
        Path(dest).parent.mkdir(parents=True, exist_ok=True)
        Path(dest).write_text(text + "\n")


def run(args: argparse.Namespace) -> int:
    if args.duration is not None and args.duration <= 0:
        raise ConfigError(f"--duration must be positive, got {args.duration}")
    if args.rate <= 0 or args.physics_hz <= 0:
        raise ConfigError("--rate and --physics-hz must be positive")
    ratio = args.physics_hz / args.rate
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ConfigError(f"--physics-hz ({args.physics_hz:g}) must be an integer multiple "
                          f"of --rate ({args.rate:g})")
    scenario = load_scenario(args.scenario)
    from quad_offboard.campaign.variation import from_args

    scenario = from_args(args).apply(scenario)  # no option given: the scenario itself
    estimated = load_vehicle(args.vehicle or scenario.truth.vehicle)
    cfg = SimConfig(physics_hz=args.physics_hz, duration_s=args.duration)
    console = Console(stderr=args.json == "-")
    from quad_offboard.control.speed import plain_path_warning

    warning = plain_path_warning()
    if warning:
        print(f"quad-offboard simulate: warning: {warning}", file=sys.stderr, flush=True)

    rec = fly(scenario, args.controller, estimated, args.plant, args.rate, cfg, args.log)
    metrics = compute_metrics(rec)
    console.print(metrics_table(metrics, f"simulate {scenario.name} - {preset_label(args.controller)} "
                                         f"({args.plant}, {args.rate:g} Hz)"))
    if args.json:
        write_json(metrics, args.json)
    if args.log:
        console.print(f"controller log: {args.log} ({len(rec)} rows)")
    if args.plot:
        from quad_offboard.plotting import plot_records

        records = {preset_label(args.controller): rec}
        if not args.no_compare and preset_label(args.controller) != COMPARISON_PRESET:
            records[COMPARISON_PRESET] = fly(scenario, COMPARISON_PRESET, estimated, args.plant, args.rate,
                                             cfg)
        console.print(f"plot: {plot_records(records, args.plot, scenario.metrics)}")
    if metrics["diverged"]:
        at = rec.summary.get("diverged_at_s")
        at = rec.summary.get("t_end_s", 0.0) if at is None else at
        console.print(f"[red]run diverged at t = {at:.3f} s: {rec.summary.get('divergence')} "
                      f"(flown on to t = {rec.summary.get('t_end_s', 0.0):.3f} s)[/red]")
        return 1
    return 0
