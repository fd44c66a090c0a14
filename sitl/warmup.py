"""Compile (or load from numba's cache) every kernel the SITL's control period can reach, before the
ready line.

numba compiles a kernel at its first call. On a machine whose cache is cold (a fresh install, or any change
of a kernel source) the first offboard setpoint used to reach the mixer and the airborne truth stepper for
the first time, mid-flight: the SITL stood still for seconds and the app's telemetry watchdog landed the
vehicle (the README's demo failed on its first run). A throwaway vehicle and flight controller are flown
here through every setpoint kind, on the ground and airborne, so the flight itself never compiles.
"""

from __future__ import annotations

import time

import numpy as np

from quad_offboard.scenario import TruthSpec
from quad_offboard.vehicle import VehicleParams
from sitl.flight_control import FlightControlGains, FlightController
from sitl.setpoints import (
    ActuatorSetpoint,
    AttitudeClimbSetpoint,
    AttitudeSetpoint,
    IdleSetpoint,
    LandSetpoint,
    PositionSetpoint,
    RatesSetpoint,
)
from sitl.vehicle import SitlPhysicsConfig, TruthVehicle


def warm_up_kernels(estimated: VehicleParams, physics: SitlPhysicsConfig, gains: FlightControlGains,
                    rate_hz: float, truth: TruthSpec | None = None) -> float:
    """Fly a scratch vehicle through every setpoint kind; returns the seconds it took."""
    t0 = time.perf_counter()
    dt = 1.0 / rate_hz
    setpoints = [
        IdleSetpoint(),
        ActuatorSetpoint(controls=(0.01, -0.01, 0.0, 0.5)),
        ActuatorSetpoint(controls=(0.0, 0.0, 0.0, 1.0)),  # lift-off from the ground
        ActuatorSetpoint(controls=(0.0, 0.0, 0.0, 0.0)),  # and a touchdown
        RatesSetpoint(body_rates=(0.01, 0.0, 0.0), thrust=0.5),
        AttitudeSetpoint(q=(1.0, 0.0, 0.0, 0.0), thrust=0.5),
        AttitudeClimbSetpoint(q=(1.0, 0.0, 0.0, 0.0), climb_rate=0.0),
        PositionSetpoint(position=(0.0, 0.0, -5.0)),
        PositionSetpoint(position=None, velocity=(0.1, 0.0, 0.0), yaw_rate=0.1),
        LandSetpoint(),
    ]
    # on the ground, airborne near it (the sub-step-wise path with ground contact and crash checks) and
    # airborne higher up (one kernel call per period)
    for z0 in (0.0, -0.2, -5.0):
        vehicle = TruthVehicle(estimated, truth or TruthSpec(), physics)
        x0 = np.zeros(12)
        x0[2] = z0
        vehicle.spawn(x0)
        fc = FlightController(estimated, gains, rate_hz=rate_hz)
        for sp in setpoints:
            for _ in range(5):
                u = fc.update(dt, vehicle.measurement(), sp)
                vehicle.step(dt, u)
    return time.perf_counter() - t0
