bus: {interface: virtual, channel: x
realtime: [
