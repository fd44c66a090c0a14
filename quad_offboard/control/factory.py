"""Build a controller from a preset: ``build_controller("recommended", estimated_params)``.

A preset is a YAML file in ``config/controllers/`` (``paper``, ``recommended``, ``fixed``, ``pid``)
or a path. Its ``type`` selects the implementation: ``mrac`` (:class:`~quad_offboard.control.mrac.
MRACController`, keys of :class:`~quad_offboard.control.mrac.MRACConfig`) or ``pid`` (the PX4-style
cascade of :mod:`quad_offboard.control.pid`). Unknown keys raise :class:`~quad_offboard.config.ConfigError`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

import numpy as np

from quad_offboard.config import ConfigError, build_dataclass, load_yaml, resolve_config
from quad_offboard.control.base import Controller
from quad_offboard.control.mrac import MRACConfig, MRACController
from quad_offboard.design.plant import LinearPlant, quadrotor_plant, rate_plant
from quad_offboard.vehicle.dynamics import hover_operating_point
from quad_offboard.vehicle.params import VehicleParams

PlantKind = Literal["thrust-torque", "rates"]
CONTROLLER_TYPES = ("mrac", "pid")


def design_plant(estimated: VehicleParams, plant_kind: PlantKind = "thrust-torque",
                 heading_rad: float = 0.0) -> LinearPlant:
    """The linear design plant (eq. 9-16, or the rate plant) at hover with heading *heading_rad*."""
    if plant_kind == "thrust-torque":
        return quadrotor_plant(estimated, hover_operating_point(estimated, psi=heading_rad))
    if plant_kind == "rates":
        return rate_plant(estimated, psi=heading_rad)
    raise ConfigError(f"plant_kind must be 'thrust-torque' or 'rates', got {plant_kind!r}")


def load_preset(preset: str | Path) -> tuple[str, dict]:
    """(name, mapping) of a preset name or path; the mapping must carry ``type: mrac|pid``."""
    path = resolve_config(preset, "controllers")
    data = load_yaml(path)
    kind = data.get("type")
    if kind not in CONTROLLER_TYPES:
        raise ConfigError(f"{path}: type: must be one of {', '.join(CONTROLLER_TYPES)}, got {kind!r}")
    return path.stem, data


def mrac_config(data: dict, where: str = "controller") -> MRACConfig:
    """Validate a ``type: mrac`` mapping into :class:`MRACConfig` (unknown keys -> ConfigError)."""
    try:
        return build_dataclass(MRACConfig, data)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def build_controller(preset: str | Path, estimated: VehicleParams, *, plant_kind: PlantKind = "thrust-torque",
                     heading_rad: float = 0.0, rate_hz: float = 250.0, compiled: bool | None = None) -> Controller:
    """The controller of *preset* designed on the *estimated* vehicle parameters.

    *plant_kind* ``thrust-torque`` commands [F_z, M_x, M_y, M_z]; ``rates`` commands [F_z, p, q, r]
    (behind an autopilot's rate loop). The design operating point is hover at *heading_rad*; the
    controller steps at *rate_hz*.

    An ``mrac`` preset is returned as its compiled twin (:class:`~quad_offboard.control.fast.
    FastMRACController`, the same law in one compiled call per period) when *compiled* is True, or
    None and numba is available; otherwise (``compiled=False``, ``QUAD_OFFBOARD_NO_JIT=1`` or no
    numba) as the readable :class:`MRACController`. ``compiled=True`` without numba is an error.
    """
    name, data = load_preset(preset)
    where = str(resolve_config(preset, "controllers"))
    if data["type"] == "pid":
        from quad_offboard.control import pid

        try:
            return pid.build_from_config(data, estimated, plant_kind, heading_rad, rate_hz)
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from exc
    cfg = mrac_config(data, where)
    if cfg.heading_frame:
        # in the heading-aligned frame every heading is the design at heading 0 (A_t of eq. 11 seen in
        # that frame); the operating point keeps the scenario's heading as the origin of psi, so that a
        # vehicle flying at 45 deg does not carry a constant 0.79 rad in omega (it would enlarge m^2 of
        # eq. 41 and slow every channel's adaptation)
        plant = design_plant(estimated, plant_kind, 0.0)
        x_hat = np.array(plant.x_hat, dtype=float)
        x_hat[plant.state_names.index("psi")] = heading_rad
        plant = dataclasses.replace(plant, x_hat=x_hat)
    else:
        plant = design_plant(estimated, plant_kind, heading_rad)
    spec = MRACController(name, cfg, plant, rate_hz=rate_hz,
                          vehicle=estimated)
    from quad_offboard.jit import JIT_AVAILABLE, jit_disabled_reason

    if compiled is None:
        compiled = JIT_AVAILABLE
    if not compiled:
        return spec
    if not JIT_AVAILABLE:
        raise ConfigError(f"the compiled controller was asked for, but {jit_disabled_reason()}; "
                          "install numba (pip install numba) or use the plain path")
    from quad_offboard.control.fast import FastMRACController

    return FastMRACController(spec)
