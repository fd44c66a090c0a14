# Paper §5 elevation change with the 2.0 N downward force applied at 6.0 s and left on.
description: "Paper §5 elevation change with a persistent 2 N downward force from 6 s"
duration_s: 14.0
metrics: step
heading_deg: 0.0
truth: {vehicle: paper, mass_scale: 1.1, inertia_scale: 1.1}
initial_state: {position_m: [0.0, 0.0, 0.0]}
reference: {type: step, t_step_s: 1.0, start_m: [0.0, 0.0, 0.0], end_m: [0.0, 0.0, -1.0]}
events:
  - {t_s: 6.0, kind: force_step, value: [0.0, 0.0, 2.0]}
