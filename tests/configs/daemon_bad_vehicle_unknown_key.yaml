bus: {interface: virtual, channel: x}
vehicle: tests/configs/vehicle_bad_misspelled_section.yaml
