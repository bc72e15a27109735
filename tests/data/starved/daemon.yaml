# Daemon configuration of the starved fixture run.log.gz: recorded with
#   .venv/bin/python benchmarks/starved_log.py --out /tmp/starved --seed 4
# (affosmc bench run, AFFOSMC, road D, 20 km/h, 1 s pre-roll + 4.5 s, both processes on the loopback
# hub at 127.0.0.1, the daemon, the emulator or both stopped with SIGSTOP for 5..80 ms every 50..400 ms).
# replay reads it; the bus is never opened.
bus:
  interface: virtual
  channel: replay
controller:
  law: affosmc
supervision:
  sensor_timeout_periods: 10   # as affosmc bench runs the daemon over the TCP hub
