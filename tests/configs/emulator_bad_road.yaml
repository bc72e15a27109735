# expect: scenario.road
bus: {interface: virtual, channel: test}
scenario:
  road: F
