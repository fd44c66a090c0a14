# Demo: a 2 m box one metre up, yawing 30 deg on the far side and back, joined by polynomials smooth
# to snap. (The nominal design is linearised at heading_deg; A_t of eq. 11 depends on psi, so large
# heading changes belong to the `heading` scenario, which designs at the heading it flies.)
description: "2 m box at 1 m altitude through waypoints, yawing 30 deg and back"
duration_s: 24.0
metrics: path
heading_deg: 0.0
truth: {vehicle: paper, mass_scale: 1.1, inertia_scale: 1.1}
initial_state: {position_m: [0.0, 0.0, 0.0]}
reference:
  type: waypoints
  #        [x (N), y (E), z (down), psi (deg)]
  points: [[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [2.0, 0.0, -1.0, 0.0], [2.0, 2.0, -1.0, 30.0],
           [0.0, 2.0, -1.0, 30.0], [0.0, 0.0, -1.0, 0.0]]
  times_s: [1.0, 4.0, 8.0, 12.0, 16.0, 20.0]
