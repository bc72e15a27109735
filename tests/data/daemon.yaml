# Daemon configuration of the recorded fixture bench-affosmc-20kmh.log (affosmc bench,
# road D, 20 km/h, 2.5 s after a 1 s pre-roll at rest, seed 1, loopback hub). replay reads it; the bus is never opened.
bus:
  interface: virtual
  channel: replay
controller:
  law: affosmc
