# Demo: a 2 m box one metre up at constant heading, joined by polynomials smooth to snap. (The
# design is linearised at heading_deg and A_t of eq. 11 depends on psi: flying far from the design
# heading is what the `heading` scenario is about, designed at the heading it flies.)
description: "2 m box at 1 m altitude through waypoints at constant heading"
duration_s: 24.0
metrics: path
heading_deg: 0.0
truth: {vehicle: paper, mass_scale: 1.1, inertia_scale: 1.1}
initial_state: {position_m: [0.0, 0.0, 0.0]}
reference:
  type: waypoints
  #        [x (N), y (E), z (down), psi (deg)]
  points: [[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [2.0, 0.0, -1.0, 0.0], [2.0, 2.0, -1.0, 0.0],
           [0.0, 2.0, -1.0, 0.0], [0.0, 0.0, -1.0, 0.0]]
  times_s: [1.0, 4.0, 8.0, 12.0, 16.0, 20.0]
