# affosmc controller daemon: documented example for the bench (vcan0).
# Check it with `affosmc check-config config/daemon.example.yaml`; run it with
# `affosmc daemon --config config/daemon.example.yaml`. Every key is optional except
# bus.interface and bus.channel; the values shown are the defaults unless noted. A relative path
# (dbc, vehicle, controller.gains, diag.store, diag.secret_file, run.stats_file) is taken from the
# folder of this file, not from the current directory.

bus:                       # python-can bus: every key besides these two goes to can.Bus()
  interface: socketcan     # socketcan (car, vcan0), remote (python-can-remote hub), virtual (tests)
  channel: vcan0           # can0 on the car; ws://127.0.0.1:PORT/ for the remote hub
  receive_own_messages: false  # keep false: the daemon reads sensors and actuator status only
  # bitrate: 500000        # only for interfaces that set it (socketcan: set it with `ip link`)
  # can_filters: no: the daemon sets its own receive filters; state: only ACTIVE (the default)

dbc: null                  # DBC the frames are read from (null: the packaged dbc/suspension.dbc)
vehicle: null              # vehicle YAML of the nominal model (null: the packaged sedan)

controller:
  law: skyhook-adaptive    # default; or passive-soft, passive-medium, passive-hard, skyhook, sh-add, osmc, affosmc,
                           # osmc-adaptive, affosmc-adaptive
  gains:                   # any of these overrides the firmware default (null = default); or the path of a
                           # gains file as `affosmc tune` writes it (gains: tuned/osmc.yaml, docs/sweep.md)
    h_per_s: null          # 1/s, sliding surface slope, eq. (6)
    mu: null               # OSMC gain, eq. (14)
    delta_mps2: null       # m/s^2, chattering constant, eq. (14)
    k_max_kg: null         # kg, fuzzy gain at |e| >= e_scale
    k_min_kg: null         # kg, fuzzy gain at e = 0
    e_scale_mps2: null     # m/s^2, |e| of the outer fuzzy sets
    c_sky_nspm: null       # N s/m, skyhook coefficient at the wheel (skyhook, skyhook-adaptive)
    hold_n: null           # N, command hold at the piston
    hold_rel: null         # hold grows by this fraction of the RMS wanted piston force
    exc_knee_mps2: null    # m/s^2, wanted force x e^2/(e^2 + knee^2), e = body-band RMS acceleration
    policy: null           # 0: phi^-1 + hold, 1: model-predictive step scheduling (mpc_* gains)

supervision:
  sensor_timeout_periods: 3   # sample sets missed in a row before all corners go fail-safe
  recover_good_samples: 25    # E2E state machine: OK results in the window to become VALID (50 ms of frames)
  counter_max_gap: 2          # largest accepted alive-counter step (1 = no frame may be lost)
  accel_limit_mps2: 60.0      # |body acceleration| above this rejects the corner's sample
  stroke_min_m: -0.155        # damper stroke from curb ride height outside min..max rejects the
  stroke_max_m: 0.098         #   corner's sample (beyond the bump stops at every load)
  actuator_timeout_s: 0.1     # DamperStatus older than this: actual steps unknown
  e2e_window: null            # check results per message (and per corner) in the window; null = 25 + 7 = 32
  e2e_max_errors_valid: 14    # errors in the window a VALID message/corner tolerates (the 15th: INVALID)
  e2e_max_errors_invalid: 7   # errors in the window at most to become VALID again
  max_data_age_s: 0.02        # after a stall: no command from a sample set older than this
  speed_timeout_periods: 10   # VehicleMotion frames (20 ms) missed in a row before the vehicle speed is unknown
                              # (210 ms); the law then only loses its speed schedule

failsafe_step: 6           # step 0..8 of a corner in fail-safe (6 = medium-hard)

realtime:
  sched_fifo_priority: 0   # > 0: SCHED_FIFO at this priority (needs LimitRTPRIO or CAP_SYS_NICE)
  cpu_affinity: null       # e.g. [1]: pin the daemon to these CPUs
  gc_freeze: true          # gc.freeze() after warm-up and gc.disable() in the loop
  lock_memory: false       # mlockall(): needs LimitMEMLOCK=infinity or CAP_IPC_LOCK

logging:
  level: info              # debug, info, warning, error
  stats_interval_s: 5.0    # one stats line on stderr this often
  warn_interval_s: 10.0    # a repeated warning is logged at most this often

diag:                      # UDS diagnostics on ISO-TP (docs/diagnostics.md); needs the [diag] extra
  enabled: true
  store: null              # SQLite DTC memory and calibration history; null: $STATE_DIRECTORY/diag.sqlite,
                           # or in memory only (lost at exit) when not run by systemd
  secret_file: null        # SecurityAccess secret (mode 0600); null: $CREDENTIALS_DIRECTORY/diag-secret
  vin: ""                  # DID F190
  serial_number: ""        # DID F18C
  security_attempts: 3     # wrong keys before the lockout (kept across restarts)
  security_delay_s: 10.0   # lockout (restarts at power-on while the count is at the limit)
  confirm_threshold: 5     # failed monitor reports in a row (20 ms each) before a DTC is confirmed
  budget_us: 400.0         # diagnostic work per 2 ms sample period; the rest waits for the next one

run:
  duration_s: null         # stop after this long (tests and bench); null: until SIGTERM
  stats_file: null         # write the run statistics as JSON here at exit (folder made and checked at start)
