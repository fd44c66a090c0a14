# Demo: hold the origin after starting 0.3 m off in every axis and 10 deg off in heading.
description: "Hover at the origin from a 0.3 m / 10 deg initial offset"
duration_s: 10.0
metrics: path
heading_deg: 0.0
truth: {vehicle: paper, mass_scale: 1.1, inertia_scale: 1.1}
initial_state: {position_m: [0.3, -0.3, 0.3], attitude_deg: [0.0, 0.0, 10.0]}
reference: {type: hover, position_m: [0.0, 0.0, 0.0], heading_deg: 0.0}
