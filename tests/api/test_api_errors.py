"""The API's errors are exceptions with a message, and the vehicle is left holding or landed whatever
the script does: no autopilot, an autopilot that refuses arming (sitl/link_peer.py, a separate process
on real datagrams), a supervisor failsafe and a script that raises inside ``async with`` (the bundled
SITL process in lockstep), and targets refused before anything moves."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import sys
from pathlib import Path

import pytest

from quad_offboard.api import (
    CommandRefused,
    ConnectionFailed,
    FailsafeError,
    TargetRefused,
    connect,
    run,
)
from quad_offboard.link import AutopilotSession, MavlinkConnection
from quad_offboard.link.url import LinkError
from quad_offboard.service.config import load_fly_config  # noqa: E402
from quad_offboard.service.sitl_process import free_udp_port, running_sitl  # noqa: E402
from quad_offboard.service.supervisor import SafetyConfig  # noqa: E402
from sitl.link_peer import finish_peer, start_peer

MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN = 246  # param1 = 2: the link peer's "shut down" (sitl/link_peer.py)

FAST_CONNECT = dataclasses.replace(load_fly_config("default"), connect_timeout_s=1.0)


def test_no_autopilot_raises_connection_failed(tmp_path: Path) -> None:
    url = f"udpin://127.0.0.1:{free_udp_port()}"

    async def main() -> None:
        async with connect(url, config=FAST_CONNECT, log_dir=tmp_path, quiet=True):
            pytest.fail("connected to nothing")

    with pytest.raises(ConnectionFailed, match="no autopilot heartbeat .* within 1 s") as err:
        run(main())
    assert err.value.code == 4
    assert "no autopilot heartbeat" in (tmp_path / "fly.log").read_text()


async def stop_peer(port: int) -> None:
    """Ask the link peer sending to *port* to stop now (it then prints what it received)."""
    async with contextlib.AsyncExitStack() as stack:
        for attempt in range(100):  # the port is free once the app's connection task has closed it
            try:
                conn = await stack.enter_async_context(MavlinkConnection.open(f"udpin://127.0.0.1:{port}"))
                break
            except LinkError:
                if attempt == 99:
                    raise
                await asyncio.sleep(0.05)
        session = await stack.enter_async_context(AutopilotSession(conn, timesync_hz=0))
        await session.wait_autopilot(timeout=10.0)
        assert await session.command_long(MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 2) == 0


@pytest.mark.realtime
@pytest.mark.slow
def test_refused_arming_raises_command_refused(tmp_path: Path) -> None:
    port = free_udp_port()

    async def main() -> dict:
        peer_start = asyncio.ensure_future(start_peer(f"udpout:127.0.0.1:{port}", "--telemetry", "odometry",
                                                      "--deny-arming", duration=20.0))
        try:
            async with connect(f"udpin://127.0.0.1:{port}", config=FAST_CONNECT, quiet=True) as vehicle:
                with pytest.raises(CommandRefused, match="refused to arm: MAV_RESULT_DENIED") as err:
                    await vehicle.takeoff(2.5)
                assert err.value.code == 5
            # the app has handed back and closed its socket: ask the peer to stop now and report what
            # it received, rather than waiting out its 20 s lifetime (the bound for a slow machine)
            await stop_peer(port)
        finally:
            proc, _ = await peer_start
        return await finish_peer(proc)

    summary = run(main())
    cmds = [c["command"] for c in summary["commands"]]
    assert 400 in cmds  # MAV_CMD_COMPONENT_ARM_DISARM, refused
    # after the refusal the app handed back (hold: AUTO.LOITER = main 4, sub 3) and commanded nothing else
    set_modes = [c["params"][1:3] for c in summary["commands"] if c["command"] == 176]
    assert set_modes[0] == [6.0, 0.0] and set_modes[-1] == [4.0, 3.0]
    assert summary["received"].get("SET_ATTITUDE_TARGET", 0) > 100  # the stream before OFFBOARD


@pytest.mark.slow
def test_failsafe_raises_after_the_hold_is_confirmed(tmp_path: Path) -> None:
    cfg = dataclasses.replace(load_fly_config("default"), safety=SafetyConfig(tilt_max_deg=2.0))

    async def main(url: str) -> None:
        async with connect(url, lockstep=True, config=cfg, log_dir=tmp_path / "log", quiet=True) as vehicle:
            await vehicle.takeoff(2.5)
            await vehicle.goto(3.0, 0.0, -2.5, speed=1.0)  # tilts beyond 2 deg on the way

    with running_sitl(None, lockstep=True, log_path=tmp_path / "sitl.log") as sitl:
        with pytest.raises(FailsafeError, match=r"failsafe tilt: tilt \d+\.\d deg above the limit 2 deg") as err:
            run(main(sitl.url))
    assert err.value.code == 3
    sitl_log = (tmp_path / "sitl.log").read_text()
    assert "OFFBOARD -> AUTO.LOITER" in sitl_log  # held by the autopilot when the exception came
    assert "hold confirmed" in (tmp_path / "log" / "fly.log").read_text()


@pytest.mark.slow
def test_exception_in_the_block_lands_and_targets_are_refused(tmp_path: Path) -> None:
    async def main(url: str) -> None:
        async with connect(url, autopilot="ardupilot", lockstep=True, log_dir=tmp_path / "log",
                           quiet=True) as vehicle:
            with pytest.raises(TargetRefused, match="altitude window"):
                await vehicle.takeoff(0.5)  # below altitude_min_m: refused before anything moves
            await vehicle.takeoff(2.5)
            with pytest.raises(TargetRefused, match="geofence breach"):
                vehicle.set_target(25.0, 0.0, -2.5)
            with pytest.raises(TargetRefused, match="not finite"):
                await vehicle.goto(float("nan"), 0.0, -2.5)
            vehicle.set_target(1.0, 0.0, -2.5)
            await vehicle.sleep(1.0)
            async for s in vehicle.state():  # telemetry as the script sees it
                assert s.armed and s.mode == "GUIDED_NOGPS" and s.phase == "control"
                assert abs(s.position[2] + 2.5) < 0.05 and s.position[0] > 0.05
                break
            async for c in vehicle.controller_state():
                assert c.supervisor == "ok" and len(c.u) == 4 and abs(c.y_d[0] + 2.5) < 1e-6
                break
            raise RuntimeError("the perception script crashed")

    with running_sitl(None, lockstep=True, extra=("--flavour", "ardupilot"), log_path=tmp_path / "sitl.log") as sitl:
        with pytest.raises(RuntimeError, match="perception script crashed"):
            run(main(sitl.url))
    fly_log = (tmp_path / "log" / "fly.log").read_text()
    assert "script raised RuntimeError" in fly_log and "landed and disarmed" in fly_log
    sitl_log = (tmp_path / "sitl.log").read_text()
    assert "GUIDED_NOGPS -> LAND" in sitl_log and "Disarmed" in sitl_log.split("GUIDED_NOGPS -> LAND")[-1]


@pytest.mark.slow
def test_sigint_mid_flight_lands_and_the_script_exits_130(tmp_path: Path) -> None:
    import os
    import signal
    import subprocess

    repo = Path(__file__).resolve().parents[2]
    with running_sitl(None, lockstep=True, log_path=tmp_path / "sitl.log") as sitl:
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(repo), os.environ.get("PYTHONPATH", "")]))
        proc = subprocess.Popen([sys.executable, "-m", "quad_offboard.examples.square", "--connect", sitl.url,
                                 "--lockstep", "--log", str(tmp_path / "log")], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, env=env)
        try:
            for line in proc.stdout:  # the second leg of the square has begun
                if line.startswith("-- going to north 2.0 m, east 2.0 m"):
                    break
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == 130, err[-2000:]
    assert "Interrupted: interrupted (SIGINT received): land confirmed" in err
    assert "-- landing" not in out  # the script did not get to land: the signal did
    assert "OFFBOARD -> AUTO.LAND" in (tmp_path / "sitl.log").read_text()
