"""The communication matrix of the launch HIL bench and the helpers every node shares.

``dbc/`` is the ground floor of the project: it imports neither ``tcu`` nor
``ecu_emulators``. It holds the DBC file (:data:`DBC_PATH`), the codec with AUTOSAR
E2E profile 2 protection (:mod:`dbc.codec`), the bus options (:mod:`dbc.bus`) and the
typed parameter files (:mod:`dbc.config`).
"""
from importlib.resources import files

DBC_PATH = files(__name__) / "launch_hil.dbc"
