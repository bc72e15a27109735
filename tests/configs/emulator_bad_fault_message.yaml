# expect: faults[1].message
bus: {interface: virtual, channel: test}
faults:
  - {kind: drop, message: SensorAccel, start_s: 1.0, duration_s: 0.05}
  - {kind: drop, message: DamperCommand, start_s: 2.0}
