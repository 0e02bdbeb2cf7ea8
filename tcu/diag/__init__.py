"""The TCU's diagnostics (issue 25): its fault memory (:mod:`tcu.diag.dtc`, fed by :mod:`tcu.diag.monitors`) and
its UDS server (:mod:`tcu.diag.uds`), on the generic memory, server and ISO-TP link of :mod:`dbc.diag`.
``docs/diagnostics.md`` is the user's view."""
