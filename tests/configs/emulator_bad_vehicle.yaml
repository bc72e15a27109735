# expect: vehicle
bus: {interface: virtual, channel: test}
vehicle: vehicle_bad_no_wheelbase.yaml
