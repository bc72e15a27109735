bus: {interface: virtual, channel: x}
controller: {gains: {gamma: 1.0}}
