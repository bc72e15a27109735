# expect: faults[0].rate_hz
bus: {interface: virtual, channel: test}
faults:
  - {kind: bad_crc, message: SensorStroke, rate_hz: 10}
