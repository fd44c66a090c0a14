# How far can the true mass and inertia be from the estimates the controllers were designed on? The paper's
# circle (§5) on a 41 x 41 grid of true/estimated mass and inertia, 0.5-2.0 each (the paper flies 1.1),
# every preset on the same 1,681 vehicles. No wind, no noise: the model error alone.
description: "Paper circle over true mass and inertia at 0.5-2.0 x the estimates (41 x 41), every preset"
scenarios: [circle]
presets: [recommended, fixed, pid, paper]
axes:
  mass_scale: {linspace: [0.5, 2.0, 41]}
  inertia_scale: {linspace: [0.5, 2.0, 41]}
success: {rms_error_max_m: 0.05, altitude_rms_max_m: 0.05}
maps:
  - {x: mass_scale, y: inertia_scale}
batch_size: 64
