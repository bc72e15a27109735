# Daemon configuration of the recorded fixture bench-affosmc-20kmh.log (affosmc bench
# --controller affosmc --speed 20 --duration 4.5: road D, 20 km/h, 4.5 s after a 1 s pre-roll at
# rest, seed 1, loopback hub; re-recorded with VehicleMotion on the bus: it replays command for command).
# replay reads it; the bus is never opened.
bus:
  interface: virtual
  channel: replay
controller:
  law: affosmc
supervision:
  sensor_timeout_periods: 10   # as affosmc bench runs the daemon over the TCP hub
