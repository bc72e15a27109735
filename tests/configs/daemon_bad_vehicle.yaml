bus: {interface: virtual, channel: x}
vehicle: daemon_bad_yaml.yaml
