# Beyond the paper, "constant disturbances": the figure-8 with a steady 0.4 N horizontal force (north) from 4 s
# and left on: a light wind as a force, the vehicle cannot escape it. Expected: back under 5 mm RMS
# within 8 s of the event (the last 4 s of this 24 s run are 16-20 s after it).
description: "Figure-8 with a steady 0.4 N horizontal (north) force from 4 s"
duration_s: 24.0
metrics: path
heading_deg: 0.0
truth: {vehicle: paper, mass_scale: 1.1, inertia_scale: 1.1}
initial_state: {position_m: [0.0, 0.0, -1.0]}
reference: {type: figure8, amplitude_x_m: 1.0, amplitude_y_m: 0.5, period_s: 8.0, centre_m: [0.0, 0.0], z_m: -1.0}
events:
  - {t_s: 4.0, kind: force_step, value: [0.4, 0.0, 0.0]}
