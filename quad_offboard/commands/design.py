"""``quad-offboard design``: the nominal design of §3-4.1 at an operating point, as a report or JSON.

Exit status: 0 when the nominal design exists and verifies (G_c = xi_m^-1), 1 when it does not (a
plant check failed: the report says which and why), 2 for bad arguments or configuration. A failed
condition (4) (no LDS factorisation for the adaptive law) is reported but does not fail the design.
"""

from __future__ import annotations

import argparse
import difflib
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from quad_offboard.design.nominal import DesignError
from quad_offboard.design.report import (
    PLANT_KINDS,
    DesignReport,
    OperatingPointSpec,
    design_report,
    format_polynomial,
    plant_at,
)
from quad_offboard.vehicle.params import load_vehicle

HELP = ("nominal MIMO design (eq. 17-27, 47-59): plant checks, interactor, K_p, LDS, K_x, K_r, "
        "closed-loop verification")

#: --operating-point keys: name -> (unit shown in help, converter to SI)
OP_KEYS = {
    "phi": "deg", "theta": "deg", "psi": "deg",
    "phid": "deg/s", "thetad": "deg/s", "psid": "deg/s",
    "p": "deg/s", "q": "deg/s", "r": "deg/s",
    "thrust": "N (|F_z|, default: trim m g / (cos phi cos theta))",
    "omega_r": "rad/s (net rotor speed of the gyroscopic term)",
}


def parse_operating_point(text: str) -> dict[str, float]:
    """'psi=90,theta=5' -> {'psi': 90.0, 'theta': 5.0}; raises ArgumentTypeError with a hint."""
    out: dict[str, float] = {}
    for item in (t.strip() for t in text.split(",")):
        if not item:
            continue
        if "=" not in item:
            raise argparse.ArgumentTypeError(f"{item!r} is not KEY=VALUE (e.g. psi=90,theta=5)")
        key, _, val = (s.strip() for s in item.partition("="))
        if key not in OP_KEYS:
            hint = difflib.get_close_matches(key, list(OP_KEYS), n=1)
            raise argparse.ArgumentTypeError(
                f"unknown operating-point key {key!r}" + (f" (did you mean {hint[0]!r}?)" if hint else "")
                + f"; known keys: {', '.join(OP_KEYS)}")
        try:
            value = float(val)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{key}={val!r}: not a number") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{key}={val}: must be finite")
        if key in out:
            raise argparse.ArgumentTypeError(f"{key} given twice")
        out[key] = value
    if {"phid", "thetad", "psid"} & out.keys() and {"p", "q", "r"} & out.keys():
        raise argparse.ArgumentTypeError("give the rates either as Euler-angle rates (phid, thetad, psid) "
                                         "or as body rates (p, q, r), not both")
    for key in ("phi", "theta"):
        if key in out and abs(out[key]) >= 90:
            raise argparse.ArgumentTypeError(f"{key}={out[key]:g}: must be within (-90, 90) deg "
                                             "(the ZYX Euler angles are singular at 90 deg)")
    if "thrust" in out and out["thrust"] <= 0:
        raise argparse.ArgumentTypeError(f"thrust={out['thrust']:g}: give the magnitude |F_z| in N, > 0")
    return out


def parse_numbers(kind: str, positive: bool = False, negative: bool = False):
    """argparse type: one number or a comma list; sign-checked."""

    def parse(text: str) -> list[float]:
        try:
            vals = [float(t) for t in text.split(",") if t.strip()]
        except ValueError:
            msg = f"{text!r}: expected a number or a comma-separated list"
            raise argparse.ArgumentTypeError(msg) from None
        if not vals or not all(math.isfinite(v) for v in vals):
            raise argparse.ArgumentTypeError(f"{text!r}: expected finite numbers")
        if negative and any(v >= 0 for v in vals):
            raise argparse.ArgumentTypeError(f"{kind} {text}: must be negative (stable model poles)")
        if positive and any(v <= 0 for v in vals):
            raise argparse.ArgumentTypeError(f"{kind} {text}: must be positive (gamma_i > 0 in eq. 18)")
        return vals

    return parse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicle", default="paper", metavar="FILE",
                        help="vehicle parameters: a bundled name or a YAML path "
                        "(default: paper)")
    parser.add_argument("--operating-point", type=parse_operating_point, default={}, metavar="KEY=VAL,...",
                        help="linearisation point; keys: "
                        + ", ".join(f"{k} [{u}]" for k, u in OP_KEYS.items()) + ". Default: hover at psi = 0")
    parser.add_argument("--plant", choices=PLANT_KINDS, default="thrust-torque",
                        help="thrust-torque: u = [F_z, M_x, M_y, M_z] (eq. 9-16); rates: u = [F_z, p, q, r] "
                        "behind an autopilot's rate loop")
    parser.add_argument("--interactor", choices=("diagonal", "triangular"), default="diagonal",
                        help="diagonal: xi(s) = diag{s^l_i} as in the paper; triangular: "
                        "xi(s) = diag{s^l_i} T with T unit lower triangular, designing on y~ = T y "
                        "(needed at tilted points)")
    parser.add_argument("--poles", type=parse_numbers("--poles", negative=True), default=[-2.0], metavar="P",
                        help="reference-model pole for every row, or one per output as --poles=-1,-2,-2,-1 "
                        "(default -2, eq. 54-55)")
    parser.add_argument("--gamma", type=parse_numbers("--gamma", positive=True), default=None, metavar="G",
                        help="free LDS gains gamma_i of eq. 18, one or one per row (default |k_pi|, §4.2)")
    parser.add_argument("--matching-pole", type=parse_numbers("--matching-pole", negative=True),
                        default=[-2.0], metavar="P",
                        help="pole of the decoupled state-tracking model A_m (eq. 21) (default -2)")
    parser.add_argument("--json", metavar="FILE", default=None,
                        help="also write the results as JSON to FILE ('-' = stdout, which suppresses the "
                        "report)")


def spec_from_args(op: dict[str, float]) -> OperatingPointSpec:
    """Operating-point keys (degrees) -> :class:`OperatingPointSpec` (radians)."""
    from quad_offboard.vehicle.dynamics import body_rates_to_euler_rates

    phi, theta, psi = (math.radians(op.get(k, 0.0)) for k in ("phi", "theta", "psi"))
    if {"p", "q", "r"} & op.keys():
        pqr = np.radians([op.get(k, 0.0) for k in ("p", "q", "r")])
        rates = tuple(float(v) for v in body_rates_to_euler_rates(phi, theta, pqr))
    else:
        rates = tuple(math.radians(op.get(k, 0.0)) for k in ("phid", "thetad", "psid"))
    return OperatingPointSpec(phi=phi, theta=theta, psi=psi, euler_rates=rates,  # type: ignore[arg-type]
                              thrust=op.get("thrust"), omega_r=op.get("omega_r", 0.0))


def run(args: argparse.Namespace) -> int:
    params = load_vehicle(args.vehicle)
    spec = spec_from_args(args.operating_point)
    poles = args.poles[0] if len(args.poles) == 1 else args.poles
    if len(args.matching_pole) != 1:
        return _usage_error("--matching-pole takes one pole")
    try:
        plant = plant_at(params, spec, args.plant)
        if not np.isscalar(poles) and len(poles) != plant.m:
            return _usage_error(f"--poles: give one pole or one per output ({plant.m}), got {len(poles)}")
        if args.gamma is not None and len(args.gamma) not in (1, plant.m):
            return _usage_error(f"--gamma: give one value or one per row ({plant.m}), got {len(args.gamma)}")
    except DesignError as exc:
        return _usage_error(str(exc))
    gamma = None if args.gamma is None else (args.gamma[0] if len(args.gamma) == 1 else args.gamma)
    rep = design_report(plant, poles, gamma, params=params, spec=spec, matching_pole=args.matching_pole[0],
                        interactor=args.interactor)
    data = rep.to_dict()
    data["vehicle"] = params.name
    if args.json == "-":
        json.dump(data, sys.stdout, indent=1)
        sys.stdout.write("\n")
        sys.stdout.flush()
    else:
        render(rep, params.name, Console(highlight=False, width=None if sys.stdout.isatty() else 120))
        if args.json:
            try:
                Path(args.json).write_text(json.dumps(data, indent=1) + "\n")
            except OSError as exc:
                return _usage_error(f"--json {args.json}: cannot write ({exc.strerror or exc})")
    return 0 if rep.passed else 1


def _usage_error(msg: str) -> int:
    print(f"quad-offboard design: error: {msg}", file=sys.stderr)
    return 2


# --- rendering -------------------------------------------------------------------------------------


def _num(v: float, digits: int = 6) -> str:
    if abs(v) < 1e-12:
        return "0"
    return f"{v:.{digits}g}"


def matrix_table(title: str, M: np.ndarray, rows: Sequence[str] | None = None,
                 cols: Sequence[str] | None = None, digits: int = 6) -> Table:
    """A rich table of matrix *M* with optional row and column labels."""
    M = np.atleast_2d(np.asarray(M, dtype=float))
    t = Table(title=title, title_justify="left", show_header=cols is not None, pad_edge=False)
    if rows is not None:
        t.add_column("", style="bold")
    for j in range(M.shape[1]):
        t.add_column(cols[j] if cols is not None else "", justify="right")
    for i in range(M.shape[0]):
        cells = [_num(v, digits) for v in M[i]]
        t.add_row(*([rows[i]] if rows is not None else []), *cells)
    return t


def _complex(z: complex) -> str:
    if abs(z.imag) < 1e-9:
        return f"{z.real:.6g}"
    return f"{z.real:.6g}{z.imag:+.6g}j"


def render(rep: DesignReport, vehicle: str, console: Console) -> None:
    """Print the design report (all tables) to *console*."""
    p = rep.plant
    spec = rep.operating_point
    console.rule(f"[bold]quad-offboard design[/bold] - vehicle {vehicle}, plant {p.kind}")
    op = (f"phi = {math.degrees(spec.phi):g} deg, theta = {math.degrees(spec.theta):g} deg, "
          f"psi = {math.degrees(spec.psi):g} deg, Euler rates = "
          f"{', '.join(f'{math.degrees(v):g}' for v in spec.euler_rates)} deg/s, "
          f"u_hat = [{', '.join(_num(v) for v in p.u_hat)}], Omega_r = {spec.omega_r:g} rad/s")
    console.print(f"Operating point (eq. 7): {op}")
    if rep.equilibrium:
        console.print("f(x_hat, u_hat) = 0: an equilibrium, eq. 8 is dx = A dx + B du.")
    elif rep.f_hat is not None:
        nz = {n: v for n, v in zip(p.state_names, rep.f_hat) if abs(v) > 1e-9}
        console.print("[yellow]f(x_hat, u_hat) != 0[/yellow]: not an equilibrium (eq. 8 keeps the drift term "
                      "f(x_hat, u_hat)); nonzero derivatives: "
                      + ", ".join(f"d{n}/dt = {v:.4g}" for n, v in nz.items()))
    if p.kind == "thrust-torque":
        console.print(matrix_table("A_t (eq. 11/15)", p.A[6:9, 3:6], ["xdd", "ydd", "zdd"],
                                   ["phi", "theta", "psi"]))
        console.print(matrix_table("A_r (eq. 12/15)", p.A[9:12, 9:12], ["phidd", "thetadd", "psidd"],
                                   ["phid", "thetad", "psid"]))
        console.print(matrix_table("B_t (eq. 13/16)", p.B[6:9, 0:1], ["xdd", "ydd", "zdd"], ["F_z"]))
        console.print(matrix_table("B_r (eq. 14/16)", p.B[9:12, 1:4], ["phidd", "thetadd", "psidd"],
                                   ["M_x", "M_y", "M_z"]))
    else:
        console.print(matrix_table("A (rate plant)", p.A, p.state_names, p.state_names, 4))
        console.print(matrix_table("B (rate plant)", p.B, p.state_names, p.input_names, 4))
    g = Table(title="G(s) = C (sI - A_p)^-1 B_p (eq. 48), common factors cancelled", title_justify="left")
    g.add_column("")
    for name in p.input_names:
        g.add_column(name, justify="right")
    for name, row in zip(rep.transfer_names or p.output_names, rep.transfer):
        g.add_row(name, *row)
    console.print(g)

    checks = Table(title="Plant assumptions (1)-(4) of §3.1", title_justify="left")
    checks.add_column("check")
    checks.add_column("result")
    checks.add_column("detail", overflow="fold")
    for c in rep.checks:
        checks.add_row(c.name, "[green]pass[/green]" if c.passed else "[red]FAIL[/red]", escape(c.detail))
    console.print(checks)

    if rep.T is not None:
        console.print(matrix_table("Lower-triangular interactor xi(s) = diag{s^l_i} T: T", rep.T,
                                   p.output_names, list(rep.transfer_names)))
        outs = escape(str(list(p.output_names)))
        console.print(f"The design below is for the outputs y~ = T y = {outs}; from r to y the loop is "
                      "T^-1 xi_m^-1(s), so feed r = diag{d_i(s)} T y_d.")
    if rep.degrees is not None:
        shape = "diag{" + ", ".join(f"s^{l}" for l in rep.degrees) + "}" + (" T" if rep.T is not None else "")
        console.print(f"Interactor xi(s) = {shape}, degrees l_i = {rep.degrees} (from the Markov parameters "
                      "c_i A^(k-1) B)")
    if rep.Kp is not None:
        console.print(matrix_table("K_p = lim xi(s) G(s) (eq. 52-53)", rep.Kp, p.output_names, p.input_names))
        console.print(f"det K_p = {np.linalg.det(rep.Kp):.10g}")
        minors = Table(title="Leading principal minors (condition 4, eq. 18)", title_justify="left")
        for col in ("i", "Delta_i", "sign", "sign(Delta_i / Delta_i-1)"):
            minors.add_column(col, justify="right")
        prev = 1.0
        for i, d in enumerate(rep.minors):
            ratio_sign = "undefined" if prev == 0 else f"{np.sign(d / prev):+.0f}"
            minors.add_row(str(i + 1), f"{d:.10g}", "+" if d > 0 else "-" if d < 0 else "0", ratio_sign)
            prev = d
        console.print(minors)
    if rep.lds is not None:
        L, D, S = rep.lds
        gam = ", ".join(_num(v) for v in rep.gamma)
        console.print(f"LDS decomposition K_p = L D S (eq. 18), gamma = [{gam}]:")
        console.print(matrix_table("L (unit lower triangular)", L))
        console.print(matrix_table("D = diag{sign(Delta_i/Delta_i-1) gamma_i}", D))
        console.print(matrix_table("S = S^T > 0", S))
        console.print(f"max |L D S - K_p| = {np.max(np.abs(L @ D @ S - rep.Kp)):.3g}; "
                      f"eigenvalues of S: {', '.join(_num(v, 4) for v in np.linalg.eigvalsh(S))}")
    d = rep.design
    if d is not None:
        console.print("Modified interactor xi_m(s) (eq. 54-56): " + "; ".join(
            f"d_{i + 1}(s) = {format_polynomial(c)}" for i, c in enumerate(d.xi_m)))
        console.print(matrix_table("K_x^T, K_x = K_p^-1 K_0 (eq. 26-27)", d.Kx.T, p.state_names,
                                   p.input_names, 6))
        console.print(matrix_table("K_r = K_p^-1 (eq. 26)", d.Kr, p.input_names, p.output_names))
        poles = ", ".join(_complex(z) for z in rep.poles)
        console.print(f"Closed-loop poles eig(A_p + B_p K_x): {poles}")
        console.print(
            f"  eig() scatters repeated poles by {rep.pole_scatter:.2g} (Jordan blocks); the characteristic "
            f"polynomial matches prod d_i(s) x zeros to {rep.char_poly_deviation:.2g} (relative, "
            "coefficients)")
        console.print(f"G_c(s) = C (sI - A_p - B_p K_x)^-1 B_p K_r vs xi_m^-1(s) (eq. 25, 59): max deviation "
                      f"{rep.gc_deviation:.3g} over s in {{0, 0.5, j, -1+2j, 3-j, 10j}}")
    for key, msg in rep.errors.items():
        console.print(f"[red]{key}: {escape(msg)}[/red]")
    m = rep.matching
    if m is not None:
        worst = [n for n, r in zip(p.state_names, m.row_residuals) if r > 1e-9 * max(1.0, m.residual)]
        console.print(
            f"State tracking (eq. 19-23) with a decoupled A_m (every coordinate a double pole at "
            f"{rep.matching_pole:g}): least-squares residual ||(I - B B^+)(A_m - A_p)||_F = {m.residual:.6g} "
            f"({100 * m.relative_residual:.1f} % of ||A_m - A_p||); rank B_p = {m.rank_B}, "
            f"rank(A_m - A_p) = {m.rank_required}, rank [B_p, A_m - A_p] = {m.rank_augmented} -> "
            + ("the matching condition can be met" if m.satisfiable else
               f"no K_x exists; rows that cannot be matched: {', '.join(worst)}"))
    if rep.mrac_ready:
        console.print("[green]nominal design verified; K_p = L D S exists for the adaptive law[/green]")
    elif rep.passed:
        console.print("[yellow]nominal design verified, but condition (4) fails: the LDS-MRAC needs the "
                      "reordering given in the leading_minors check[/yellow]")
    else:
        console.print("[red]design NOT verified (see above)[/red]")
