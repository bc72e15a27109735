bus: {interface: virtual, channel: x}
dbc: daemon_bad_dbc_no_diag.dbc
