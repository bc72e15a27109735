bus: {interface: virtual, channel: x}
vehicle: tests/configs/daemon_bad_wrong_type.yaml
