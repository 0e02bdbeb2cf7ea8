"""The emulated ECUs of the bench and its vehicle plant (``python -m ecu_emulators``): engine ECU,
clutch actuator, EM inverter and plant, each a pure model with a thin bus adapter, registered in
:mod:`ecu_emulators.registry`. They never import the TCU (``tcu``)."""
