"""Quadrotor physical parameters (paper §2, §4.1) as a dataclass loaded from YAML."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from quad_offboard.config import ConfigError, build_dataclass, load_yaml, resolve_config


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of the quadrotor model of eq. 1-5.

    Units are SI throughout. ``mass_kg`` is m, ``jx/jy/jz`` the diagonal of J, ``jr`` the rotor
    inertia J_r of the gyroscopic moment M_g = omega x J_r Omega_r, ``arm_length_m`` the distance d
    between each motor and the CG, ``c_f``/``c_m`` the thrust and drag coefficients of eq. 3
    (F_zi = c_f Omega_i^2, M_zi = c_m Omega_i^2).
    """

    name: str = "paper"
    g: float = 9.8
    mass_kg: float = 0.6
    jx: float = 0.02
    jy: float = 0.02
    jz: float = 0.05
    jr: float = 0.001
    arm_length_m: float = 0.2
    c_f: float = 3.0e-6
    c_m: float = 4.8e-8
    #: Rotor speed limits (rad/s); thrust and torques saturate through them (eq. 4).
    rotor_speed_min: float = 0.0
    rotor_speed_max: float = 1100.0

    def __post_init__(self) -> None:
        for f in ("g", "mass_kg", "jx", "jy", "jz", "arm_length_m", "c_f", "c_m", "rotor_speed_max"):
            if getattr(self, f) <= 0:
                raise ConfigError(f"{f}: must be positive, got {getattr(self, f)!r}")
        if self.jr < 0:
            raise ConfigError(f"jr: must be non-negative, got {self.jr!r}")
        if not 0 <= self.rotor_speed_min < self.rotor_speed_max:
            raise ConfigError("rotor_speed_min must be in [0, rotor_speed_max)")

    def scaled(self, mass_scale: float = 1.0, inertia_scale: float = 1.0) -> VehicleParams:
        """The same vehicle with m scaled by *mass_scale* and J (Jx, Jy, Jz) by *inertia_scale*.

        This is how the paper's §5 builds the "true" plant (110 % of the estimates).
        """
        return dataclasses.replace(
            self,
            mass_kg=self.mass_kg * mass_scale,
            jx=self.jx * inertia_scale,
            jy=self.jy * inertia_scale,
            jz=self.jz * inertia_scale,
        )

    # Actuator maxima used to normalise SET_ACTUATOR_CONTROL_TARGET group 0 (one definition for the
    # SITL and the app): thrust in [0, 1] -> |F_z| in [0, thrust_max_n]; torques in [-1, 1].
    @property
    def thrust_max_n(self) -> float:
        """Largest total thrust |F_z| (all four rotors at ``rotor_speed_max``), N."""
        return 4.0 * self.c_f * self.rotor_speed_max**2

    @property
    def roll_torque_max_nm(self) -> float:
        """Largest |M_x| (two rotors at maximum, two stopped), N m."""
        return 2.0 * self.c_f * self.arm_length_m * self.rotor_speed_max**2

    @property
    def pitch_torque_max_nm(self) -> float:
        """Largest |M_y|, N m (the X frame is symmetric)."""
        return self.roll_torque_max_nm

    @property
    def yaw_torque_max_nm(self) -> float:
        """Largest |M_z| (the two rotors of one spin direction at maximum), N m."""
        return 2.0 * self.c_m * self.rotor_speed_max**2

    @property
    def hover_thrust_n(self) -> float:
        """|F_z| at level hover, m g, N."""
        return self.mass_kg * self.g

    @property
    def hover_throttle(self) -> float:
        """Normalised thrust (0..1) at level hover."""
        return self.hover_thrust_n / self.thrust_max_n


def load_vehicle(name_or_path: str | Path = "paper") -> VehicleParams:
    """Load vehicle parameters from ``config/vehicles/NAME.yaml`` or a path."""
    path = resolve_config(name_or_path, "vehicles")
    data = load_yaml(path)
    try:
        return build_dataclass(VehicleParams, data, where=str(path))
    except ConfigError as exc:
        if str(path) in str(exc):
            raise
        raise ConfigError(f"{path}: {exc}") from exc
