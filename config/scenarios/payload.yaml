# "Adapts to many operating points" (1): the paper's circle with the true mass stepping +30 % at
# 10 s (a payload picked up in flight); the controller's estimates stay at the nominal values.
description: "Circle with the true mass stepping +30 % at 10 s"
duration_s: 25.0
metrics: path
heading_deg: 0.0
truth: {vehicle: paper, mass_scale: 1.1, inertia_scale: 1.1}
initial_state: {position_m: [0.65, 0.15, 0.0]}
reference: {type: circle, radius_m: 0.5, period_s: 4.0, centre_m: [0.0, 0.0], z_m: 0.0}
events:
  - {t_s: 10.0, kind: mass_step, value: [1.3]}
