# expect: faults[0].kinds[1]
bus: {interface: virtual, channel: test}
faults:
  - {kind: garbage, rate_hz: 100, kinds: [error, confetti]}
