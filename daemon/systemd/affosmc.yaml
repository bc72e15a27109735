# /etc/affosmc/affosmc.yaml: the controller daemon on a car (can0).
# See config/daemon.example.yaml for every key; check with `affosmc check-config FILE`.
bus:
  interface: socketcan
  channel: can0            # bring it up first: ip link set can0 up type can bitrate 500000
controller:
  law: skyhook-adaptive   # the grid's winner (issue #10); affosmc is the paper's law
supervision:
  sensor_timeout_periods: 3
  recover_good_samples: 25
  speed_timeout_periods: 10   # VehicleMotion (20 ms) frames missed before the speed is unknown (210 ms)
failsafe_step: 6
realtime:
  sched_fifo_priority: 50  # granted by the unit's LimitRTPRIO=50
  cpu_affinity: null
  gc_freeze: true
  lock_memory: true        # granted by the unit's LimitMEMLOCK=infinity
logging:
  level: info
  stats_interval_s: 60.0
  warn_interval_s: 30.0
diag:
  store: null              # $STATE_DIRECTORY/diag.sqlite (StateDirectory=affosmc)
  secret_file: null        # $CREDENTIALS_DIRECTORY/diag-secret (LoadCredential= in the unit)
  vin: ""                  # F190, the vehicle identification number
  serial_number: ""        # F18C
run:
  stats_file: /run/affosmc/stats.json   # RuntimeDirectory=affosmc
