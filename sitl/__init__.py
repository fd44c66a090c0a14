"""Bundled SITL: the paper's nonlinear quadrotor (eq. 1-5) behind a PX4-compatible MAVLink endpoint."""
