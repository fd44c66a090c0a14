"""The vehicle: parameters (YAML) and the equations of motion (eq. 1-16), shared by design, simulation and SITL."""

from quad_offboard.vehicle.dynamics import (
    INPUT_NAMES,
    N_INPUTS,
    N_STATES,
    OUTPUT_INDICES,
    OUTPUT_NAMES,
    STATE_NAMES,
    OperatingPoint,
    OutputMap,
    body_rates_to_euler_rates,
    dynamics,
    euler_rates_to_body_rates,
    hover_operating_point,
    inverse_motor_map,
    linearise,
    linearise_rate_plant,
    motor_map,
    motor_mixer_matrix,
    net_rotor_speed,
    numeric_jacobian,
    rate_plant_dynamics,
    rk4_step,
    rotation_matrix,
    trim_thrust,
)
from quad_offboard.vehicle.params import VehicleParams, load_vehicle

__all__ = [
    "INPUT_NAMES", "N_INPUTS", "N_STATES", "OUTPUT_INDICES", "OUTPUT_NAMES", "STATE_NAMES",
    "OperatingPoint", "OutputMap", "VehicleParams", "body_rates_to_euler_rates", "dynamics",
    "euler_rates_to_body_rates", "hover_operating_point", "inverse_motor_map", "linearise",
    "linearise_rate_plant", "load_vehicle", "motor_map", "motor_mixer_matrix", "net_rotor_speed",
    "numeric_jacobian", "rate_plant_dynamics", "rk4_step", "rotation_matrix", "trim_thrust",
]
