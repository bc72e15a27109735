bus: {interface: virtual, channel: x}
vehicle: vehicle_bad_misspelled_section.yaml
