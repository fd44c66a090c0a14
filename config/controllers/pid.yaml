# The baseline a user would otherwise fly: a PX4-style cascade (position P -> velocity PID with
# velocity/acceleration feed-forward -> thrust vector and attitude -> attitude P -> rate PID), tuned
# for the paper's 0.6 kg vehicle at 250 Hz. Outer gains are physical (1/s, 1/s^2), rate gains PX4's; see quad_offboard/control/pid.py.
type: pid
description: "PX4-style cascade PID (position P, velocity PID, attitude P, rate PID)"
position_p: [1.5, 1.5, 2.0]        # 1/s          (PX4 MPC_XY_P / MPC_Z_P)
velocity_p: [4.0, 4.0, 6.0]        # 1/s          (MPC_XY_VEL_P_ACC / MPC_Z_VEL_P_ACC)
velocity_i: [1.0, 1.0, 3.0]        # 1/s^2        (MPC_XY_VEL_I_ACC / MPC_Z_VEL_I_ACC)
velocity_d: [0.0, 0.0, 0.0]
velocity_integral_limit: 6.0       # m/s^2 (covers a +40 % mass error)
velocity_max: [5.0, 5.0, 3.0]      # m/s
feedforward: true
tilt_max_deg: 35.0                 # MPC_TILTMAX_AIR
thrust_min_fraction: 0.05
thrust_max_fraction: 0.9
attitude_p: [8.0, 8.0, 2.0]        # 1/s          (MC_ROLL_P / MC_PITCH_P / MC_YAW_P)
body_rate_max: [3.5, 3.5, 2.0]     # rad/s
# rate gains: PX4 units, normalised torque per rad/s (MC_*RATE_P/I/D); on the paper's vehicle 30 (rad/s^2)/(rad/s)
# roll/pitch and 6 yaw (K = accel gain x J / torque_max; quad_offboard/control/px4/rate_control.py)
rate_p: [0.4132, 0.4132, 2.583]
rate_i: [0.4132, 0.4132, 0.4304]   # 1/s (zero at -ki/kp next to the slow pole: no overshoot)
rate_d: [0.0, 0.0, 0.0]
rate_integral_limit: 0.3           # normalised torque (MC_RR_INT_LIM)
torque_limit_fraction: [0.6, 0.6, 0.5]   # of the vehicle's roll/pitch/yaw torque maxima
