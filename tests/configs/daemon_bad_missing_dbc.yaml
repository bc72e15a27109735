bus: {interface: virtual, channel: x}
dbc: /nonexistent/suspension.dbc
