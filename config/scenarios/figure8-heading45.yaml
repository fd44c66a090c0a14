# Beyond the paper, "the same performance at any design heading": the figure-8 designed and flown at a heading of
# 45 deg (K_p of eq. 11 is not diagonal there), 110 % plant. Expected: within 2x of `figure8` (heading 0).
description: "Figure-8 designed and flown at a heading of 45 deg"
duration_s: 24.0
metrics: path
heading_deg: 45.0
truth: {vehicle: paper, mass_scale: 1.1, inertia_scale: 1.1}
initial_state: {position_m: [0.0, 0.0, -1.0], attitude_deg: [0.0, 0.0, 45.0]}
reference: {type: figure8, amplitude_x_m: 1.0, amplitude_y_m: 0.5, period_s: 8.0, centre_m: [0.0, 0.0], z_m: -1.0}
