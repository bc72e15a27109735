bus: {interface: virtual, channel: x}
dbc: tests/configs/daemon_bad_dbc_no_diag.dbc
