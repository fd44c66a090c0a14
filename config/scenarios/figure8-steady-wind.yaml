# Beyond the paper, "constant disturbances", as air rather than a scripted force: a steady 2 m/s east wind from
# t = 0 acting through body-axis linear drag of 0.2 N s/m horizontally (0.4 N on a hovering vehicle, the
# light wind of `figure8-wind`, but varying with the vehicle's own velocity and attitude, as drag does).
description: "Figure-8 in a steady 2 m/s east wind through linear drag (0.2 N s/m)"
duration_s: 24.0
metrics: path
heading_deg: 0.0
truth:
  vehicle: paper
  mass_scale: 1.1
  inertia_scale: 1.1
  drag: {linear_n_s_m: [0.2, 0.2, 0.3]}
  wind: {mean_ned_m_s: [0.0, 2.0, 0.0]}
initial_state: {position_m: [0.0, 0.0, -1.0]}
reference: {type: figure8, amplitude_x_m: 1.0, amplitude_y_m: 0.5, period_s: 8.0, centre_m: [0.0, 0.0], z_m: -1.0}
