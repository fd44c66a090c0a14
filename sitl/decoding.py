"""The offboard setpoint messages read into :mod:`sitl.setpoints` (pure functions: a message and the
little state they need in, a setpoint out, or :class:`~sitl.setpoints.SetpointError` for one that cannot
be flown). The type_mask bits are read as PX4 reads them (docs/sitl.md, "Setpoints").
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.flavours import finite_all
from sitl.setpoints import ActuatorSetpoint, AttitudeSetpoint, PositionSetpoint, RatesSetpoint, Setpoint, SetpointError

M = mavlink
#: SET_ATTITUDE_TARGET type_mask bit 5 (ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET, not in every dialect)
THRUST_BODY_SET = 32
#: the highest position target accepted, NED z (m): home is on the ground
GROUND_MARGIN_M = 0.5


def attitude_thrust(msg: mavlink.MAVLink_message, last_thrust: float | None, hover_throttle: float) -> float:
    """SET_ATTITUDE_TARGET's thrust 0..1: bit 64 keeps the last one (hover if none yet), bit 5 takes
    -thrust_body[2], else the thrust field."""
    mask = int(msg.type_mask)
    if mask & M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
        return last_thrust if last_thrust is not None else hover_throttle
    if mask & THRUST_BODY_SET and getattr(msg, "thrust_body", None) is not None:
        tb = list(msg.thrust_body)
        if not finite_all(tb):
            raise SetpointError(f"thrust_body: values must be finite, got {tb}")
        return -tb[2]
    return msg.thrust


def attitude_setpoint(msg: mavlink.MAVLink_message, thrust: float) -> Setpoint:
    """SET_ATTITUDE_TARGET with its *thrust*: the attitude when bit 128 is clear (body rates, if bits 1
    and 2 are clear too, a feed-forward); body rates alone when bit 128 is set and bits 1, 2 clear (bit
    4: yaw rate 0)."""
    mask = int(msg.type_mask)
    use_att = not mask & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    use_rates = not mask & (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                            | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE)
    yaw_rate = 0.0 if mask & M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE else msg.body_yaw_rate
    rates = (msg.body_roll_rate, msg.body_pitch_rate, yaw_rate)
    if use_att:
        return AttitudeSetpoint(tuple(msg.q), thrust, rates if use_rates else None)
    if use_rates:
        return RatesSetpoint(rates, thrust)
    raise SetpointError(f"type_mask {mask}: ignores both the attitude and the body rates, nothing to fly")


def position_setpoint(msg: mavlink.MAVLink_message, here: np.ndarray | None, yaw: float) -> PositionSetpoint:
    """SET_POSITION_TARGET_LOCAL_NED: position and/or velocity as whole vectors, yaw or yaw rate; a
    BODY_NED target is turned into LOCAL_NED about the vehicle's position *here* and heading *yaw*
    (left as sent when *here* is None: no measurement yet)."""
    mask = int(msg.type_mask)
    frame = int(msg.coordinate_frame)
    if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED):
        raise SetpointError(f"coordinate_frame {frame}: only LOCAL_NED (1) and BODY_NED (8) are supported")
    pos_bits, vel_bits = mask & 0b111, mask & 0b111000
    if pos_bits not in (0, 0b111) or vel_bits not in (0, 0b111000):
        raise SetpointError(f"type_mask {mask}: position and velocity must be used or ignored as whole vectors")
    pos = None if pos_bits else (msg.x, msg.y, msg.z)
    vel = None if vel_bits else (msg.vx, msg.vy, msg.vz)
    target_yaw = None if mask & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE else msg.yaw
    yaw_rate = None if mask & M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else msg.yaw_rate
    if frame == M.MAV_FRAME_BODY_NED and here is not None:
        c, s = math.cos(yaw), math.sin(yaw)
        if pos is not None and finite_all(pos):
            pos = (here[0] + c * pos[0] - s * pos[1], here[1] + s * pos[0] + c * pos[1], here[2] + pos[2])
        if vel is not None and finite_all(vel):
            vel = (c * vel[0] - s * vel[1], s * vel[0] + c * vel[1], vel[2])
    if pos is None and vel is None:
        raise SetpointError(f"type_mask {mask}: needs a position or a velocity (accelerations only are "
                            "not supported)")
    if pos is not None and pos[2] > GROUND_MARGIN_M + 1e-9 and finite_all(pos):
        raise SetpointError(f"position z {pos[2]:.2f} m is below the ground (NED z down, home on the ground)")
    return PositionSetpoint(position=pos, velocity=vel, yaw=target_yaw, yaw_rate=yaw_rate)


def actuator_setpoint(msg: mavlink.MAVLink_message) -> ActuatorSetpoint:
    """SET_ACTUATOR_CONTROL_TARGET group 0: controls[0..3] normalised as docs/interfaces.md says."""
    if msg.group_mlx != 0:
        raise SetpointError(f"group_mlx {msg.group_mlx}: only group 0 is supported")
    if not finite_all(msg.controls):
        raise SetpointError(f"controls: values must be finite, got {list(msg.controls)}")
    return ActuatorSetpoint(tuple(msg.controls[:4]))
