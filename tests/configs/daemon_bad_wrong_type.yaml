bus: {interface: virtual, channel: x}
supervision: {recover_good_samples: many}
