# Beyond the paper: the 2 m box of `waypoints` with a payload drop: the true mass falls to 80 % at 10 s (in the
# middle of the second leg), on the 110 % plant, the estimates staying nominal.
description: "2 m box at 1 m altitude, true mass stepping to 80 % at 10 s (payload drop)"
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
events:
  - {t_s: 10.0, kind: mass_step, value: [0.8]}
