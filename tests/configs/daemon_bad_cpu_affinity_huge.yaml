bus: {interface: virtual, channel: x}
realtime: {cpu_affinity: [0, 10000000000000000000000000000000000000000]}
