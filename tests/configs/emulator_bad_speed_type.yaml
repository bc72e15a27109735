# expect: scenario.speed_kmh
bus: {interface: virtual, channel: test}
scenario:
  speed_kmh: fast
