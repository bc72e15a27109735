bus: {interface: virtual, channel: x}
controller: {gains: {mu: -5}}
