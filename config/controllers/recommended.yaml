# What we stand behind (docs/controller.md explains every line; bench/ablation.py measures each choice).
type: mrac
description: "LDS-MRAC with equalised adaptation rates, thrust bias, channel mask and projection"
adapt: true
# Reference model xi_m: altitude (s+3)^2, x/y (s+2.5)^4, heading (s+2)^2. With (s+2)^2 the reference
# model's own tail 4-5 s after a 1 m step is 0.85 mm on average, which leaves almost nothing of a
# 1 mm steady-state budget for adaptation transients. x/y at -2.5 rather than -2: the disturbance
# observer's compensation acts through the tilt, as fast as these poles; with -2 the figure8-gusts
# scenario kept 35 mm RMS against the pid baseline's 33 mm (20 mm at -2.5; bench/beyond_paper.py).
poles: [-3.0, -2.5, -2.5, -2.0]
# F(s) = f(0)/(s+5)^4: one scalar filter of degree max l_i, unit DC gain.
filter_pole: -5.0
filter_unit_dc: true
# gamma_i = 1/|k_pi| instead of |k_pi|: the effective adaptation rate gain * L^-1 K_p D is ~1 on every
# channel (the paper's choice gives k_pi^2: 2.5/s for altitude against 2.2e5/s for x and y).
gamma: inverse-hfg
# Psi(0) = L_hat^-1 K_p_hat = D S_hat: with this D, S(0) = I would make Psi(0) = D, off by k_pi^2.
psi_init: hfg
# 3 rather than 10 since the disturbance observer holds the constant disturbances: the faster gain then
# mostly learns the observer's transient after a step in the disturbance and unlearns it over ~10 s
# (figure8-wind: 7.8 mm RMS over the last 4 s with 10, 1.3 mm with 3).
theta_gain: 3.0
psi_gain: 1.0
lambda_gain: 1.0
regressor_scaling: nominal
# Constant entry in omega: the trim -m_hat g cannot hold the true mass; only the thrust bias adapts.
bias: true
bias_inputs: [0]
mask: nominal-support
reference_model_init: plant
integrator: exact
# Work in the heading-aligned frame (tilt about north/east, torques rotated back by the measured heading):
# valid at every heading and through turns; the design is the one at heading 0 (docs/controller.md).
heading_frame: true
# Cancel eq. 5's rotational drift (inertial, rotor-gyroscopic, frame rotation) on the estimated parameters;
# thrust-torque plant only (behind a rate loop the autopilot does it).
drift_compensation: true
# Disturbance observer (quad_offboard/control/disturbance.py): external force and roll/pitch torque
# estimated from the measured accelerations against the design model and cancelled (force through the
# tilt and the thrust, torque through M_x, M_y). Bandwidths in rad/s; 0 switches a part off.
dob_force_bandwidth: 15.0
dob_torque_bandwidth: 20.0
robust:
  sigma: 0.0
  dead_zone: 0.0
  theta_bound_rel: 1.0          # each adapted gain stays within +-100 % of its nominal value
  bias_bound: [3.0, 0.1, 0.1, 0.01]   # N, N m: |thrust bias| <= 3 N (half the hover thrust)
  psi_min_rel: 0.2              # Psi_ii keeps the sign of D and at least 20 % of its start
alarm_theta_rel: 0.5
