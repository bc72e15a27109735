bus: {interface: virtual, channel: x}
controller: {law: active-skyhook}
