# expect: vehicle
bus: {interface: virtual, channel: test}
vehicle: tests/configs/vehicle_bad_misspelled_section.yaml
