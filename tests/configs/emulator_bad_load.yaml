# expect: scenario.load_kg
bus: {interface: virtual, channel: test}
scenario:
  load_kg: 5000
