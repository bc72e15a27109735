# expect: scenario.sped_kmh
bus: {interface: virtual, channel: test}
scenario:
  sped_kmh: 20
