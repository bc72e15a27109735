bus: {interface: virtual, channel: x}
# a comment in another encoding: café
