# The figure-8 in the air a vehicle meets: 2,000 random vehicles (seeded), each with its own steady wind
# (0-6 m/s from any direction) and Dryden gusts (sigma 0-1.5 m/s, scale lengths 30/30/5 m, through linear
# drag of 0.2 N s/m horizontally, as config/scenarios/figure8-gusts.yaml), rotor 1 losing up to 40 % of
# its thrust at 4 s, true mass and inertia 0.9-1.3 x the estimates and a start up to ~0.2 m off the path.
# Every preset flies the same 2,000 vehicles and gust streams.
description: "Figure-8, 2,000 random draws of wind, gusts, a weak rotor, mass, inertia and start offset"
scenarios: [figure8]
presets: [recommended, fixed, pid, paper]
samples: 2000
seed: 2026
environment:
  drag: {linear_n_s_m: [0.2, 0.2, 0.3]}
  gust_length_scale_m: [30.0, 30.0, 5.0]
  weak_rotor: 1
  efficiency_from_s: 4.0
axes:
  wind_speed_m_s: {uniform: [0.0, 6.0]}
  wind_direction_deg: {uniform: [0.0, 360.0]}
  gust_m_s: {uniform: [0.0, 1.5]}
  rotor_efficiency: {uniform: [0.6, 1.0]}
  mass_scale: {uniform: [0.9, 1.3]}
  inertia_scale: {uniform: [0.9, 1.3]}
  offset_north_m: {normal: [0.0, 0.1]}
  offset_east_m: {normal: [0.0, 0.1]}
success: {rms_error_max_m: 0.05, altitude_rms_max_m: 0.05}
maps:
  - {x: wind_speed_m_s, y: rotor_efficiency, bins: 8}
  - {x: gust_m_s, y: rotor_efficiency, bins: 8}
batch_size: 64
