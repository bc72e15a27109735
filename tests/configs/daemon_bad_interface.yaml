bus: {interface: flexray, channel: x}
