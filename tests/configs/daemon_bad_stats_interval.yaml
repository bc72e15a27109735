bus: {interface: virtual, channel: x}
logging: {stats_interval_s: 0}
