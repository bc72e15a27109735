bus: {interface: virtual, channel: x}
dbc: tests/configs/daemon_bad_dbc_content.dbc
