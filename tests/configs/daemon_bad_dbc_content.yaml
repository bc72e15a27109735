bus: {interface: virtual, channel: x}
dbc: daemon_bad_dbc_content.dbc
