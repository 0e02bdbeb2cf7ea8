"""The emulated ECUs' diagnostics (issue 25): each emulator that has diagnostic ids in the DBC (the ECM, the clutch
actuator, the EM inverter, the BMS) answers a tester with the generic UDS server of :mod:`dbc.diag.uds` over the
ISO-TP link of :mod:`dbc.diag.link`, and keeps a fault memory (:mod:`dbc.diag.dtc`) of its own fault bits.

Its DTCs are the rows of ``ecu_emulators/data/dtcs.toml`` whose monitor ``fault_bit:MESSAGE.SIGNAL`` names a
message it sends (the DBC's sender): each frame of that message it puts on the bus is a report, a failure with
the bit set, a pass with it clear. The bit is the one on the bus: the model's (the BMS's latched fault) or what
an injected fault made of it (``--fault stuck:INV_Status.InverterFault,value=1``: the ECU's own diagnosis
failing, which on a real ECU sets its DTC too). An operation cycle is the emulator's process (or an ECUReset);
there is no snapshot record and no state file.

Services (:mod:`dbc.diag.uds`): DiagnosticSessionControl, TesterPresent, ECUReset, ReadDataByIdentifier of
:data:`dbc.diag.uds.IDENTIFICATION` (F187 part number, F189 software version, F18C serial number),
ReadDTCInformation 0x01, 0x02, 0x04 (the DTC and its status: no snapshot stored), 0x06,
ClearDiagnosticInformation, ControlDTCSetting. Nothing is ever refused as busy.

With no tester on the bus the emulator pays a set look-up a frame received (its diagnostic ids) and a frame sent
(its fault bits' messages), the bit's comparison, and the fault memory's one comparison a tick once every test
completed; nothing of ISO-TP runs.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Callable, Mapping

import can

from dbc.codec import Codec
from dbc.config import ConfigError
from dbc.diag.dtc import DtcTable, FaultMemory, load_dtc_table
from dbc.diag.link import DiagLink
from dbc.diag.uds import IDENTIFICATION, UdsServer, encode_ascii, software_version

__all__ = ["DEFAULT_DTC_TABLE", "MONITOR_KINDS", "EmulatorDiag", "emulator_dtc_table", "identity"]

DEFAULT_DTC_TABLE = Path(__file__).parent / "data" / "dtcs.toml"
MONITOR_KINDS = ("fault_bit",)


def identity(node: str) -> dict[int, str]:
    """The identification DIDs of emulated DBC node ``node`` (F187 part number, F189 software version, F18C
    serial number)."""
    short = {"EM_INV": "INV", "CLUTCH_ACT": "CLU"}.get(node, node)
    return {0xF187: f"MHEV-{short}-EMU-01", 0xF189: software_version(), 0xF18C: f"HIL-{short}-0000001"}


def _fault_bit(monitor: str) -> tuple[str, str]:
    """(MESSAGE, SIGNAL) of a monitor ``fault_bit:MESSAGE.SIGNAL`` (SIGNAL empty when it has none)."""
    message, _, signal = monitor.partition(":")[2].partition(".")
    return message, signal


def emulator_dtc_table(codec: Codec, path: str | Path = DEFAULT_DTC_TABLE) -> DtcTable:
    """The emulators' DTC table, each monitor's ``MESSAGE.SIGNAL`` checked against the DBC.

    :raises ConfigError: naming the file and the monitor (a message or signal not in the DBC, a message no
        emulator sends), or what :func:`dbc.diag.dtc.load_dtc_table` refuses.
    """
    table = load_dtc_table(path, MONITOR_KINDS)
    for d in table.dtcs:
        message, signal = _fault_bit(d.monitor)
        spec = codec.by_name.get(message)
        if spec is None or signal not in spec.payload or spec.sender in ("TCU", "Vector__XXX"):
            raise ConfigError(f"{path}: monitor {d.monitor!r}: expected fault_bit:MESSAGE.SIGNAL with a payload "
                              f"signal of a message an emulator sends ({codec.path})")
    return table


class EmulatorDiag:
    """The diagnostics of one emulated node: its fault memory, UDS server and ISO-TP link.

    :param node: its DBC node name.
    :param send: puts a classic CAN frame on the bus; ``clock``: the node's clock, s.
    :raises KeyError: the DBC gives ``node`` no diagnostic ids.
    """

    def __init__(self, codec: Codec, node: str, send: Callable[[can.Message], None], clock: Callable[[], float],
                 table: DtcTable | None = None) -> None:
        table = table if table is not None else emulator_dtc_table(codec)
        own = tuple(d for d in table.dtcs if codec.by_name[_fault_bit(d.monitor)[0]].sender == node)
        self.memory = FaultMemory(replace(table, dtcs=own))
        self.memory.start_cycle()
        #: the fault bits it reports on, by message: ((signal, monitor), ...)
        self.bits: dict[str, tuple[tuple[str, str], ...]] = {}
        for d in own:
            message, signal = _fault_bit(d.monitor)
            self.bits[message] = (*self.bits.get(message, ()), (signal, d.monitor))
        ident = identity(node)
        self.uds = UdsServer(self.memory, IDENTIFICATION, lambda did, v: encode_ascii(v), ident.__getitem__)
        self.link = DiagLink.for_node(codec, node, self.uds, send, clock)
        self._failing: list[str] = []
        self._ran: list[str] = []

    def sent(self, message: str, values: Mapping[str, float]) -> None:
        """``message`` went on the bus with ``values`` (its fault bits as sent): a report of each of its bits."""
        for signal, monitor in self.bits[message]:
            self._ran.append(monitor)
            if values[signal] >= 0.5:
                self._failing.append(monitor)

    def end_of_tick(self) -> None:
        """This tick's reports to the fault memory (nothing when no message with a fault bit was sent)."""
        if self._ran:
            ran = self._ran
            self.memory.report(self._failing, lambda: ran)
            self._failing, self._ran = [], []
