"""The TCU's diagnostics (issue 25): its fault memory (:mod:`tcu.diag.dtc`, fed by :mod:`tcu.diag.monitors`) and
a UDS server (:mod:`tcu.diag.uds`) on ISO-TP (:mod:`tcu.diag.link`). ``docs/diagnostics.md`` is the user's view."""
