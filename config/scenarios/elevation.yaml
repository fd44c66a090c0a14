# Paper §5, "Elevation change": at rest at the origin, +1.0 m altitude at 1.0 s (z is down, so
# z_d = -1.0 m), a 2.0 N force along +z (down) at 6.0 s as a 0.1 s pulse. True m and J at 110 %.
description: "Paper §5 elevation change: 1 m climb at 1 s, 2 N downward force pulse (0.1 s) at 6 s"
duration_s: 12.0
metrics: step
heading_deg: 0.0
truth: {vehicle: paper, mass_scale: 1.1, inertia_scale: 1.1}
initial_state: {position_m: [0.0, 0.0, 0.0]}
reference: {type: step, t_step_s: 1.0, start_m: [0.0, 0.0, 0.0], end_m: [0.0, 0.0, -1.0]}
events:
  - {t_s: 6.0, kind: force_pulse, value: [0.0, 0.0, 2.0], duration_s: 0.1}
