bus: {interface: virtual, channel: x}
controller: {law: fuzzy-magic}
