"""The flight runner of ``quad-offboard fly`` (:class:`~quad_offboard.service.runner.FlightRunner`)
driven by a script: the same link, handshake, fixed-rate loop (or lockstep), controller, safety
supervisor, hand-back, logs and dashboard, with the engagement waiting for the script (``go``) and the
control phase ending when the script hands back (``finish``).

* :class:`ScenarioRunner` flies a scenario exactly as ``fly`` does (its start point, heading, trajectory
  from t = 0 and duration) once :meth:`~quad_offboard.api.vehicle.Vehicle.fly_scenario` asks;
* :class:`ApiRunner` takes off on :meth:`~quad_offboard.api.vehicle.Vehicle.takeoff` and tracks a
  :class:`~quad_offboard.trajectories.targets.TargetGenerator` the script steers (targets,
  trajectories, hold) until :meth:`~quad_offboard.api.vehicle.Vehicle.land` or the end of the
  ``async with`` block.
"""

from __future__ import annotations

import asyncio

import numpy as np

from quad_offboard.service.runner import FlightRunner, FlyRequest
from quad_offboard.trajectories.targets import TargetGenerator, TargetLimits


class ScriptedRunner(FlightRunner):
    """A :class:`FlightRunner` that tells the script when it is ready (``prepared``), engages when the
    script says ``go`` and hands back when it says ``finish`` (or on any stop)."""

    def __init__(self, req: FlyRequest, conn, session, telemetry) -> None:
        super().__init__(req, conn, session, telemetry)
        self.prepared = asyncio.Event()
        self.go = asyncio.Event()
        self.finish = asyncio.Event()

    async def prepare(self) -> None:
        await super().prepare()
        self.prepared.set()

    async def _wait_for_go(self) -> bool:
        """True when the script asked for the flight; False when it handed back first (or a stop)."""
        await self.flight.until_stop(self.go.wait())
        return not (self.flight.stopping or self.finish.is_set())


class ScenarioRunner(ScriptedRunner):
    """``fly``'s flight of the request's scenario, started by the script: engagement as ``fly`` (from
    the ground the climb to the scenario's start point), then the scenario's trajectory from t = 0 for
    its duration; handed back with the config's ``end_action`` when it ends, or the script's when the
    script leaves first."""

    async def engage(self) -> None:
        if await self._wait_for_go():
            await super().engage()

    async def fly(self) -> None:
        done = asyncio.ensure_future(self.flight.control_done.wait())
        finish = asyncio.ensure_future(self.finish.wait())
        try:
            await self.flight.until_stop(asyncio.wait({done, finish}, return_when=asyncio.FIRST_COMPLETED))
        finally:
            done.cancel()
            finish.cancel()


class ApiRunner(ScriptedRunner):
    """The ``fly`` runner with the take-off on request and a live reference (module docstring)."""

    def __init__(self, req: FlyRequest, conn, session, telemetry, limits: TargetLimits) -> None:
        super().__init__(req, conn, session, telemetry)
        self.limits = limits
        self.generator: TargetGenerator | None = None
        self.takeoff_alt: float | None = None
        self._on_ground = False
        self.loop.on_control_start = self._reference_from

    async def prepare(self) -> None:
        await super().prepare()
        # until the script asks for the take-off the vehicle waits on the ground, disarmed: the safe
        # setpoint streams (as before OFFBOARD in fly) and no take-off watchdog runs
        self._on_ground = self.phase == "takeoff"
        self.phase = "stream"

    async def engage(self) -> None:
        """Wait for :meth:`Vehicle.takeoff`, then the runner's engagement (take-off from the ground to
        the requested altitude, PX4 in OFFBOARD or ArduPilot in GUIDED) with the generator at the point
        the loop takes over."""
        await self.flight.until_stop(self.go.wait())
        if self.flight.stopping or self.finish.is_set():  # handed back before any take-off
            return
        x = self.telemetry.x_p
        assert x is not None and self.takeoff_alt is not None
        if self._on_ground:
            self.phase = "takeoff"
            self.takeoff_target = np.array([float(x[0]), float(x[1]), -self.takeoff_alt])
            start = self.takeoff_target
        else:  # already flying: the loop takes over where the vehicle is
            start = np.array(x[0:3], float)
        self.generator = TargetGenerator(start, yaw=self.heading_rad, limits=self.limits)
        self.trajectory = self.generator
        await FlightRunner.engage(self)

    def _reference_from(self, x_local: np.ndarray) -> None:
        """Flight time 0 (the loop's first controller tick, state *x_local*): the reference starts at rest
        where the vehicle is (a take-off ends within ``takeoff.tolerance_m`` of its point);
        :meth:`Vehicle.takeoff` then flies it to the point."""
        self.generator = TargetGenerator(x_local[0:3] - self.origin, yaw=self.heading_rad, limits=self.limits)
        self.trajectory = self.generator

    async def fly(self) -> None:
        """The control phase lasts until the script hands the vehicle back (or a stop)."""
        await self.flight.until_stop(self.finish.wait())
