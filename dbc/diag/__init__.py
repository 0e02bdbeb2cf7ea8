"""Diagnostics every node of the bench shares (issue 25): a fault memory with the ISO 14229-1 status bits
(:mod:`dbc.diag.dtc`), a UDS server's services (:mod:`dbc.diag.uds`) and its ISO-TP link on the bus
(:mod:`dbc.diag.link`, ``can-isotp``). The TCU (:mod:`tcu.diag`) and the emulators (:mod:`ecu_emulators.diag`)
each add their DIDs, their DTC table and their monitors. ``docs/diagnostics.md`` is the user's view."""
