bus: {interface: virtual}
