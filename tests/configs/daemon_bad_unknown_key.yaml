bus: {interface: virtual, channel: x}
supervison: {}
