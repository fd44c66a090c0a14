"""Controller log: written per tick, flushed, read back; report metrics equal simulate's."""

import json

import numpy as np
import pytest
from test_sim import Nominal, scenario

from quad_offboard.logs import ControllerLogWriter, LogFormatError, read_controller_log, write_record
from quad_offboard.metrics import compute_metrics
from quad_offboard.scenario import Event, load_scenario
from quad_offboard.sim import SimConfig, simulate


def _sim_with_log(tmp_path, sc, duration=None):
    path = tmp_path / "run.csv"
    ctl = Nominal()
    meta = {"scenario": sc.name, "controller": "nominal", "plant_kind": "thrust-torque",
            "metric_spec": {"kind": sc.metrics}}
    with ControllerLogWriter(path, meta, ("F_z", "M_x", "M_y", "M_z")) as log:
        rec = simulate(sc, ctl, log=log, config=SimConfig(duration_s=duration))
        log.close(rec.summary)
    return path, rec


def test_log_round_trip_reproduces_record_and_metrics(tmp_path):
    sc = scenario(2.5, reference={"type": "step", "t_step_s": 0.5, "end_m": [0, 0, -0.2]},
                  events=[Event(1.5, "force_pulse", (0.0, 0.0, 1.0), 0.1)])
    sc = type(sc)(**{**sc.__dict__, "metrics": "step"})
    path, rec = _sim_with_log(tmp_path, sc)
    back = read_controller_log(path)
    assert len(back) == len(rec)
    for name in ("t", "x", "y", "y_m", "y_d", "e", "r", "u"):
        np.testing.assert_allclose(getattr(back, name), getattr(rec, name), rtol=1e-9, atol=1e-12,
                                   err_msg=name)
    np.testing.assert_allclose(back.diagnostics["k"], rec.diagnostics["k"])
    assert set(back.timing) == {"loop_dt_ms", "compute_ms", "latency_ms"}
    assert np.all(np.isnan(back.timing["latency_ms"]))
    assert back.summary["diverged"] is False
    assert back.meta["input_names"] == ["F_z", "M_x", "M_y", "M_z"]
    # report on the log == simulate on the run (metric spec from the simulated record)
    back.meta["metric_spec"] = rec.meta["metric_spec"]
    m_sim, m_log = compute_metrics(rec), compute_metrics(back)
    for k, v in m_sim.items():
        if isinstance(v, float):
            assert m_log[k] == pytest.approx(v, rel=1e-6, abs=1e-9), k
        elif k != "controller":
            assert m_log[k] == v, k


def test_rows_are_on_disk_before_close(tmp_path):
    """A crash keeps everything written so far: the file is readable while the writer is open."""
    path = tmp_path / "live.csv"
    w = ControllerLogWriter(path, {"scenario": "s"}, ("F_z", "M_x", "M_y", "M_z"))
    ctl = Nominal()
    sc = scenario(0.2)
    ctl.reset(0.0, np.zeros(12))
    traj = sc.trajectory()
    for k in range(10):
        out = ctl.step(k * 0.004, np.zeros(12), traj.sample(k * 0.004))
        w.write_tick(k * 0.004, np.zeros(12), out.y_m, out)
    live = read_controller_log(path)
    assert len(live) == 10 and live.summary == {}
    # a 9-state x_p (rate plant) still gives a full row, the body-rate columns empty
    w.write_tick(0.04, np.ones(9), out.y_m, out)
    short = read_controller_log(path)
    assert len(short) == 11 and np.all(np.isnan(short.x[-1, 9:])) and np.all(short.x[-1, :9] == 1.0)
    # a half-written last row (the process died mid-write) is skipped
    with open(path, "a") as fh:
        fh.write("0.04,1.0,2.0")
    assert len(read_controller_log(path)) == 11
    w.close()


def test_write_record_and_bad_files(tmp_path):
    sc = load_scenario("hover")
    rec = simulate(sc, Nominal(), config=SimConfig(duration_s=0.2))
    path = tmp_path / "rec.csv"
    write_record(path, rec)
    back = read_controller_log(path)
    assert back.meta["scenario"] == "hover" and back.meta["metric_spec"]["kind"] == "path"
    np.testing.assert_allclose(back.x, rec.x, atol=1e-12)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x\n1,2\n")
    with pytest.raises(LogFormatError, match="not a quad-offboard controller log"):
        read_controller_log(bad)
    with pytest.raises(LogFormatError, match="cannot read"):
        read_controller_log(tmp_path / "missing.csv")
    head_only = tmp_path / "head.csv"
    head_only.write_text(path.read_text().splitlines()[0] + "\n# meta " + json.dumps({"a": 1}) + "\n")
    with pytest.raises(LogFormatError, match="no column header"):
        read_controller_log(head_only)
