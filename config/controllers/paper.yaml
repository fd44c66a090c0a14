# The adaptive law exactly as printed (eq. 28-46, §4.2): gamma_i = |k_pi| (D(0) = K_p_hat), S(0) = I,
# L(0) = I, Gamma = Gamma_lambda = I, no bias entry, every entry of Theta adapts, the reference model
# starts at rest, no robust modification. F(s) = 1/(s+2)^4 (degree max l_i; the paper leaves f free).
# Integrated with the exact solution of the frozen-regressor gradient ODE over each period (see
# docs/controller.md): the printed law at 250 Hz, without the explicit-Euler blow-up.
type: mrac
description: "The paper's LDS-MRAC as printed (§3.3, §4.2)"
adapt: true
poles: -2.0
filter_pole: -2.0
gamma: hfg
theta_gain: 1.0
psi_gain: 1.0
lambda_gain: 1.0
psi_init: identity-S
bias: false
mask: full
reference_model_init: rest
integrator: exact
