# quad-sitl configuration (PX4 flavour). Every key is optional; unknown keys are errors.
# Override per run with flags (quad-sitl --help) or a copy of this file (--config FILE).
flavour: px4              # px4 | ardupilot (also --flavour)
system_id: 1              # MAVLink sysid of the vehicle; the autopilot is always component 1
vehicle: paper            # config/vehicles/NAME.yaml: the *estimated* parameters (a scenario scales the truth)
control_period_s: 0.004   # real-time tick: internal controllers at 250 Hz, streams scheduled on it
speed: 1.0                # real-time factor (--speed X)
allow_non_loopback: false # only 127.0.0.0/8 unless true
peer_timeout_s: 10.0      # forget a client this long after its last datagram
# MAVLink 2 signing (--signing-key FILE, --require-signing): a key file of 64 hex digits, mode 600
# (`quad-offboard keygen FILE`); with it every frame sent is signed and signed frames are checked;
# require_signing also rejects unsigned, wrongly signed and replayed frames (and says why)
signing_key_file: null
require_signing: false

# PX4 SITL's layout: offboard API link binds 14580 and sends to 14540, GCS link binds 18570 -> 14550.
# Both also reply to whoever talks to them. streams: MESSAGE: Hz (SET_MESSAGE_INTERVAL changes them).
links:
  offboard:
    bind: 127.0.0.1:14580
    remote: 127.0.0.1:14540
    streams:
      HEARTBEAT: 1
      SYS_STATUS: 1
      EXTENDED_SYS_STATE: 2
      ATTITUDE: 50
      ATTITUDE_QUATERNION: 50
      LOCAL_POSITION_NED: 50
      ODOMETRY: 50
      GLOBAL_POSITION_INT: 10
      HOME_POSITION: 0.5
      HIGHRES_IMU: 50
      ATTITUDE_TARGET: 10
      ACTUATOR_OUTPUT_STATUS: 10
      SYSTEM_TIME: 1
      GPS_RAW_INT: 5
      BATTERY_STATUS: 1
      ALTITUDE: 10
      VFR_HUD: 10
  gcs:
    bind: 127.0.0.1:18570
    remote: 127.0.0.1:14550
    streams:
      HEARTBEAT: 1
      SYS_STATUS: 1
      EXTENDED_SYS_STATE: 1
      ATTITUDE: 20
      LOCAL_POSITION_NED: 10
      GLOBAL_POSITION_INT: 5
      HOME_POSITION: 0.5
      ATTITUDE_TARGET: 2
      ACTUATOR_OUTPUT_STATUS: 2
      SYSTEM_TIME: 1
      GPS_RAW_INT: 1
      BATTERY_STATUS: 0.5
      ALTITUDE: 1
      VFR_HUD: 4

# docs/lockstep.md
lockstep:
  enabled: false          # or --lockstep
  period_s: 0.004         # T: simulated time per setpoint (whole microseconds, >= 1 ms)
  release_s: 2.0          # a silent controlling client is released after this (wall s)
  keepalive_s: 1.0        # heartbeat + tick burst re-sent this often while waiting (wall s)
  # spin_s: 0.002         # poll for the client's answer this long before sleeping (wall s); unset: 2 ms
                          # with two or more CPUs, else 0 (or --lockstep-spin S); docs/lockstep.md "Waiting"

# MAVLink parameters of the flavour by name (PARAM_SET changes them at run time), e.g.
#   COM_OF_LOSS_T: 1.0    offboard loss timeout (s)
#   COM_FAIL_ACT_T: 5.0   hold this long before the loss action
#   COM_OBL_RC_ACT: 4     loss action: 0 Position, 1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm
#   COM_DISARM_LAND: 2.0  auto-disarm after landing (s)
#   MPC_THR_HOVER: hover thrust of the position controller (default: the vehicle's m g / thrust_max)
params: {}

# Truth model (sitl/vehicle.py: SitlPhysicsConfig): physics_rate_hz, motor_tau_s, drag, wind, noise,
# latency_s, ground, home (lat_deg, lon_deg, alt_m), seed.
physics:
  physics_rate_hz: 1000.0
  motor_tau_s: 0.02
  home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}

# Gains of the internal PX4-like cascade (sitl/flight_control.py: FlightControlGains).
flight_control: {}
