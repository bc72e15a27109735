bus: {interface: virtual, channel: x}
controller: {gains: {delta_mps2: 0}}
