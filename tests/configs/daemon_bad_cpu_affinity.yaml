bus: {interface: virtual, channel: x}
realtime: {cpu_affinity: [0, -1]}
