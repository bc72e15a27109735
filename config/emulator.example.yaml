# affosmc emulator: the vehicle, its sensors and the four stepper actuators on a CAN bus.
# Run:   affosmc emulator --config config/emulator.example.yaml
# Check: every key below is optional except bus.interface and bus.channel; an unknown key,
# a wrong type or a value out of range stops the emulator with exit status 78 and one line
# naming the key. docs/emulator.md explains the tick and every key.
# A relative path (vehicle, trace_file) is taken from the folder of this file.

bus:                         # python-can Bus(**bus): any python-can interface and its kwargs
  interface: socketcan       # bench: socketcan on vcan0; without kernel CAN: remote (python-can-remote)
  channel: vcan0             # e.g. ws://127.0.0.1:54701/ for interface: remote
  # can_filters: [{can_id: 0x110, can_mask: 0x7FF}]   # kernel filter: only DamperCommand

vehicle: null                # vehicle YAML; null = the packaged affosmc/base/vehicle.yaml

scenario:                    # same meaning and defaults as `affosmc sim`
  road: D                    # ISO 8608 class A..E, bump or pothole
  speed_kmh: 10.0            # 1..200 km/h
  duration_s: 60.0           # simulated (= wall-clock) seconds; the emulator exits 0 after it
  seed: 1                    # road and sensor noise; same seed = same samples as `affosmc sim`
  load_kg: 1800.0            # plant's total mass: the vehicle's curb .. load.max_total_mass_kg (1410..2000 kg)
  damper_deviation: -0.10    # plant dampers' force factor minus one (-0.1 = 10 % weak)
  friction_n: 75.0           # dry friction per damper at the piston, N

stepper:                     # overrides of the vehicle file's stepper section
  timeout_s: null            # no valid command for this long -> fail-safe step (vehicle: 0.05 s)
  failsafe_step: null        # 0..8 (vehicle: 4)
  counter_max_gap: 2         # largest accepted DamperCommand counter step (1 = none may be lost)

truth: true                  # send EmuTruth (heave/roll/pitch acceleration) at 25 Hz
trace_file: null             # e.g. run/emu.npz: ground-truth trace + run.json summary next to it

start_delay_s: 0.0           # send sensor frames of the car at rest this long before the run
wait_for_daemon: false       # then hold the scenario clock until the first valid DamperCommand
wait_timeout_s: 30.0         # ... or this long, whichever comes first
late_tolerance_s: 0.0005     # a tick starting later than this after its deadline counts as late
catch_up_factor: 4.0         # after a stall, late ticks run at most this many times real time

realtime:
  sched_fifo_priority: 0     # 1..99: SCHED_FIFO (needs CAP_SYS_NICE; refused -> warning, normal scheduling)

faults: []                   # fault injection at the bus edge; see docs/emulator.md
# faults:
#   - {kind: drop, message: SensorAccel, start_s: 10.0, duration_s: 0.05}
#   - {kind: bad_crc, message: SensorStroke, start_s: 12.0, duration_s: 0.02}
#   - {kind: counter_freeze, message: SensorAccel, start_s: 14.0, duration_s: 0.02}
#   - {kind: counter_jump, message: SensorStroke, start_s: 16.0, duration_s: 0.002, jump: 5}
#   - {kind: implausible, message: SensorAccel, signal: BodyAccelFL, start_s: 18.0, duration_s: 0.1}
#   - {kind: wrong_dlc, message: SensorAccel, start_s: 20.0, duration_s: 0.01, dlc: 7}
#   - {kind: silence, start_s: 25.0, duration_s: 0.5}
#   - {kind: garbage, rate_hz: 200, kinds: [random_id, own_id, error, remote, extended], seed: 3}
