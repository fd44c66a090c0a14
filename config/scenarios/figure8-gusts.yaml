# Beyond the paper, "slowly varying disturbances": the figure-8 in a 1 m/s north wind with Dryden gusts (MIL-F-8785C
# light low-altitude turbulence: sigma_u = sigma_v = 1 m/s, sigma_w = 0.5 m/s, scale lengths 30/30/5 m),
# acting through linear drag of 0.2 N s/m horizontally. Gust stream from seed 1 (same gusts every run).
description: "Figure-8 in a 1 m/s wind with Dryden gusts (sigma 1 / 1 / 0.5 m/s) through linear drag"
duration_s: 24.0
metrics: path
heading_deg: 0.0
truth:
  vehicle: paper
  mass_scale: 1.1
  inertia_scale: 1.1
  drag: {linear_n_s_m: [0.2, 0.2, 0.3]}
  wind: {mean_ned_m_s: [1.0, 0.0, 0.0], gust_intensity_m_s: [1.0, 1.0, 0.5], gust_length_scale_m: [30.0, 30.0, 5.0]}
  seed: 1
initial_state: {position_m: [0.0, 0.0, -1.0]}
reference: {type: figure8, amplitude_x_m: 1.0, amplitude_y_m: 0.5, period_s: 8.0, centre_m: [0.0, 0.0], z_m: -1.0}
