"""What every part of a flight reads and the runner's parts change: the phase the loop is in (on the
event loop's clock), the stop request and its cause, the autopilot flavour, the take-off target and the
heading, and the messages for the dashboard.

Phases (what the loop does on each tick, :mod:`quad_offboard.service.loop`):

* ``stream``  - the safe hover setpoint (before OFFBOARD, and while handing back);
* ``takeoff`` - a position setpoint to the scenario's start point (vehicle started on the ground, PX4);
* ``hold-position`` - a position setpoint where the vehicle is (a stop during the take-off);
* ``control`` - the controller;
* ``paused``  - nothing (lockstep handshake: the SITL's time stands still while the commands go);
* ``idle``    - nothing (after the hand-back in real time).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from typing import Any, Literal

import numpy as np

from quad_offboard.service.handshake import Flavour
from quad_offboard.service.result import EXIT_OK, PILOT_KINDS
from quad_offboard.service.supervisor import Supervisor, Trigger

log = logging.getLogger("quad_offboard.service")

Phase = Literal["stream", "takeoff", "hold-position", "control", "paused", "idle"]


class FlightState:
    """The shared state of one flight. *position_now* returns the vehicle's newest state vector (or
    None): a stop during the take-off holds where the vehicle is."""

    def __init__(self, supervisor: Supervisor, takeoff_target: np.ndarray, heading_rad: float,
                 position_now: Callable[[], Any]) -> None:
        self.supervisor = supervisor
        self.position_now = position_now
        #: where a take-off from the ground ends (local NED)
        self.takeoff_target = takeoff_target
        self.heading_rad = heading_rad
        self.flavour: Flavour = "px4"
        self._phase: Phase = "stream"
        self.phase_since = 0.0
        self.stop_event = asyncio.Event()
        self.stop_reason: Trigger | None = None
        self.stop_code = EXIT_OK
        self.failsafe_time_unix: float | None = None
        self.control_done = asyncio.Event()
        self.t_scenario = 0.0  # scenario time of the newest controller tick
        self.engaged = False  # armed and in OFFBOARD/GUIDED_NOGPS at some point
        self.messages: list[str] = []

    @property
    def phase(self) -> Phase:
        """What the loop does on each tick (see the module docstring)."""
        return self._phase

    @phase.setter
    def phase(self, value: Phase) -> None:
        if value != self._phase:
            self._phase = value
            self.phase_since = asyncio.get_running_loop().time()

    @property
    def stopping(self) -> bool:
        return self.stop_event.is_set()

    def note(self, level: int, text: str, *args: Any) -> None:
        """Log *text* and keep it for the dashboard's message pane."""
        msg = text % args if args else text
        log.log(level, msg)
        self.messages.append(msg)
        del self.messages[:-20]

    def request_stop(self, trig: Trigger, code: int) -> None:
        """Stop driving at once (the loop falls back to the safe setpoint) and hand the vehicle back; the
        first stop wins."""
        first = self.supervisor.offer(trig, self.t_scenario) if trig.kind not in PILOT_KINDS else trig
        if self.stop_reason is not None:
            return
        if first is None and self.supervisor.tripped is not None:
            trig = self.supervisor.tripped
        self.stop_reason = trig
        self.stop_code = code
        self.failsafe_time_unix = time.time()
        if self.phase == "takeoff":  # flying on position setpoints: hold this position meanwhile
            x = self.position_now()
            if x is not None and np.all(np.isfinite(x[0:3])):
                self.takeoff_target = np.array(x[0:3], float)
            self.phase = "hold-position"
        elif self.phase == "control":
            self.phase = "stream"
        self.note(logging.ERROR if code not in (EXIT_OK,) else logging.WARNING,
                  "stop: %s", trig.describe())
        self.stop_event.set()

    def on_key(self, key: str) -> None:
        """Dashboard keys: l land, h hold, q quit safely (land)."""
        actions = {"l": "land", "h": "hold", "q": "land"}
        if key in actions:
            self.request_stop(Trigger("pilot", f"key '{key}' pressed", actions[key]), EXIT_OK)  # type: ignore[arg-type]

    async def until_stop(self, coro, timeout: float | None = None):
        """Run *coro* unless a stop request arrives first (then return None)."""
        task = asyncio.ensure_future(coro)
        stop = asyncio.ensure_future(self.stop_event.wait())
        done, _ = await asyncio.wait({task, stop}, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
        stop.cancel()
        if task in done:
            return task.result()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await task
        return None
