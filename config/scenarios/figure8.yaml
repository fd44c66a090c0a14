# Demo: a 1:2 Lissajous figure-8, 2 m x 1 m, 8 s per figure, one metre above the origin.
description: "Figure-8 (Lissajous 1:2), 2 m x 1 m, 8 s per figure"
duration_s: 24.0
metrics: path
heading_deg: 0.0
truth: {vehicle: paper, mass_scale: 1.1, inertia_scale: 1.1}
initial_state: {position_m: [0.0, 0.0, -1.0]}
reference: {type: figure8, amplitude_x_m: 1.0, amplitude_y_m: 0.5, period_s: 8.0, centre_m: [0.0, 0.0], z_m: -1.0}
