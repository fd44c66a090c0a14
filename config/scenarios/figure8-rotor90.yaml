# Beyond the paper, "constant disturbances": rotor 1 drops to 90 % efficiency at 4 s (a tired motor, or a CG
# offset): a constant roll/pitch/yaw torque and a thrust loss no trim term covers. Expected: back under
# 5 mm RMS within 8 s of the event, altitude RMS under 5 mm.
description: "Figure-8 with rotor 1 at 90 % efficiency from 4 s"
duration_s: 24.0
metrics: path
heading_deg: 0.0
truth: {vehicle: paper, mass_scale: 1.1, inertia_scale: 1.1}
initial_state: {position_m: [0.0, 0.0, -1.0]}
reference: {type: figure8, amplitude_x_m: 1.0, amplitude_y_m: 0.5, period_s: 8.0, centre_m: [0.0, 0.0], z_m: -1.0}
events:
  - {t_s: 4.0, kind: motor_efficiency, value: [1, 0.9]}
