"""Fill the :class:`~quad_offboard.dashboard.DashboardSnapshot` from a running flight
(>= 10 Hz, rendered by ``quad_offboard.dashboard``) and route its keys (l land, h hold, q quit)."""

from __future__ import annotations

import logging
import math
import os
import sys

import numpy as np

from quad_offboard.service.runner import FlightRunner

log = logging.getLogger("quad_offboard.service")


def _loop_rate_hz(runner: FlightRunner) -> float:
    rec = runner.recorder
    if rec is None or len(rec) < 3:
        return math.nan
    dts = [dt for dt in rec.recent_loop_dt_ms(50) if math.isfinite(dt)]
    return 1e3 / float(np.mean(dts)) if dts else math.nan


def snapshot(runner: FlightRunner):
    """The dashboard's view of *runner* now (pure read of the runner's state)."""
    from quad_offboard.dashboard import DashboardSnapshot

    session, conn = runner.session, runner.conn
    hb = session.heartbeat
    out = runner.last_out
    lat = session.latency
    plant = runner.controller.plant if runner.controller is not None else None
    jitter = runner.stats.jitter_s[-500:] if not runner.req.lockstep else runner.stats.compute_s[-500:]
    p = runner.params
    if runner.cfg.output == "rates":
        lim = runner.cfg.limits.body_rate_max_rad_s
        u_min = [-runner.cfg.limits.thrust_max * p.thrust_max_n, -lim[0], -lim[1], -lim[2]]
        u_max = [-runner.cfg.limits.thrust_min * p.thrust_max_n, lim[0], lim[1], lim[2]]
    else:
        u_min = [-runner.cfg.limits.thrust_max * p.thrust_max_n, -p.roll_torque_max_nm,
                 -p.pitch_torque_max_nm, -p.yaw_torque_max_nm]
        u_max = [-runner.cfg.limits.thrust_min * p.thrust_max_n, p.roll_torque_max_nm,
                 p.pitch_torque_max_nm, p.yaw_torque_max_nm]
    fs = runner.stop_reason
    if fs is not None and fs.kind in ("pilot", "signal"):  # the pilot's stop: in the messages, no FAILSAFE
        fs = None
    values = dict(
        heartbeat_age_s=session.heartbeat_age(), rates_hz=conn.stats.rates_hz(),
        loss_fraction=conn.stats.loss_fraction, latency_ms_p50=lat.latency_ms_p50,
        latency_ms_p99=lat.latency_ms_p99, url=runner.req.url,
        mode=hb.mode, armed=hb.armed, landed=getattr(runner.telemetry, "landed_state", "undefined"),
        flavour=runner.flavour, t=runner.t_scenario,
        output_names=tuple(plant.output_names) if plant is not None else ("z", "y", "x", "psi"),
        y=None if out is None else np.asarray(out.y), y_m=None if out is None else np.asarray(out.y_m),
        r=None if out is None else np.asarray(out.r), e=None if out is None else np.asarray(out.e),
        y_d=runner.recorder.last_y_d if getattr(runner, "recorder", None) is not None else None,
        input_names=tuple(plant.input_names) if plant is not None else (),
        u=None if out is None else np.asarray(out.u), u_min=np.asarray(u_min), u_max=np.asarray(u_max),
        theta_dev=None if out is None else out.diagnostics.get("theta_dev_norm"),
        eps_over_m=None if out is None else out.diagnostics.get("eps_over_m"),
        loop_hz=_loop_rate_hz(runner), loop_target_hz=runner.cfg.rate_hz,
        jitter_ms_p99=1e3 * float(np.percentile(jitter, 99)) if jitter else math.nan,
        safety=f"{runner.phase} | {runner.supervisor.state}",
        failsafe=fs.describe() if fs is not None else None, messages=list(runner.messages[-6:]),
    )
    fields = set(DashboardSnapshot.__dataclass_fields__)
    return DashboardSnapshot(**{k: v for k, v in values.items() if k in fields})


async def open_dashboard(runner: FlightRunner):
    """Start the rich Live dashboard for *runner*; returns the entered context (caller exits it).

    On a terminal the frames are drawn by a child process (quad_offboard/dashboard_process.py): drawing
    then never holds the flight's GIL. Elsewhere (or with QUAD_OFFBOARD_DASHBOARD=thread) by rich's
    refresh thread in this process, with a short switch interval that gives the GIL back to the waking
    control loop promptly."""
    from quad_offboard.dashboard import Dashboard
    from quad_offboard.dashboard_process import DashboardProcess

    mode = os.environ.get("QUAD_OFFBOARD_DASHBOARD") or ("process" if sys.stdout.isatty() else "thread")
    if mode == "process":
        dash = DashboardProcess(lambda: snapshot(runner), refresh_hz=10, on_key=runner.on_key)
    else:
        sys.setswitchinterval(0.001)
        dash = Dashboard(lambda: snapshot(runner), refresh_hz=10, on_key=runner.on_key)
    await dash.__aenter__()
    return dash
