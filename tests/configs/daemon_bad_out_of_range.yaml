bus: {interface: virtual, channel: x}
failsafe_step: 9
