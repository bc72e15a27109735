# expect: vehicle
bus: {interface: virtual, channel: test}
vehicle: vehicle_bad_misspelled_section.yaml
