"""The suspension bus: ``suspension.dbc`` and the codec/E2E layer both processes use.

- :mod:`affosmc.dbc.registry` owns the DBC names (messages, signals, data IDs, cycle times).
- :mod:`affosmc.dbc.e2e` is the AUTOSAR E2E profile-2 CRC and the receiver-side counter checker.
- :mod:`affosmc.dbc.codec` is the hot-path codec derived from the DBC at start-up.
- :mod:`affosmc.dbc.busload` computes the worst-case bus load (``affosmc busload``).
"""
