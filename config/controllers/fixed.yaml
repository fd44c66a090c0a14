# The nominal output-tracking controller of eq. 26 designed on the ESTIMATED parameters, no adaptation:
# u = u_hat + K_x(0) (x - x_hat) + K_r(0) r. The baseline the paper compares against ("a fixed controller").
type: mrac
description: "Nominal controller (eq. 26) on the estimated parameters, adaptation off"
adapt: false
poles: -2.0
