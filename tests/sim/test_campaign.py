"""Campaigns (quad_offboard.campaign): the schema and its errors, the seeded draws, the runs a campaign
makes, a campaign run against the same run in ``simulate``, the report's numbers, and (slow) a campaign
on a two-worker Dask cluster on loopback with one worker killed mid-campaign and a resume."""

from __future__ import annotations

import json
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from quad_offboard import cli
from quad_offboard.campaign import variation as variation_mod
from quad_offboard.campaign.report import cell_grid, summary_rows, worst_runs
from quad_offboard.campaign.run import fly_task, plan, prepare_out, read_results, replay_command
from quad_offboard.campaign.spec import AXES, draw_points, load_campaign, parse_campaign
from quad_offboard.campaign.variation import Variation
from quad_offboard.config import ConfigError
from quad_offboard.jit import JIT_AVAILABLE
from quad_offboard.vehicle.environment import DragConfig, NoiseConfig, WindConfig

ROOT = Path(__file__).resolve().parents[2]
BASE = {"scenarios": ["circle"], "presets": ["recommended"], "axes": {"mass_scale": {"values": [1.0, 1.2]}}}


def spec_of(**changes):
    data = {**BASE, **changes}
    return parse_campaign(data, "t", "t.yaml")


# --- schema ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("changes,message", [
    ({"presets_": ["fixed"]}, "did you mean 'presets'"),
    ({"axes": {"mass_scal": {"values": [1.0]}}}, "did you mean 'mass_scale'"),
    ({"axes": {"mass_scale": {"linspce": [0.5, 2, 3]}}}, "did you mean 'linspace'"),
    ({"axes": {"mass_scale": {"values": [1.0], "uniform": [0, 1]}}}, "exactly one of"),
    ({"axes": {"mass_scale": {}}}, "exactly one of"),
    ({"axes": {"mass_scale": {"uniform": [0.5, 2.0]}}}, "give samples"),
    ({"samples": 10}, "no axis is random"),
    ({"axes": {"wind_speed_m_s": {"values": [1.0]}}}, "acts through drag"),
    ({"axes": {"mass_scale": {"uniform": [2.0, 1.0]}}, "samples": 3}, "low <= high"),
    ({"axes": {"mass_scale": {"linspace": [0.5, 2.0, "many"]}}}, "expected an integer"),
    ({"metrics": ["rms_error"]}, "is not one of"),
    ({"maps": [{"x": "mass_scale", "y": "inertia"}]}, "not an axis"),
    ({"environment": {"weak_rotr": 2}}, "did you mean 'weak_rotor'"),
    ({"batch_size": 0}, "batch_size"),
    ({"metrics": ["max_error_m", "diverged"]}, "keep rms_error_last4s_m"),
    ({"success": {"rms_error_max_m": 0.0}}, "must be positive"),
])
def test_schema_errors_say_what_to_change(changes, message):
    with pytest.raises(ConfigError, match=message):
        spec_of(**changes)


def test_unknown_names_are_caught_when_the_file_is_loaded(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("scenarios: [circel]\npresets: [recommended]\naxes: {mass_scale: {values: [1.0]}}\n")
    with pytest.raises(ConfigError, match=r"c\.yaml.*did you mean 'circle'"):
        load_campaign(f)
    f.write_text("scenarios: [circle]\npresets: [recomended]\naxes: {mass_scale: {values: [1.0]}}\n")
    with pytest.raises(ConfigError, match="did you mean 'recommended'"):
        load_campaign(f)
    f.write_text("scenarios: [figure8-rotor90]\npresets: [fixed]\naxes: {rotor_efficiency: {values: [0.8]}}\n")
    with pytest.raises(ConfigError, match="its own motor_efficiency"):
        load_campaign(f)
    with pytest.raises(ConfigError, match="no campaign named"):
        load_campaign("robustnes-mass-inertia")


def test_the_bundled_campaigns_load_with_their_sizes():
    grid = load_campaign("robustness-mass-inertia")
    assert grid.n_runs == 41 * 41 * 4 and set(grid.presets) == {"recommended", "fixed", "pid", "paper"}
    values, seeds = grid.points()
    assert values["mass_scale"].min() == 0.5 and values["mass_scale"].max() == 2.0 and seeds is None
    mc = load_campaign("monte-carlo-wind-rotor")
    assert mc.samples >= 2000 and mc.n_runs == mc.samples * len(mc.presets)


# --- draws ----------------------------------------------------------------------------------------------


def test_grid_points_are_the_cartesian_product_in_file_order():
    s = spec_of(axes={"mass_scale": {"values": [1.0, 1.5]}, "inertia_scale": {"linspace": [0.5, 2.0, 4]}})
    v, _ = s.points()
    assert s.n_points == 8
    assert list(v["mass_scale"]) == [1.0] * 4 + [1.5] * 4
    assert list(v["inertia_scale"]) == [0.5, 1.0, 1.5, 2.0] * 2


def test_random_draws_are_seeded_and_independent_per_axis():
    axes = {"wind_speed_m_s": {"uniform": [0.0, 5.0]}, "delay_s": {"choice": [0.0, 0.01, 0.02]},
            "mass_scale": {"normal": [1.1, 0.05]}}
    env = {"drag": {"linear_n_s_m": [0.2, 0.2, 0.3]}}
    a, sa = spec_of(axes=axes, samples=500, seed=7, environment=env).points()
    b, sb = spec_of(axes=axes, samples=500, seed=7, environment=env).points()
    c, _ = spec_of(axes=axes, samples=500, seed=8, environment=env).points()
    for k in axes:
        np.testing.assert_array_equal(a[k], b[k])
        assert not np.array_equal(a[k], c[k])
    assert sa is None and sb is None  # no gusts, no noise: the scenario's own streams
    assert 0.0 <= a["wind_speed_m_s"].min() and a["wind_speed_m_s"].max() <= 5.0
    assert set(np.unique(a["delay_s"])) == {0.0, 0.01, 0.02}
    assert abs(np.mean(a["mass_scale"]) - 1.1) < 0.01
    # another axis (and another order) changes no value drawn for the others
    more = {"gust_m_s": {"uniform": [0.0, 1.0]}, **axes}
    d, sd = spec_of(axes=more, samples=500, seed=7, environment=env).points()
    for k in axes:
        np.testing.assert_array_equal(a[k], d[k])
    assert sd is not None and len(set(sd.tolist())) == 500  # gusts: a stream seed per point


def test_random_draws_repeat_over_the_grid_points():
    v, _ = draw_points({"mass_scale": _axis(values=(1.0, 2.0)), "gust_m_s": _axis(uniform=(0.0, 1.0))}, 3, 1)
    assert list(v["mass_scale"]) == [1.0] * 3 + [2.0] * 3
    np.testing.assert_array_equal(v["gust_m_s"][:3], v["gust_m_s"][3:])


def _axis(**kw):
    from quad_offboard.campaign.spec import Axis

    return Axis(**kw)


def test_a_point_becomes_the_variation_it_names():
    s = spec_of(axes={k: {"values": [0.5]} for k in AXES}, environment={
        "drag": {"linear_n_s_m": [0.2, 0.2, 0.3]}, "weak_rotor": 3, "efficiency_from_s": 2.0})
    v, seeds = s.points()
    var = s.variation({k: float(v[k][0]) for k in v}, int(seeds[0]))
    assert var.mass_scale == 0.5 and var.inertia_scale == 0.5 and var.delay_s == 0.5 and var.motor_tau_s == 0.5
    assert var.rotor_efficiency == (1.0, 1.0, 0.5, 1.0) and var.efficiency_from_s == 2.0
    np.testing.assert_allclose(var.wind.mean_ned_m_s, (0.5 * np.cos(np.radians(0.5)), 0.5 * np.sin(np.radians(0.5)), 0))
    assert var.wind.gust_intensity_m_s == (0.5, 0.5, 0.25) and var.drag.linear_n_s_m == (0.2, 0.2, 0.3)
    assert var.noise.position_m == pytest.approx(0.001) and var.initial_offset_m == (0.5, 0.5, 0.5)


def test_plan_numbers_every_run_once_with_every_preset_in_each_task():
    s = spec_of(presets=["recommended", "pid", "fixed"], axes={"mass_scale": {"linspace": [0.5, 2.0, 5]}},
                batch_size=2)
    tasks = plan(s)
    ids = [r.run_id for t in tasks for runs in t.runs for r in runs]
    assert sorted(ids) == list(range(s.n_runs))
    assert {t.presets for t in tasks} == {("recommended", "pid", "fixed")} and len(tasks) == 3
    assert all(len(runs) <= 2 for t in tasks for runs in t.runs)
    assert plan(s) == tasks  # deterministic


def test_replay_options_round_trip_through_simulate():
    var = Variation(mass_scale=1.3, inertia_scale=0.7, motor_tau_s=0.01, delay_s=0.004,
                    wind=WindConfig(mean_ned_m_s=(1.0, -2.0, 0.0), gust_intensity_m_s=(0.3, 0.3, 0.15),
                                    gust_length_scale_m=(30.0, 30.0, 5.0)),
                    drag=DragConfig(linear_n_s_m=(0.2, 0.2, 0.3)), noise=NoiseConfig(0.002, 0.01, 0.0017, 0.005),
                    seed=12, rotor_efficiency=(0.8, 1.0, 1.0, 1.0), efficiency_from_s=4.0,
                    initial_offset_m=(0.1, -0.2, 0.0))
    args = cli.build_parser("simulate").parse_args(["simulate", "circle", *var.cli_args()])
    assert variation_mod.from_args(args) == var
    cmd = replay_command("circle", "pid", var, 3.0)
    assert shlex.split(cmd)[:6] == ["quad-offboard", "simulate", "circle", "--controller", "pid", "--duration"]


# --- a campaign run is the simulate run -----------------------------------------------------------------


@pytest.mark.skipif(not JIT_AVAILABLE, reason="the batch runner needs numba")
def test_a_campaign_run_equals_the_same_run_in_simulate(tmp_path, capsys):
    """Rows of campaign tasks (the batch runner: compiled MRAC and pid steps) against their replay
    command run through the CLI (simulate: the pid in its Python loop): every metric to 1e-9, with every
    kind of axis varied."""
    s = spec_of(presets=["recommended", "fixed", "pid"], duration_s=5.0, samples=2, seed=5,
                environment={"drag": {"linear_n_s_m": [0.2, 0.2, 0.3]}, "efficiency_from_s": 1.0},
                axes={"mass_scale": {"uniform": [0.9, 1.3]}, "inertia_scale": {"uniform": [0.9, 1.3]},
                      "wind_speed_m_s": {"uniform": [0, 3]}, "wind_direction_deg": {"uniform": [0, 360]},
                      "gust_m_s": {"uniform": [0.2, 1]}, "rotor_efficiency": {"uniform": [0.8, 1.0]},
                      "noise_scale": {"uniform": [0.5, 1]}, "delay_s": {"choice": [0.004, 0.01]},
                      "motor_tau_s": {"uniform": [0, 0.02]}, "offset_north_m": {"normal": [0, 0.1]},
                      "offset_east_m": {"normal": [0, 0.1]}})
    rows = []
    for task in plan(s):
        out = fly_task(task)["rows"]
        rows += [{k: out[k][i] for k in out} for i in range(len(out["run_id"]))]
    assert sorted(r["run_id"] for r in rows) == list(range(6))
    for r in rows:
        dest = tmp_path / f"run{r['run_id']}.json"
        argv = shlex.split(r["replay"])[1:] + ["--json", str(dest)]
        cli.main(argv)
        ref = json.loads(dest.read_text())
        for k in ("rms_error_last4s_m", "altitude_rms_last4s_m", "max_error_m"):
            assert r[k] == pytest.approx(ref[k], rel=1e-9, abs=1e-12), (r["preset"], k)
        assert r["diverged"] == ref["diverged"]
    capsys.readouterr()
    # and the draws did reach the flights: no two runs of a preset fly the same
    rms = {(r["preset"], r["point"]): r["rms_error_last4s_m"] for r in rows}
    assert all(rms[(p, 0)] != rms[(p, 1)] for p in s.presets)


# --- output directory and report ------------------------------------------------------------------------


def test_an_output_directory_belongs_to_one_campaign(tmp_path):
    src = tmp_path / "c.yaml"
    src.write_text(json.dumps(BASE))
    s = load_campaign(src)
    out = tmp_path / "out"
    prepare_out(s, src, out, resume=False)
    (out / "parts" / "task-00000.parquet").write_bytes(b"")
    with pytest.raises(ConfigError, match="--resume"):
        prepare_out(s, src, out, resume=False)
    prepare_out(s, src, out, resume=True)
    other = parse_campaign({**BASE, "axes": {"mass_scale": {"values": [1.0, 1.3]}}}, "c")
    with pytest.raises(ConfigError, match="another campaign"):
        prepare_out(other, src, out, resume=True)
    with pytest.raises(ConfigError, match="no results"):
        read_results(tmp_path)


def test_success_is_a_judgement_outside_the_digest():
    from quad_offboard.campaign.spec import Success

    strict = Success(rms_error_max_m=0.01, altitude_rms_max_m=0.02)
    assert strict.judge(False, 0.005, 0.01) and not strict.judge(False, 0.005, 0.03)
    assert not strict.judge(True, 0.001, 0.001) and not strict.judge(False, None, 0.0)
    assert Success().judge(False, 0.04, None)
    # thresholds change no run: the same digest (resume accepts it), other runs do change it
    assert spec_of(success={"rms_error_max_m": 0.01}).digest() == spec_of().digest()
    assert parse_campaign(BASE, "another-name").digest() == spec_of().digest()  # resume from DIR/campaign.yaml
    assert spec_of(duration_s=5.0).digest() != spec_of().digest()


def test_map_cells_and_worst_runs():
    x = np.array([1.0, 1.0, 2.0, 2.0, 2.0])
    y = np.array([0.5, 0.5, 0.5, 1.0, 1.0])
    ok = np.array([True, False, True, True, True])
    rms = np.array([0.01, np.inf, 0.02, 0.03, 0.05])
    c = cell_grid(x, y, ok, rms, True, True)
    np.testing.assert_array_equal(c.count, [[2, 1], [0, 2]])
    np.testing.assert_array_equal(c.success, [[0.5, 1.0], [np.nan, 1.0]])
    assert c.rms_median[0, 0] == np.inf and c.rms_median[1, 1] == pytest.approx(0.04)
    np.testing.assert_allclose(c.x_edges, [0.5, 1.5, 2.5])
    cols = {"run_id": np.arange(5), "scenario": np.array(["s"] * 5, dtype=object),
            "preset": np.array(["a", "a", "a", "b", "b"], dtype=object),
            "rms_error_last4s_m": np.array([0.01, None, 0.02, 0.03, 0.05], dtype=object),
            "diverged": np.array([False, True, False, False, False], dtype=object),
            "diverged_at_s": np.array([None, 1.5, None, None, None], dtype=object),
            "success": np.array([True, False, True, True, True], dtype=object)}
    worst = worst_runs(cols, 2)
    assert [w["run_id"] for w in worst] == [1, 2, 4, 3]
    summary = {(r["preset"]): r for r in summary_rows(cols)}
    assert summary["a"]["diverged_pct"] == pytest.approx(100 / 3) and summary["b"]["rms_max_mm"] == pytest.approx(50)


# --- a Dask cluster on loopback, a worker killed, a resume ----------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _log(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "campaign.log").read_text().splitlines() if line.strip()]


@pytest.mark.slow
@pytest.mark.skipif(not JIT_AVAILABLE, reason="the batch runner needs numba")
def test_dask_cluster_worker_killed_mid_campaign_then_resume(tmp_path):
    """A scheduler and two workers (no nanny: a killed worker stays dead) on 127.0.0.1, started here;
    one worker is SIGKILLed while tasks are in flight. The campaign still ends with every run exactly
    once; --resume then flies nothing; with two parts deleted it flies exactly those two tasks."""
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get(
        "PYTHONPATH", "")}
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    bindir = Path(sys.executable).parent
    procs = [subprocess.Popen([str(bindir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    workers = [subprocess.Popen([str(bindir / "dask"), "worker", address, "--nthreads", "1", "--no-nanny",
                                 "--host", "127.0.0.1", "--no-dashboard"], env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL) for _ in range(2)]
    procs += workers
    src = tmp_path / "small.yaml"
    # gusty figure-8 tasks (a Dryden stream per point, ~0.2 s each): tasks in flight when the kill comes
    src.write_text("scenarios: [figure8]\npresets: [pid, recommended]\nduration_s: 8.0\nbatch_size: 1\n"
                   "samples: 8\nenvironment: {drag: {linear_n_s_m: [0.2, 0.2, 0.3]}}\n"
                   "axes: {mass_scale: {values: [0.9, 1.3]}, gust_m_s: {uniform: [0.5, 1.5]}}\n")
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "quad_offboard", "campaign", str(src), "--scheduler", address, "--out", str(out)]
    try:
        camp = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + 120
        while len(list((out / "parts").glob("*.parquet"))) < 2 and camp.poll() is None:
            assert time.monotonic() < deadline, "no part written"
            time.sleep(0.05)
        # kill worker 0 while it holds a task (asked of the scheduler): that task must be flown elsewhere
        from dask.distributed import Client

        with Client(address, timeout="20s") as client:
            addr = next(a for a, pid in client.run(os.getpid).items() if pid == workers[0].pid)
            lost: list[str] = []
            while not lost:
                assert time.monotonic() < deadline and camp.poll() is None, "worker 0 never held a task"
                lost = list(client.processing().get(addr, ()))
                if not lost:
                    time.sleep(0.01)
            workers[0].send_signal(signal.SIGKILL)
        workers[0].wait(10)
        t_kill = time.time()
        before = len(list((out / "parts").glob("*.parquet")))
        text = camp.communicate(timeout=300)[0]
        assert camp.returncode == 0, text
        spec = load_campaign(src)
        n_tasks = len(plan(spec))
        assert before < n_tasks, "the campaign ended before the kill"
        table = read_results(out)
        ids = table.column("run_id").to_pylist()
        assert sorted(ids) == list(range(spec.n_runs))  # no result lost, none twice
        first = _log(out)
        assert sorted(e["task"] for e in first) == list(range(n_tasks))
        assert not any("error" in e for e in first)
        # after the kill only the surviving worker wrote results, and it wrote the rest
        after = [e for e in first if e["t"] > t_kill]
        assert after and {e["pid"] for e in after} == {workers[1].pid}
        by_task = {e["task"]: e for e in first}
        for key in lost:  # what the killed worker was flying was flown again by the other, once
            assert by_task[int(key.rsplit("-", 1)[1])]["pid"] == workers[1].pid

        # resume: nothing finished is flown again
        mtimes = {p.name: p.stat().st_mtime_ns for p in (out / "parts").glob("*.parquet")}
        r = subprocess.run(cmd + ["--resume"], env=env, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stdout + r.stderr
        assert "0 runs flown" in r.stdout and f"{spec.n_runs} already done" in r.stdout
        assert _log(out) == first
        assert {p.name: p.stat().st_mtime_ns for p in (out / "parts").glob("*.parquet")} == mtimes

        # two parts lost: exactly those two tasks are flown again, on the one worker left
        (out / "parts" / "task-00001.parquet").unlink()
        (out / "parts" / "task-00004.parquet").unlink()
        r = subprocess.run(cmd + ["--resume"], env=env, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stdout + r.stderr
        new = _log(out)[len(first):]
        assert sorted(e["task"] for e in new) == [1, 4]
        assert sorted(read_results(out).column("run_id").to_pylist()) == list(range(spec.n_runs))
        # a row of the cluster's table replays in simulate to the same figure
        row = table.slice(0, 1).to_pylist()[0]
        dest = tmp_path / "replay.json"
        subprocess.run([sys.executable, "-m", "quad_offboard", *shlex.split(row["replay"])[1:], "--json",
                        str(dest)], env=env, capture_output=True, timeout=120)
        assert json.loads(dest.read_text())["rms_error_last4s_m"] == pytest.approx(row["rms_error_last4s_m"],
                                                                                  rel=1e-9)
        rep = subprocess.run([sys.executable, "-m", "quad_offboard", "campaign-report", str(out)], env=env,
                             capture_output=True, text=True, timeout=120)
        assert rep.returncode == 0, rep.stderr
        assert (out / "report" / "small-figure8-mass_scale-gust_m_s.png").stat().st_size > 10_000
        assert "quad-offboard simulate figure8 --controller pid" in (out / "report" / "small.md").read_text()
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
