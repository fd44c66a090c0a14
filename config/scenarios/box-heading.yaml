# Beyond the paper, "every heading, in flight": the 2 m box of `waypoints`, but the heading turns 90 deg per leg
# (0 -> 90 -> 180 -> 270 -> 360 deg, one full turn while translating), the design at heading 0. The
# heading follows the same snap-continuous waypoint polynomials as the position (psi is the 4th entry).
description: "2 m box at 1 m altitude, heading turning 90 deg per leg (design at heading 0)"
duration_s: 24.0
metrics: path
heading_deg: 0.0
truth: {vehicle: paper, mass_scale: 1.1, inertia_scale: 1.1}
initial_state: {position_m: [0.0, 0.0, 0.0]}
reference:
  type: waypoints
  #        [x (N), y (E), z (down), psi (deg)]
  points: [[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [2.0, 0.0, -1.0, 90.0], [2.0, 2.0, -1.0, 180.0],
           [0.0, 2.0, -1.0, 270.0], [0.0, 0.0, -1.0, 360.0]]
  times_s: [1.0, 4.0, 8.0, 12.0, 16.0, 20.0]
