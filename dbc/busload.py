"""``python -m dbc.busload``: the bus load of the matrix, from the DBC alone.

Each periodic message costs the time of its frame once per ``GenMsgCycleTime``; the frame's time
comes from its length on the wire (:meth:`dbc.codec.MessageSpec.wire`: with SecOC a secured message
is a CAN FD frame of its DBC length, without SecOC its authentic PDU, a classic frame) and the bit
rates of the DBC (``Baudrate``, the arbitration phase; ``BaudrateCANFD``, the data phase of a frame
with bit-rate switch ``CANFD_BRS``). Bits are counted as ISO 11898-1:2015 frames them, base format
(11-bit id):

* classic: 47 bits of frame and interframe space plus 8 per data byte, and worst-case stuffing of one
  bit per 4 after the first 5 of the 34 + 8n bits from SOF to the end of the data (Davis et al. 2007);
* CAN FD: at the arbitration rate SOF, id, RRS, IDE, FDF, res, BRS (17 bits) and, after the data
  phase, CRC delimiter, ACK slot and delimiter, EOF and interframe space (13 bits); at the data rate
  ESI and DLC (5), the data, the stuff count (4) and the CRC (17 bits up to 16 data bytes, 21 above)
  with its fixed stuff bits (one per 4 bits: 6 or 7); worst-case dynamic stuffing as for classic
  frames over the 22 + 8n bits from SOF to the end of the data, 4 of them in the arbitration part.

Event-driven messages (cycle time 0: the SecOC freshness challenge and syncs) are left out: they
are sent when a node joins, not periodically. ``HIL_Sync`` is counted in lockstep only. A diagnostic
tester's traffic (UDS on ISO-TP: the DBC's diagnostic messages, classic 8-byte frames padded) is counted as
the frames a second it makes (``diag_frames_per_s``): a tester polling at 10 Hz with TesterPresent and a
three-DID read alternated makes 30 (2 frames for the one, 4 for the other: request, first frame, flow
control, consecutive frame); the table gives it for one ECU (the TCU) and for every ECU the DBC gives a
diagnostic response (the TCU and the emulated ECM, clutch actuator, inverter and BMS), polled in turn.
"""
from __future__ import annotations

import argparse
import sys

from .codec import Codec, MessageSpec

__all__ = ["frame_bits", "frame_time_s", "bus_load", "bitrates", "TESTER_FRAMES_PER_S"]

#: the ISO-TP frames a second, both ways, of a tester polling one ECU at 10 Hz (module docstring)
TESTER_FRAMES_PER_S = 30.0


def frame_bits(length: int, fd: bool, worst: bool = True) -> tuple[int, int]:
    """``(arbitration-rate bits, data-rate bits)`` of one base-format frame of ``length`` data bytes
    (a classic frame is all at the arbitration rate: ``(bits, 0)``)."""
    if not fd:
        return 47 + 8 * length + ((34 + 8 * length - 1) // 4 if worst else 0), 0
    crc = 17 if length <= 16 else 21
    fixed_stuff = (4 + crc + 3) // 4
    nominal, data = 17 + 13, 5 + 8 * length + 4 + crc + fixed_stuff
    if worst:
        dynamic = (22 + 8 * length - 1) // 4
        nominal += 4
        data += dynamic - 4
    return nominal, data


def frame_time_s(length: int, fd: bool, brs: bool, nominal_bps: float, data_bps: float, worst: bool = True) -> float:
    """Time on the bus of one frame (with its interframe space), s."""
    n, d = frame_bits(length, fd, worst)
    return n / nominal_bps + d / (data_bps if fd and brs else nominal_bps)


def bitrates(codec: Codec) -> tuple[float, float]:
    """``(arbitration, data phase)`` bit rates of the DBC (``Baudrate``, ``BaudrateCANFD``), bit/s."""
    attrs = codec.db.dbc.attributes if codec.db.dbc else {}
    nominal = float(attrs["Baudrate"].value) if "Baudrate" in attrs else 500_000.0
    data = float(attrs["BaudrateCANFD"].value) if "BaudrateCANFD" in attrs else nominal
    return nominal, data


def _periodic(codec: Codec, lockstep: bool) -> list[MessageSpec]:
    return [s for s in codec.by_name.values() if s.cycle_time_s > 0 and (lockstep or s.name != "HIL_Sync")]


def bus_load(codec: Codec, secoc: bool = True, lockstep: bool = True, worst: bool = True,
             nominal_bps: float | None = None, data_bps: float | None = None, diag_frames_per_s: float = 0.0) -> float:
    """The fraction of the bus time the periodic messages take (1.0 = saturated), and a tester's.

    :param secoc: secured messages as CAN FD frames with their SecOC trailer (else their PDU, classic).
    :param lockstep: count ``HIL_Sync`` (sent in lockstep only).
    :param worst: worst-case bit stuffing (else none).
    :param nominal_bps, data_bps: bit rates; default the DBC's.
    :param diag_frames_per_s: a diagnostic tester's ISO-TP frames a second, both ways (the DBC's diagnostic
        messages' frame each).
    """
    n0, d0 = bitrates(codec)
    nominal_bps, data_bps = nominal_bps or n0, data_bps or d0
    total = 0.0
    for s in _periodic(codec, lockstep):
        length, fd = s.wire(secoc)
        total += frame_time_s(length, fd, s.brs, nominal_bps, data_bps, worst) / s.cycle_time_s
    if diag_frames_per_s:
        diag = next(s for s in codec.by_name.values() if s.diag is not None)
        length, fd = diag.wire(secoc)
        total += frame_time_s(length, fd, diag.brs, nominal_bps, data_bps, worst) * diag_frames_per_s
    return total


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dbc.busload", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.parse_args(argv)
    codec = Codec()
    nominal, data = bitrates(codec)
    print(f"bus load of the matrix, arbitration {nominal / 1e3:g} kbit/s, FD data phase {data / 1e6:g} Mbit/s "
          f"(worst-case stuffing / none):")
    rows = [("SecOC on, lockstep", True, True, data), ("SecOC on, real time", True, False, data),
            ("SecOC on, FD data phase at the arbitration rate", True, True, nominal),
            ("SecOC off (--no-secoc), lockstep", False, True, data), ("SecOC off, real time", False, False, data)]
    for label, secoc, lockstep, d in rows:
        worst, none = (bus_load(codec, secoc, lockstep, w, nominal, d) for w in (True, False))
        print(f"  {label:50s} {100 * worst:5.1f} % / {100 * none:5.1f} %")
    ecus = sorted(s.sender for s in codec.by_name.values() if s.diag == "Response")
    for label, n in (("SecOC on, real time, a tester polling at 10 Hz", 1),
                     (f"  ... polling each of the {len(ecus)} ECUs that answer", len(ecus))):
        worst, none = (bus_load(codec, True, False, w, nominal, data, diag_frames_per_s=TESTER_FRAMES_PER_S * n)
                       for w in (True, False))
        print(f"  {label:50s} {100 * worst:5.1f} % / {100 * none:5.1f} %")
    print(f"  (the ECUs that answer a tester: {', '.join(ecus)}; {TESTER_FRAMES_PER_S:g} ISO-TP frames a second "
          f"each, both ways)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
