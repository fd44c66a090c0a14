# quad-offboard fly: defaults (command-line flags override these). See docs/fly.md.
controller: recommended     # preset under config/controllers/
vehicle: paper              # estimated parameters the controller is designed on
output: thrust-torque       # thrust-torque (SET_ACTUATOR_CONTROL_TARGET) | rates (SET_ATTITUDE_TARGET)
autopilot: auto             # auto (from the heartbeat) | px4 | ardupilot
rate_hz: 250.0              # controller rate
telemetry_hz: 250.0         # LOCAL_POSITION_NED and ATTITUDE intervals requested
heading: scenario           # operating-point heading: the scenario's heading_deg, or current
prearm_stream_s: 1.0        # safe setpoints streamed before OFFBOARD is requested
end_action: land            # after the scenario: hold | land (then disarm)
disarm_after_land: true
land_timeout_s: 60.0
connect_timeout_s: 15.0
confirm_timeout_s: 3.0
# delay compensation: the state the command will meet, predicted over the measured TIMESYNC round trip
# with the commands in flight (auto: in real time once the round trip exceeds delay_compensation_min_ms)
delay_compensation: auto
delay_compensation_min_ms: 5.0
takeoff:
  ground_altitude_m: 0.3
  tolerance_m: 0.1
  settle_speed_m_s: 0.1
  timeout_s: 30.0
safety:
  telemetry_timeout_s: 0.3
  geofence_half_extent_m: [10.0, 10.0]   # north, east about the scenario origin
  altitude_min_m: 1.0                    # above home, enforced while the scenario is flown
  altitude_max_m: 40.0
  tilt_max_deg: 35.0
  theta_dev_max: null
  on_telemetry_loss: land
  on_geofence: hold
  on_tilt: hold
  on_nonfinite: hold
  on_adaptation_alarm: warn
limits:
  thrust_min: 0.0
  thrust_max: 1.0
  body_rate_max_rad_s: [3.8, 3.8, 3.5]
