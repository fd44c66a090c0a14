# The nominal output-tracking controller of eq. 26 designed on the ESTIMATED parameters, no adaptation:
# u = u_hat + K_x(0) (x - x_hat) + K_r(0) r. The baseline the paper compares against ("a fixed controller").
type: mrac
description: "Nominal controller (eq. 26) on the estimated parameters, adaptation off"
adapt: false
poles: -2.0
# the same heading-aligned frame as recommended, so fixed differs from it only by adaptation
heading_frame: true
# Cancel eq. 5's rotational drift (inertial, rotor-gyroscopic, frame rotation) on the estimated parameters;
# thrust-torque plant only (behind a rate loop the autopilot does it).
drift_compensation: true
