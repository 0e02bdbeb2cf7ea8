"""Malformed ISO-TP against the running TCU (issue 25): wrong sequence numbers, oversized first frames, flow-control
abuse and garbage on the diagnostic ids, all through a lockstep launch. The TCU (``tcu --lockstep``, its own loop,
in this process) never crashes, never overruns its 10 ms step in CPU time (its own counter, ``RtStats``), sends
the very command frames it sends without the attack, answers a proper tester afterwards and keeps its fault
memory in ``--state``."""
from __future__ import annotations

import json
import re
import threading
import uuid

import can
import pytest

import tcu.__main__ as tcu_main
from dbc.bus import open_bus
from dbc.codec import Codec
from dbc.secoc import KeyRing
from ecu_emulators.params import load_vehicle
from ecu_emulators.registry import NODE_NAMES
from ecu_emulators.runner import build_nodes, run_lockstep
from ecu_emulators.scenario import get_scenario
from hil_bench.diag import LockstepTester
from tcu.diag.dtc import load_dtc_table

CODEC = Codec()
TICKS = 300
PHYS, FUNC, RESP = 0x7E1, 0x7DF, 0x7E9


class Attacker:
    """Sends malformed ISO-TP every tick from 0.1 s to 2.7 s (it counts the plant's VEH_Speeds frames)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.ticks = 0
        self.sent = 0

    def _send(self, fid: int, data: bytes, fd: bool = False) -> None:
        self.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False, is_fd=fd))
        self.sent += 1

    def poll(self) -> int:
        n = 0
        while (msg := self.bus.recv(0.0)) is not None:
            n += 1
            if msg.arbitration_id == 0x300:
                self.ticks += 1
                if 10 <= self.ticks <= 270:
                    self._attack(self.ticks % 8)
        return n

    def _attack(self, kind: int) -> None:
        s = self._send
        if kind == 0:  # a first frame of 20 bytes, then consecutive frames with wrong sequence numbers
            s(PHYS, b"\x10\x14\x22\xf1\x87\xf1\x89\xf1")
            s(PHYS, b"\x22" + b"\xf1" * 7)
            s(PHYS, b"\x20" + b"\xf1" * 7)
            s(PHYS, b"\x2f" + b"\xf1" * 7)
        elif kind == 1:  # oversized first frames: 4095 bytes, and the escape form of 4 GB, then a run of CFs
            s(PHYS, b"\x1f\xff\x22\xf1\x87\x00\x00\x00")
            s(PHYS, b"\x10\x00\xff\xff\xff\xff\x22\xf1")
            for sn in range(1, 6):
                s(PHYS, bytes((0x20 | sn,)) + b"\xaa" * 7)
        elif kind == 2:  # a multi-frame response asked for (F190: 20 bytes), and its flow control abused
            s(PHYS, b"\x03\x22\xf1\x90\xcc\xcc\xcc\xcc")
            s(PHYS, b"\x31\x00\x00\xcc\xcc\xcc\xcc\xcc")  # FC WAIT (WFTmax 0: ends the transfer)
            s(PHYS, b"\x31\x00\x00\xcc\xcc\xcc\xcc\xcc")
            s(PHYS, b"\x32\x00\x00\xcc\xcc\xcc\xcc\xcc")  # FC overflow
        elif kind == 3:  # flow control with the slowest STmin and block size 1, an invalid flow status, no transfer
            s(PHYS, b"\x03\x22\xf1\x87\xcc\xcc\xcc\xcc")
            s(PHYS, b"\x30\x01\x7f\xcc\xcc\xcc\xcc\xcc")
            s(PHYS, b"\x3f\xff\xff\xcc\xcc\xcc\xcc\xcc")
            s(PHYS, b"\x30\x00\xf9\xcc\xcc\xcc\xcc\xcc")
        elif kind == 4:  # garbage: unknown PCI types, empty frames, a single frame longer than classic CAN allows
            for pci in (0x40, 0x7f, 0xff):
                s(PHYS, bytes((pci,)) + b"\x00" * 7)
            s(PHYS, b"")
            s(PHYS, b"\x0f\x3e\x00\xcc\xcc\xcc\xcc\xcc")
            s(PHYS, b"\x00\x3e\x00\xcc\xcc\xcc\xcc\xcc")
        elif kind == 5:  # CAN FD on the diagnostic ids, a first frame on the functional id, a short FF
            s(PHYS, b"\x00\x3e" + b"\x00" * 62, fd=True)
            s(FUNC, b"\x10\x10\x3e\x00\x00\x00\x00\x00")
            s(FUNC, b"\x21" + b"\x00" * 7)
            s(PHYS, b"\x10")
        elif kind == 6:  # a flood of consecutive frames with no transfer, and of single-frame requests
            for sn in range(16):
                s(PHYS, bytes((0x20 | sn,)) + b"\x55" * 7)
            for _ in range(4):
                s(PHYS, b"\x02\x3e\x00\xcc\xcc\xcc\xcc\xcc")
        else:  # a frame on the TCU's own response id (another node answering as the TCU)
            s(RESP, b"\x02\x7e\x00\xcc\xcc\xcc\xcc\xcc")


@pytest.mark.slow
def test_malformed_isotp_never_crashes_or_delays_the_tcu(capfd, tmp_path):
    results = {}
    for attacked in (False, True):
        ch = f"isotp-{uuid.uuid4().hex}"
        cfg = {"interface": "inproc", "channel": ch, "preserve_timestamps": True, "fd": True}
        buses: list[can.BusABC] = []

        def new_bus(_n=None, cfg=cfg):
            buses.append(open_bus(cfg))
            return buses[-1]

        nodes = build_nodes(NODE_NAMES, load_vehicle(), get_scenario("paper-2"), new_bus, CODEC, (), KeyRing.load())
        frames: list[tuple[int, bytes]] = []

        class Recorder:
            bus = new_bus()

            def poll(self) -> int:
                n = 0
                while (m := self.bus.recv(0.0)) is not None:
                    n += 1
                    if m.arbitration_id in (0x100, 0x101, 0x102):  # the TCU's commands, authentic PDU
                        frames.append((m.arbitration_id, bytes(m.data[:8])))
                return n

        attacker = Attacker(new_bus())
        good = LockstepTester(new_bus(), CODEC, [(2.85, b"\x22\xf1\x90"), (2.9, b"\x3e\x00")])
        recorder = Recorder()
        extra = [recorder, good] + ([attacker] if attacked else [])
        errors: list[BaseException] = []

        def emulators():
            try:
                run_lockstep(nodes, TICKS * 0.01, extra=extra)
            except BaseException as exc:
                errors.append(exc)

        th = threading.Thread(target=emulators, daemon=True)
        th.start()
        state = tmp_path / f"state-{attacked}.json"
        rc = tcu_main.main(["-i", "inproc", "-c", ch, "--lockstep", "--mode", "hev", "--theta-0", "210",
                            "--max-steps", str(TICKS), "--state", str(state)])
        th.join(30)
        recorder.poll()  # the safe command the TCU leaves on the bus when it stops, after the last tick
        for b in buses:
            b.shutdown()
        err = capfd.readouterr().err
        assert rc == 0 and not errors, (errors, err)
        # the lockstep line ("not paced by the wall clock", the master fast) or the real-time one (a master as slow
        # as real time on a loaded machine): both give the overruns in CPU time and the step's CPU time
        m = [re.search(p, err) for p in (r"tcu: (\d+) ticks", r"\(?(\d+) (?:overruns )?in CPU time",
                                         r"task CPU p50/p99/max \d+/\d+/(\d+) us")]
        assert all(m), err
        ticks, cpu_overruns, step_max_us = (int(x.group(1)) for x in m)
        assert ticks == TICKS and cpu_overruns == 0, err  # no step of the TCU's own took longer than its period
        if attacked:
            d = re.search(r"tcu: diagnostics: (\d+) frames in, \d+ out, \d+ UDS requests; ISO-TP errors: (.*); "
                          r"longest turn (\d+) us CPU", err)
            assert d, err
            for kind in ("WrongSequenceNumberError", "FrameTooLongError", "UnexpectedConsecutiveFrameError"):
                assert kind in d.group(2), err
            # a diagnostic frame handled between two steps delays the next by its turn at most: both fit the period
            assert step_max_us + int(d.group(3)) < 10_000, err
            print(f"\nunder malformed ISO-TP: {d.group(0)}; step CPU max {step_max_us} us, {cpu_overruns} overruns")
        assert "SafeState" not in err, err
        (_, _, vin), (_, _, present) = good.responses
        assert vin == b"\x62\xf1\x90MHEVHILBENCH00001" and present == b"\x7e\x00"  # a proper tester, afterwards
        # its fault memory kept for the next key cycle: every test completed and passed, the attack or not
        saved = json.loads(state.read_text())
        assert saved["version"] == 3 and len(saved["dtcs"]) == len(load_dtc_table().dtcs)
        assert {d["status"] for d in saved["dtcs"].values()} == {0}, saved["dtcs"]
        results[attacked] = frames
        if attacked:
            assert attacker.sent > 1000
    assert len(results[True]) == 3 * (TICKS + 1)  # a step each tick, and the safe command at its end
    assert results[True] == results[False]  # the same command frames, step by step
