bus: {interface: virtual, channel: x}
diag: {vin: WVWZZZ1JZXW00000012345}
