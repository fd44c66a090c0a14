# "Adapts to many operating points" (2): the paper's circle flown at psi = 90 deg, where A_t of
# eq. 11 (and so the design) changes; the design is done at heading_deg.
description: "Paper circle flown at a heading of 90 deg (design at psi = 90 deg)"
duration_s: 20.0
metrics: path
heading_deg: 90.0
truth: {vehicle: paper, mass_scale: 1.1, inertia_scale: 1.1}
initial_state: {position_m: [0.65, 0.15, 0.0], attitude_deg: [0.0, 0.0, 90.0]}
reference: {type: circle, radius_m: 0.5, period_s: 4.0, centre_m: [0.0, 0.0], z_m: 0.0, heading_deg: 90.0}
