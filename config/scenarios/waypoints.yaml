# Demo: a 2 m box one metre up with a yaw at each corner, joined by polynomials smooth to snap.
description: "2 m box at 1 m altitude through waypoints, turning 90 deg at each corner"
duration_s: 24.0
metrics: path
heading_deg: 0.0
truth: {vehicle: paper, mass_scale: 1.1, inertia_scale: 1.1}
initial_state: {position_m: [0.0, 0.0, 0.0]}
reference:
  type: waypoints
  #        [x (N), y (E), z (down), psi (deg)]
  points: [[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [2.0, 0.0, -1.0, 0.0], [2.0, 2.0, -1.0, 90.0],
           [0.0, 2.0, -1.0, 180.0], [0.0, 0.0, -1.0, 270.0]]
  times_s: [1.0, 4.0, 8.0, 12.0, 16.0, 20.0]
