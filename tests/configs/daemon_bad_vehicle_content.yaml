bus: {interface: virtual, channel: x}
vehicle: daemon_bad_wrong_type.yaml
