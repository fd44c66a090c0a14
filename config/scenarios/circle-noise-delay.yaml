# Beyond the paper: the paper's circle with what a real vehicle adds between the controller and the truth: the
# SITL's 20 ms motor lag, a 20 ms measurement delay (telemetry and link) and white sensor noise of an
# estimator fed by a good position source (2 mm, 1 cm/s, 0.1 deg, 0.3 deg/s gyro). Noise from seed 1.
description: "Paper circle with sensor noise, 20 ms motor lag and a 20 ms measurement delay"
duration_s: 20.0
metrics: path
heading_deg: 0.0
truth:
  vehicle: paper
  mass_scale: 1.1
  inertia_scale: 1.1
  motor_tau_s: 0.02
  delay_s: 0.02
  noise: {position_m: 0.002, velocity_m_s: 0.01, attitude_rad: 0.0017, gyro_rad_s: 0.005}
  seed: 1
initial_state: {position_m: [0.65, 0.15, 0.0]}
reference: {type: circle, radius_m: 0.5, period_s: 4.0, centre_m: [0.0, 0.0], z_m: 0.0, phase_deg: 0.0}
