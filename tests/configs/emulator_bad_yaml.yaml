# expect: emulator_bad_yaml.yaml:5
bus: {interface: virtual, channel: test}
scenario:
  road: [D
