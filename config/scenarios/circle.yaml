# Paper §5, "Circular path": a loiter of 0.5 m radius about the origin, 4.0 s per lap, starting at
# rest with 0.15 m north and 0.15 m east error from the circle's start point (0.5, 0). 110 % plant.
description: "Paper §5 circle: 0.5 m radius, 4 s per lap, start at rest with 0.15 m N/E error"
duration_s: 20.0
metrics: path
heading_deg: 0.0
truth: {vehicle: paper, mass_scale: 1.1, inertia_scale: 1.1}
initial_state: {position_m: [0.65, 0.15, 0.0]}
reference: {type: circle, radius_m: 0.5, period_s: 4.0, centre_m: [0.0, 0.0], z_m: 0.0, phase_deg: 0.0}
