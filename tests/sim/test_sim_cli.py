"""`quad-offboard simulate`, `plot` and `report` end to end (in-process CLI, one real subprocess)."""

import json
import subprocess
import sys

import pytest

from quad_offboard.cli import main
from quad_offboard.logs import read_controller_log

PNG = b"\x89PNG\r\n\x1a\n"


def test_simulate_json_log_then_report_gives_the_same_metrics(tmp_path, capsys):
    js, log, rep = tmp_path / "m.json", tmp_path / "run.csv", tmp_path / "r.json"
    rc = main(["simulate", "elevation", "--controller", "fixed", "--duration", "7", "--json", str(js),
               "--log", str(log), "--physics-hz", "500"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "steady_state_error_m" in out and "fixed" in out
    m = json.loads(js.read_text())
    assert {"scenario", "controller", "diverged", "rise_time_s", "t90_s", "overshoot_pct", "settling_time_s",
            "steady_state_error_m", "disturbance_peak_m", "disturbance_recovery_s"} <= set(m)
    assert m["scenario"] == "elevation" and m["controller"] == "fixed" and m["diverged"] is False
    # the fixed controller on the 110 % plant sags: the step never reaches 90 % (the paper's point)
    assert m["t90_s"] is None and m["steady_state_error_m"] > 0.05
    rec = read_controller_log(log)
    assert len(rec) == 7 * 250 + 1 and rec.meta["plant_kind"] == "thrust-torque"
    assert main(["report", str(log), "--json", str(rep)]) == 0
    r = json.loads(rep.read_text())
    for k, v in m.items():
        assert r[k] == (pytest.approx(v, rel=1e-6, abs=1e-9) if isinstance(v, float) else v), k


def test_simulate_plot_draws_with_the_fixed_comparison(tmp_path, capsys):
    png = tmp_path / "circle.png"
    rc = main(["simulate", "circle", "--controller", "pid", "--duration", "1.0", "--plot", str(png),
               "--json", "-"])
    assert rc == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["controller"] == "pid"  # stdout is pure JSON with --json -
    assert "max_error_m" in captured.err
    assert png.read_bytes()[:8] == PNG


def test_plot_command_on_logs(tmp_path, capsys):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    assert main(["simulate", "hover", "--controller", "fixed", "--duration", "0.5", "--log", str(a)]) == 0
    assert main(["simulate", "hover", "--controller", "pid", "--duration", "0.5", "--log", str(b),
                 "--plant", "rates"]) == 0
    assert main(["plot", str(a), str(b)]) == 0
    assert (tmp_path / "a.png").read_bytes()[:8] == PNG
    out = tmp_path / "x" / "fig.png"
    assert main(["plot", str(a), "--out", str(out), "--kind", "step"]) == 0
    assert out.read_bytes()[:8] == PNG


def test_divergence_exits_1_and_is_reported(tmp_path, capsys):
    sc = tmp_path / "edge.yaml"
    sc.write_text("duration_s: 3.0\nmetrics: path\ntruth: {mass_scale: 1.1, inertia_scale: 1.1}\n"
                  "initial_state: {position_m: [0.0, 0.0, 99.95]}\n"
                  "reference: {type: hover, position_m: [0.0, 0.0, 99.95]}\n")
    js = tmp_path / "d.json"
    rc = main(["simulate", str(sc), "--controller", "fixed", "--json", str(js)])
    assert rc == 1
    m = json.loads(js.read_text())
    assert m["diverged"] is True and "100 m" in m["divergence"]
    assert "diverged" in capsys.readouterr().out


@pytest.mark.parametrize("argv, fragment", [
    (["simulate", "elevaton"], "did you mean 'elevation'"),
    (["simulate", "hover", "--controller", "fixd"], "did you mean 'fixed'"),
    (["simulate", "hover", "--rate", "300"], "integer multiple"),
    (["simulate", "hover", "--duration", "-1"], "--duration must be positive"),
])
def test_bad_arguments_exit_2_with_a_hint(argv, fragment, capsys):
    assert main(argv) == 2
    assert fragment in capsys.readouterr().err


def test_report_and_plot_reject_non_logs(tmp_path, capsys):
    bad = tmp_path / "x.csv"
    bad.write_text("hello\n")
    assert main(["report", str(bad)]) == 2
    assert "not a quad-offboard controller log" in capsys.readouterr().err
    assert main(["plot", str(tmp_path / "missing.csv")]) == 2
    assert "cannot read" in capsys.readouterr().err


@pytest.mark.slow
def test_console_entry_point_runs_simulate(tmp_path):
    js = tmp_path / "m.json"
    argv = [sys.executable, "-m", "quad_offboard", "simulate", "hover", "--controller", "fixed",
            "--duration", "0.2", "--json", str(js)]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(js.read_text())["scenario"] == "hover"
