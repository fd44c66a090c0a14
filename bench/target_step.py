"""Figures of the live-target generator in the in-process closed loop (docs/api.md).

The set-up of tests/test_targets.py::test_closed_loop_2m_step_no_overshoot: the nonlinear eq. 5 truth at
110 % mass and inertia (scenario ``hover`` without its initial offset), the ``recommended`` MRAC at 250 Hz,
a 2 m target step north at t = 0 and a 2 m step east set at t = 7 s while the reference is still moving.
Prints, per plant, the reference's peaks and the vehicle's overshoot past each target and tracking error.

    python bench/target_step.py
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from test_targets import LIMITS, _Retarget  # noqa: E402

from quad_offboard.control.factory import build_controller  # noqa: E402
from quad_offboard.scenario import InitialState, load_scenario  # noqa: E402
from quad_offboard.sim.closed_loop import SimConfig, simulate  # noqa: E402
from quad_offboard.trajectories.targets import TargetGenerator  # noqa: E402
from quad_offboard.vehicle.params import load_vehicle  # noqa: E402


def main() -> None:
    scenario = dataclasses.replace(load_scenario("hover"), initial_state=InitialState(), duration_s=14.0)
    for plant in ("thrust-torque", "rates"):
        gen = TargetGenerator((0.0, 0.0, 0.0), limits=LIMITS)
        first = gen.set_target((2.0, 0.0, 0.0))
        traj = _Retarget(gen, 7.0, (2.0, 2.0, 0.0))
        ctrl = build_controller("recommended", load_vehicle("paper"), plant_kind=plant)
        rec = simulate(scenario, ctrl, trajectory=traj, config=SimConfig(compiled_loop=False))
        err = np.linalg.norm(rec.y[:, 1:3] - rec.y_d[:, 1:3], axis=1)
        print(f"{plant}: first transfer {first:.2f} s; overshoot north {1e3 * (rec.x[:, 0].max() - 2.0):+.2f} mm, "
              f"east {1e3 * (rec.x[:, 1].max() - 2.0):+.2f} mm; max |y - y_d| {1e3 * err.max():.2f} mm; "
              f"final error {1e3 * np.hypot(rec.x[-1, 0] - 2.0, rec.x[-1, 1] - 2.0):.2f} mm; "
              f"max |dr| per tick {np.abs(np.diff(rec.r, axis=0)).max():.4f}")


if __name__ == "__main__":
    main()
