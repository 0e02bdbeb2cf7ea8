"""A rogue node for the multiprocess attack tests: run inside the private network namespace only.

``python udp_attacker.py malformed SECONDS``: for SECONDS, on group 239.74.163.2, every 10 ms: one frame of
each kind that is not valid CAN (an 11-bit id above 0x7FF, a DLC that is not the data's, a 64-byte classic
frame, a bit-rate switch on a classic frame), raw datagrams that are not a frame at all (random bytes, a
msgpack list, a frame's fields with wrong types), 20 seeded random frames (any id but the TCU's and its
inputs', random data, length, DLC and flags), a unicast datagram to the port; and after every ``INV_Status``
it hears, a ``HIL_Sync`` with a huge ``SimTick`` (E2E valid, freshness and authenticator guessed), as the
issue's attacker sent to keep the emulators' requests from timing out.

``python udp_attacker.py malformed SECONDS AFTER``: the same from the AFTER-th ``INV_Status`` it hears on.

``python udp_attacker.py syncs SECONDS``: after every ``HIL_Sync`` it hears (lockstep), five forged ones with
the next ``SimTick``. Prints what it sent as JSON on stdout.

``python udp_attacker.py record SECONDS FILE``: records every SecOC management frame it hears (freshness
challenges and syncs: authentic, sent by the nodes) to FILE, one ``id hex`` a line; no key needed.

``python udp_attacker.py replay SECONDS FILE RATE [live]``: plays the frames recorded in FILE again, RATE a
second, round and round; with ``live``, also every ``VEH_FvSync`` it hears meanwhile (this run's own).

``python udp_attacker.py forge SECONDS RATE ID[,ID...] [AFTER]``: RATE frames a second, round the ids, each in
its message's own format (a secured one: 12-byte FD, bit-rate switch) with a valid E2E CRC and a random
authenticator: the most a node without the key can make a receiver check (its CMAC); from the AFTER-th
``INV_Status`` it hears on (default 0: at once).

``python udp_attacker.py ask SECONDS PERIOD_MS``: not an attacker but a key holder (the demo keys): a TCU that
keeps losing track, asking every sender for its freshness every PERIOD_MS, as the bad frames of issue 24 made
the real one do: authentic challenges for the recorder to record.
"""
from __future__ import annotations

import json
import random
import socket
import sys
import time

import can
import msgpack

from dbc.bus import open_bus
from dbc.codec import Codec

GROUP, PORT = "239.74.163.2", 43113


def frame_datagram(**fields) -> bytes:
    base = {"timestamp": time.time(), "arbitration_id": 0, "is_extended_id": False, "is_remote_frame": False,
            "is_error_frame": False, "channel": None, "dlc": 0, "data": b"", "is_fd": False, "bitrate_switch": False,
            "error_state_indicator": False}
    base.update(fields)
    return msgpack.packb(base, use_bin_type=True)


def forged_sync(codec: Codec, rng: random.Random, tick: int, counter: int) -> bytes:
    pdu = codec.encode("HIL_Sync", {"SimTick": tick}, counter)
    return frame_datagram(arbitration_id=codec.by_name["HIL_Sync"].frame_id, dlc=12, is_fd=True, bitrate_switch=True,
                          data=pdu + rng.randbytes(4))


def record(seconds: float, path: str) -> int:
    codec = Codec()
    management = {s.frame_id for s in codec.by_name.values() if s.management}
    listen = open_bus({"interface": "udp_multicast", "channel": GROUP, "fd": True})
    n, end = 0, time.monotonic() + seconds
    with open(path, "a") as f:
        while time.monotonic() < end:
            try:
                msg = listen.recv(0.05)
            except can.CanOperationError:
                continue
            if msg is not None and msg.arbitration_id in management:
                f.write(f"{msg.arbitration_id} {bytes(msg.data).hex()}\n")
                n += 1
    listen.shutdown()
    print(json.dumps({"recorded": n}))
    return 0


def replay(seconds: float, path: str, rate: float, live: bool) -> int:
    codec = Codec()
    frames = [(int(i), bytes.fromhex(d)) for i, d in (line.split() for line in open(path) if line.strip())]
    veh_sync = codec.by_name["VEH_FvSync"].frame_id
    bus = open_bus({"interface": "udp_multicast", "channel": GROUP, "fd": True})
    sent, k, end = 0, 0, time.monotonic() + seconds
    due = time.monotonic()
    while time.monotonic() < end:
        try:
            msg = bus.recv(max(0.0, due - time.monotonic()))
        except can.CanOperationError:
            msg = None
        if live and msg is not None and msg.arbitration_id == veh_sync and len(frames) < 10000:
            frames.append((veh_sync, bytes(msg.data)))
        if time.monotonic() >= due and frames:
            fid, data = frames[k % len(frames)]
            bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False, is_fd=True, bitrate_switch=True))
            k, sent, due = k + 1, sent + 1, due + 1.0 / rate
    bus.shutdown()
    print(json.dumps({"replayed": sent, "distinct": len(frames)}))
    return 0


def forge(seconds: float, rate: float, ids: list[int], after: int = 0) -> int:
    codec = Codec()
    rng = random.Random(24)
    if after:
        listen = open_bus({"interface": "udp_multicast", "channel": GROUP, "fd": True})
        inv, heard = codec.by_name["INV_Status"].frame_id, 0
        while heard < after:
            try:
                msg = listen.recv(0.1)
            except can.CanOperationError:
                continue
            heard += msg is not None and msg.arbitration_id == inv
        listen.shutdown()
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # sends only: no receive load of its own
    out.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
    sent, end, due = 0, time.monotonic() + seconds, time.monotonic()
    while time.monotonic() < end:
        now = time.monotonic()
        if now < due:
            time.sleep(due - now)
            continue
        for _ in range(int((now - due) * rate) + 1):  # the frames due since (a sleep overslept)
            spec = codec.by_id[ids[sent % len(ids)]]
            values = {k: rng.uniform(*spec.limits[k]) for k in spec.payload}
            pdu = codec.encode(spec.name, values, sent & 0xF, strict=False)
            data = pdu + rng.randbytes(spec.length - len(pdu))
            out.sendto(frame_datagram(arbitration_id=spec.frame_id, dlc=len(data), data=data, is_fd=spec.is_fd,
                                      bitrate_switch=spec.brs), (GROUP, PORT))
            sent, due = sent + 1, due + 1.0 / rate
    print(json.dumps({"forged": sent}))
    return 0


def ask(seconds: float, period_ms: float) -> int:
    from dbc.secoc import KeyRing, SecOC

    codec = Codec()
    tcu = SecOC(codec, KeyRing.load(), "TCU", [], codec.received_by("TCU"))
    bus = open_bus({"interface": "udp_multicast", "channel": GROUP, "fd": True})
    n, end = 0, time.monotonic() + seconds
    while time.monotonic() < end:
        for fid, data in tcu.challenge(paced=False):
            bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False, is_fd=True, bitrate_switch=True))
            n += 1
        time.sleep(period_ms / 1000)
        while bus.recv(0) is not None:
            pass
    bus.shutdown()
    print(json.dumps({"asked": n}))
    return 0


def main(mode: str, seconds: float, after: int = 0) -> int:
    """Attack for ``seconds``, from the ``after``-th ``INV_Status`` heard on (0: at once)."""
    codec = Codec()
    rng = random.Random(11)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    out.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
    listen = open_bus({"interface": "udp_multicast", "channel": GROUP})
    sent: dict[str, int] = {}

    def send(kind: str, datagram: bytes, to=(GROUP, PORT)) -> None:
        out.sendto(datagram, to)
        sent[kind] = sent.get(kind, 0) + 1

    inv, sync = codec.by_name["INV_Status"].frame_id, codec.by_name["HIL_Sync"].frame_id
    shaft = codec.by_name["HIL_EngineShaft"].frame_id
    # fuzz on any id but the TCU's own and its inputs': a frame there is a masquerade or a bad input, and the
    # TCU rightly goes to SafeState (tests/test_attacks.py); here the launch must go on until the TCU is killed
    tcu = {s.frame_id for s in codec.by_name.values() if s.sender == "TCU" or "TCU" in s.receivers}
    fuzz_ids = sorted(set(codec.by_id) - tcu)
    counter, next_burst = 0, 0.0
    forged: set[bytes] = set()
    heard = 0
    while heard < after:  # the run under way: the nodes up, their freshness synced, the launch started
        try:
            msg = listen.recv(0.1)
        except can.CanOperationError:
            continue
        heard += msg is not None and msg.arbitration_id == inv
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            msg = listen.recv(0.002)
        except can.CanOperationError:
            continue
        now = time.monotonic()
        if mode == "malformed" and now >= next_burst:
            next_burst = now + 0.01
            send("bad_id", frame_datagram(arbitration_id=0x800, dlc=8, data=bytes(8)))
            send("dlc", frame_datagram(arbitration_id=shaft, dlc=8, data=bytes(3)))
            send("classic_64", frame_datagram(arbitration_id=shaft, dlc=64, data=bytes(64)))
            send("brs_classic", frame_datagram(arbitration_id=shaft, dlc=8, data=bytes(8), bitrate_switch=True))
            send("garbage", rng.randbytes(rng.randrange(1, 200)))
            send("not_a_map", msgpack.packb([1, 2, 3]))
            send("wrong_types", frame_datagram(arbitration_id="0x100", data=7))
            send("unicast", frame_datagram(arbitration_id=shaft, dlc=8, data=bytes(8)), ("127.0.0.1", PORT))
            for _ in range(20):  # fuzz: random frames, ids of the matrix and not, random flags and lengths
                data = rng.randbytes(rng.randrange(0, 65))
                fid = rng.choice([*fuzz_ids, rng.randrange(0, 0x1000)])
                if fid in tcu:
                    continue
                send("fuzz", frame_datagram(arbitration_id=fid,
                                            dlc=len(data) + rng.choice([0, 0, 0, 1, -1]), data=data,
                                            is_fd=rng.random() < 0.5, bitrate_switch=rng.random() < 0.3,
                                            is_extended_id=rng.random() < 0.1, is_remote_frame=rng.random() < 0.05))
        if msg is None:
            continue
        if mode == "malformed" and msg.arbitration_id == inv:
            counter = (counter + 1) & 0xF
            send("huge_simtick", forged_sync(codec, rng, 0xFFFF_0000 + sent.get("huge_simtick", 0) % 0xFFFF, counter))
        elif mode == "syncs" and msg.arbitration_id == sync and len(msg.data) == 12 and bytes(msg.data) not in forged:
            tick = int.from_bytes(bytes(msg.data[2:6]), "little")  # the real master's (its own it hears back too)
            counter = msg.data[1] & 0xF
            for i in range(5):  # 5 a tick: ~2000/s at the lockstep's pace across processes
                datagram = forged_sync(codec, rng, tick + 1, (counter + 1 + i) & 0xF)
                forged.add(msgpack.unpackb(datagram)["data"])
                send("next_tick", datagram)
    listen.shutdown()
    print(json.dumps(sent))
    return 0


if __name__ == "__main__":
    a = sys.argv[1:]
    if a[0] == "record":
        sys.exit(record(float(a[1]), a[2]))
    if a[0] == "replay":
        sys.exit(replay(float(a[1]), a[2], float(a[3]), a[4:] == ["live"]))
    if a[0] == "forge":
        sys.exit(forge(float(a[1]), float(a[2]), [int(x, 0) for x in a[3].split(",")], int(a[4]) if a[4:] else 0))
    if a[0] == "ask":
        sys.exit(ask(float(a[1]), float(a[2])))
    sys.exit(main(a[0], float(a[1]), int(a[2]) if len(a) > 2 else 0))
