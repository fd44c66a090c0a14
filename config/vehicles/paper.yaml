# The quadrotor of the paper, §4.1 (estimated parameters). The paper gives g, m, J and J_r;
# arm length, c_f, c_m and the rotor-speed limits are plausible values for a 0.6 kg X quad
# (hover at ~700 rad/s per rotor, thrust-to-weight ~2.5).
name: paper
g: 9.8            # m/s^2
mass_kg: 0.6      # m
jx: 0.02          # kg m^2
jy: 0.02          # kg m^2
jz: 0.05          # kg m^2
jr: 0.001         # kg m^2, rotor inertia (gyroscopic term)
arm_length_m: 0.2 # d, motor to CG
c_f: 3.0e-6       # N / (rad/s)^2, thrust coefficient (eq. 3)
c_m: 4.8e-8       # N m / (rad/s)^2, drag-torque coefficient (eq. 3)
rotor_speed_min: 0.0     # rad/s
rotor_speed_max: 1100.0  # rad/s
