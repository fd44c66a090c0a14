"""The table of bench/claims.py: each claim of the paper's §4-5 with the measured figure, marked reproduced
or not with one sentence of why (docs/claims.md)."""

from __future__ import annotations

import numpy as np

from quad_offboard.scenario import load_scenario

PRESETS = ("paper", "recommended", "fixed", "pid")


def reference_model_rise_time(pole: float) -> float:
    """10-90 % rise time of the unit step response of 1/(s - pole)^2 (the altitude reference model)."""
    import scipy.signal

    t = np.arange(0.0, 10.0, 1e-4)
    _, y = scipy.signal.step(([pole**2], np.poly([pole, pole])), T=t)
    return float(t[np.argmax(y >= 0.9)] - t[np.argmax(y >= 0.1)])


def reference_model_time_to(level_m: float, scenario: str = "circle", pole: float = -2.0) -> float:
    """When the free response of the x/y reference model (s - pole)^4, started at rest at the scenario's
    initial position error, falls below *level_m* for good (what ANY controller tracking y_m needs)."""
    import scipy.linalg

    from quad_offboard.control.filters import companion_realisation, monic_power

    sc = load_scenario(scenario)
    e0 = float(np.linalg.norm(sc.initial_state.as_state()[:2] - sc.trajectory().position(0.0)[:2]))
    A, _ = companion_realisation(monic_power(pole, 4))
    t = np.arange(0.0, 20.0, 0.004)
    w0 = np.array([e0, 0.0, 0.0, 0.0])
    err = np.array([abs((scipy.linalg.expm(A * tk) @ w0)[0]) for tk in t])
    above = np.nonzero(err >= level_m)[0]
    return float(t[above[-1] + 1]) if above.size else 0.0




def _get(runs, scenario, preset, key):
    for r in runs:
        if r["scenario"] == scenario and r["controller"] == preset:
            if r["diverged"]:
                return f"diverged at {r['diverged_at_s']:.2f} s"
            return r.get(key)
    return None


def _fmt(v, unit="", scale=1.0):
    if v is None:
        return "never"
    if isinstance(v, str):
        return v
    return f"{v * scale:.3g}{unit}"


def claims_table(design: dict, runs: list[dict]) -> tuple[list[dict], str]:
    """Rows: claim, paper's figure, measured (paper / recommended / fixed / pid), verdict, why."""
    rows = []

    def add(claim, paper_says, measured, ok, why):
        rows.append({"claim": claim, "paper": paper_says, "measured": measured, "reproduced": ok, "why": why})

    at_ok = np.allclose(design["A_t"], [[0, -9.8, 0], [9.8, 0, 0], [0, 0, 0]]) and np.allclose(
        design["A_r"], 0
    )
    bt_ok = np.allclose(design["B_t"], [0, 0, 1 / 0.6]) and np.allclose(design["B_r"], [50, 50, 20])
    add(
        "eq. 47: A_t, A_r, B_t, B_r",
        "A_t = [[0,-9.8,0],[9.8,0,0],0], A_r = 0, B_t = [0,0,1.667], B_r = diag(50,50,20)",
        f"A_t = {np.round(design['A_t'], 3).tolist()}, B_t = {np.round(design['B_t'], 3).tolist()}, "
        f"B_r = {np.round(design['B_r'], 3).tolist()}",
        at_ok and bt_ok,
        "The analytic linearisation at hover with the §4.1 parameters gives exactly these matrices.",
    )
    add(
        "eq. 48: G(s) = diag{1.667 s^2, 490, -490, 20 s^2}/s^4",
        "as printed",
        f"max relative error at 3 test points {design['G_rel_error_vs_eq48']:.1e}",
        design["G_rel_error_vs_eq48"] < 1e-3,
        "C (sI - A_p)^-1 B_p evaluated directly; the residual is the rounding of 1.667 = 1/0.6.",
    )
    add(
        "eq. 49-51: no zeros, 12 poles at the origin",
        "p_z = 1, p_p = s^12",
        f"max |eig(A_p)| = {design['open_loop_poles_max_abs']:.1e}",
        design["open_loop_poles_max_abs"] < 1e-9,
        "A_p is nilpotent at hover (all eigenvalues 0); the plant checks find no transmission zeros.",
    )
    kp_ok = (
        design["interactor_degrees"] == [2, 4, 4, 2]
        and np.allclose(design["Kp_diag"], [1 / 0.6, 490, -490, 20])
        and design["Kp_offdiag_max"] < 1e-9
    )
    add(
        "eq. 52-53: xi = diag{s^2, s^4, s^4, s^2}, K_p = diag{1.667, 490, -490, 20}, |K_p| = 8003333",
        "as printed",
        f"degrees {design['interactor_degrees']}, K_p diag {np.round(design['Kp_diag'], 3).tolist()}, "
        f"det {design['Kp_det']:.1f}",
        kp_ok and abs(abs(design["Kp_det"]) - 8003333.3) < 1.0,
        "Reproduced; the determinant is negative (-8,003,333.3): the paper prints its magnitude.",
    )
    add(
        "eq. 54-56: d_i(s) = (s+2)^2, (s+2)^4",
        "s^4 + 8s^3 + 24s^2 + 32s + 16, s^2 + 4s + 4",
        f"{design['xi_m'][1]}, {design['xi_m'][0]}",
        np.allclose(design["xi_m"][1], [1, 8, 24, 32, 16]),
        "The modified interactor with all poles at -2.",
    )
    add(
        "eq. 57-59: G_c = diag{1/(s+2)^2, 1/(s+2)^4, 1/(s+2)^4, 1/(s+2)^2}, all poles at -2",
        "as printed",
        f"max |G_c - xi_m^-1| = {design['Gc_max_dev']:.1e}; "
        f"max |pole + 2| = {design['closed_loop_poles_max_dev_from_-2']:.1e}",
        design["Gc_max_dev"] < 1e-9,
        "Exact in transfer terms; the 12 poles form a repeated root at -2, so numerically they scatter by "
        "~eps^(1/4) around it.",
    )

    def per_preset(scenario, key, unit="", scale=1.0):
        return ", ".join(f"{p}: {_fmt(_get(runs, scenario, p, key), unit, scale)}" for p in PRESETS)

    ov = _get(runs, "elevation", "paper", "overshoot_pct")
    sse = _get(runs, "elevation", "paper", "steady_state_error_m")
    short = f"{1e2 * sse:.0f} cm" if isinstance(sse, float) else "far"
    add(
        "§5 elevation: no overshoot",
        "0 %",
        per_preset("elevation", "overshoot_pct", " %"),
        isinstance(ov, float) and ov < 1.0,
        ("The printed law does not overshoot, but only because it never reaches the step: "
         "with gamma_z = |k_pz| "
         f"it adapts at ~2.5/s on a trim error it cannot see at zero reference and stays {short} short.")
        if _get(runs, "elevation", "paper", "t90_s") is None else
        (f"No preset overshoots; the printed law reaches 90 % of the step and keeps a {short} "
         "steady-state error (no bias entry for the trim residual of the 110 % mass)."),
    )
    rt = _get(runs, "elevation", "paper", "rise_time_s")
    rm_rise = reference_model_rise_time(-2.0)
    add(
        "§5 elevation: rise time about 2.5 s",
        "~2.5 s",
        per_preset("elevation", "rise_time_s", " s"),
        isinstance(rt, float) and abs(rt - 2.5) < 0.5,
        ("The paper preset never reaches 90 % of the step (110 % mass, no bias)" if rt is None else
         f"The paper preset rises in {rt:.2f} s only because its 110 % mass sags the response")
        + "; the reference model (s+2)^2 "
        f"itself rises 10-90 % in {rm_rise:.2f} s, so 'about 2.5 s' is not what poles at -2 give either "
        f"(recommended uses -3 for altitude: {reference_model_rise_time(-3.0):.2f} s).",
    )
    dr = _get(runs, "elevation", "paper", "disturbance_recovery_s")
    add(
        "§5 elevation: 2 N disturbance rejected within 2.0 s",
        "<= 2.0 s",
        per_preset("elevation", "disturbance_recovery_s", " s"),
        isinstance(dr, float) and dr <= 2.0,
        "Back within 2 cm of the reference after the pulse: "
        + ("the paper preset is never within 2 cm to begin with" if dr is None else
           f"the paper preset takes {dr:.2f} s")
        + "; recommended is back in "
        + _fmt(_get(runs, "elevation", "recommended", "disturbance_recovery_s"), " s") + ".",
    )
    ce = _get(runs, "circle", "paper", "time_to_1cm_s")
    t_ref = reference_model_time_to(0.01)
    add(
        "§5 circle: tracking error eliminated within 3.0 s",
        "<= 3.0 s",
        per_preset("circle", "time_to_1cm_s", " s"),
        isinstance(ce, float) and ce <= 3.0,
        "Measured as the time after which the position error stays below 1 cm: the printed law (reference "
        "model at rest, gamma_x = 490) "
        + (f"flips the vehicle (tilt > 80 deg at {ce[len('diverged at '):]}, flown on to the end without NaN)"
           if isinstance(ce, str) else f"stays above 1 cm ({_fmt(ce, ' s')})")
        + "; no preset can meet 3.0 s against y_d, since the "
        f"(s+2)^4 reference model alone, started at the initial error, needs {t_ref:.2f} s "
        "to come within 1 cm.",
    )
    rms_rec = _get(runs, "circle", "recommended", "rms_error_last4s_m")
    rms_fix = _get(runs, "circle", "fixed", "rms_error_last4s_m")
    add(
        "§5 circle: a fixed controller keeps a sinusoidal error, the adaptive one decays to zero",
        "qualitative",
        per_preset("circle", "rms_error_last4s_m", " mm", 1e3) + " (RMS, last 4 s)",
        isinstance(rms_rec, float) and isinstance(rms_fix, float) and rms_rec < 0.2 * rms_fix,
        "Reproduced with the recommended preset (sub-millimetre against the fixed controller's ~1 cm); the "
        "printed law does not get there.",
    )
    pay = _get(runs, "payload", "recommended", "rms_error_last4s_m")
    add(
        "§1 contribution (3): adapts to many operating points (payload +30 % at 10 s; heading 90 deg)",
        "qualitative",
        "payload "
        + per_preset("payload", "rms_error_last4s_m", " mm", 1e3)
        + "; heading "
        + per_preset("heading", "rms_error_last4s_m", " mm", 1e3),
        isinstance(pay, float) and pay < 5e-3,
        "The recommended preset re-adapts the thrust bias and gains after the mass step and flies the "
        "heading-90 deg design (inputs reordered for the LDS of eq. 18) as well as heading 0.",
    )

    lines = [
        "# Claims of the paper against measured figures",
        "",
        "Generated by `.venv/bin/python bench/claims.py` (every scenario x paper, recommended, fixed, pid on "
        "the nonlinear 110 % plant, in-process; figures in `bench/results/claims.json`). "
        "Do not edit by hand.",
        "",
        "| claim | paper | measured | reproduced | why |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        cells = [r["claim"], r["paper"], r["measured"], "yes" if r["reproduced"] else "no", r["why"]]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    lines += [
        "",
        "## Every run",
        "",
        "| scenario | controller | diverged | t90 s | overshoot % | SSE mm | "
        "back <2 cm s | error at 3 s mm | time to 1 cm s | RMS last 4 s mm | alt RMS mm |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:

        def f(k, scale=1.0, r=r):
            v = r.get(k)
            return "-" if v is None else f"{v * scale:.3g}"

        div = (f"at {r['diverged_at_s']:.2f} s (flown to {r['t_end_s']:.0f} s, "
               f"{'NaN' if r['nan'] else 'finite'})" if r["diverged"] else "no")
        lines.append(
            f"| {r['scenario']} | {r['controller']} | {div} | {f('t90_s')} | {f('overshoot_pct')} | "
            f"{f('steady_state_error_m', 1e3)} | {f('disturbance_recovery_s')} | {f('error_at_3s_m', 1e3)} | "
            f"{f('time_to_1cm_s')} | {f('rms_error_last4s_m', 1e3)} | {f('altitude_rms_last4s_m', 1e3)} |"
        )
    return rows, "\n".join(lines) + "\n"
