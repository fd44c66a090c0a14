# What we stand behind (docs/controller.md explains every line; bench/ablation.py measures each choice).
type: mrac
description: "LDS-MRAC with equalised adaptation rates, thrust bias, channel mask and projection"
adapt: true
# Reference model xi_m: altitude (s+3)^2, x/y (s+2)^4, heading (s+2)^2. With (s+2)^2 the reference
# model's own tail 4-5 s after a 1 m step is 0.85 mm on average, which leaves almost nothing of a
# 1 mm steady-state budget for adaptation transients.
poles: [-3.0, -2.0, -2.0, -2.0]
# F(s) = f(0)/(s+5)^4: one scalar filter of degree max l_i, unit DC gain.
filter_pole: -5.0
filter_unit_dc: true
# gamma_i = 1/|k_pi| instead of |k_pi|: the effective adaptation rate gain * L^-1 K_p D is ~1 on every
# channel (the paper's choice gives k_pi^2: 2.5/s for altitude against 2.2e5/s for x and y).
gamma: inverse-hfg
# Psi(0) = L_hat^-1 K_p_hat = D S_hat: with this D, S(0) = I would make Psi(0) = D, off by k_pi^2.
psi_init: hfg
theta_gain: 10.0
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
robust:
  sigma: 0.0
  dead_zone: 0.0
  theta_bound_rel: 1.0          # each adapted gain stays within +-100 % of its nominal value
  bias_bound: [3.0, 0.1, 0.1, 0.01]   # N, N m: |thrust bias| <= 3 N (half the hover thrust)
  psi_min_rel: 0.2              # Psi_ii keeps the sign of D and at least 20 % of its start
alarm_theta_rel: 0.5
