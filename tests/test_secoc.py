"""SecOC profile 1 (dbc/secoc.py): the frames are cantools' SecOC frames, freshness only increases, the sync
protocol opens no replay window when a sender or a receiver restarts, key files are checked."""
from __future__ import annotations

import subprocess
import sys

import can
import pytest
from cantools.autosar.secoc import apply_authenticator
from cantools.database.can import Message
from cantools.database.can.formats.arxml.message_specifics import AutosarMessageSpecifics
from cantools.database.can.formats.arxml.secoc_properties import AutosarSecOCProperties
from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.codec import Codec, Receiver, Transmitter
from dbc.config import ConfigError
from dbc.node import BusNode
from dbc.secoc import DEMO_KEY_FILE, KeyRing, SecOC, freshness_candidate

CODEC = Codec()
KEYS = KeyRing.load()
SECURED = [s for s in CODEC.by_name.values() if s.secoc is not None]


def cantools_message(spec) -> Message:
    """The message as cantools' SecOC functions want it: with the ARXML-only properties a DBC lacks."""
    full = CODEC.db.get_message_by_name(spec.name)
    sec = spec.secoc
    autosar = AutosarMessageSpecifics()
    autosar._secoc = AutosarSecOCProperties("CMAC/AES-128", "counter", sec.payload_length, sec.data_id,
                                            sec.auth_tx_bits, sec.fv_bits, sec.fv_tx_bits)
    return Message(frame_id=full.frame_id, name=full.name, length=full.length, signals=full.signals,
                   autosar_specifics=autosar, is_fd=full.is_fd)


def cmac_of(key: bytes):
    def authenticator(dbmsg, data: bytes, freshness: int) -> bytes:
        c = cmac.CMAC(algorithms.AES(key))
        c.update(data)
        return c.finalize()
    return authenticator


@settings(max_examples=60, deadline=None)
@given(spec=st.sampled_from(SECURED), data=st.data(), fv=st.integers(0, 2**64 - 1))
def test_secured_frames_are_cantools_secoc_profile_1_frames(spec, data, fv):
    values = {s: data.draw(st.floats(*spec.limits[s])) for s in spec.payload}
    pdu = CODEC.encode(spec.name, values, counter=data.draw(st.integers(0, 15)), strict=False)
    sender = SecOC(CODEC, KEYS, spec.sender, [spec], [])
    sender.tx_fv[spec.name] = fv - 1
    ours = sender.protect(spec.name, pdu)
    # cantools fills the trailer of a frame-sized buffer: the PDU and room for it
    theirs = apply_authenticator(pdu + bytes(4), cantools_message(spec), cmac_of(KEYS.key(spec.name, spec.secoc.key_id)), fv)
    assert ours == bytes(theirs) and len(ours) == spec.length == 12


@given(last=st.integers(0, 2**63), step=st.integers(1, 256))
def test_the_freshness_value_is_rebuilt_from_its_8_bits_up_to_256_frames_ahead(last, step):
    assert freshness_candidate(last, (last + step) & 0xFF, 8) == last + step


def pair(name: str = "TCU_MotorRequest", start: int = 1_000_000):
    spec = CODEC.by_name[name]
    tx = Transmitter(CODEC, [name], SecOC(CODEC, KEYS, spec.sender, [spec], [], clock_us=lambda: start))
    rx_layer = SecOC(CODEC, KEYS, "EM_INV", [], [spec])
    return spec, tx, Receiver(CODEC, [name], secoc=rx_layer), rx_layer


def sync(sender: Transmitter, receiver: SecOC, nonce: int) -> list[str]:
    return [receiver.on_sync(fid, data) for fid, data in sender.secoc.sync_frames(nonce)]


def request(tx, torque: float) -> tuple[int, bytes]:
    return tx.encode("TCU_MotorRequest", {"MotorTorqueRequest": torque, "MotorEnable": 1})


def test_a_receiver_takes_nothing_before_its_sync_then_only_fresh_authentic_frames():
    spec, tx, rx, layer = pair()
    fid, first = request(tx, 10.0)
    assert rx.check(fid, first, is_fd=True) is None and rx.counts.unsynced == 1
    assert rx.consecutive_bad["TCU_MotorRequest"] == 0  # "no freshness yet" is no data, not a failure
    layer.challenge(paced=False)
    assert sync(tx, layer, layer.nonces[-1]) == ["ok"]
    fid, second = request(tx, 20.0)
    assert rx.check(fid, second, is_fd=True)[1]["MotorTorqueRequest"] == pytest.approx(20.0)
    assert rx.check(fid, second, is_fd=True) is None and rx.counts.repeat == 1  # the same frame again: a re-send
    assert rx.check(fid, first, is_fd=True) is None and rx.counts.auth == 1  # an older one: a replay
    forged = bytearray(request(tx, 140.0)[1])
    forged[9] ^= 0x01
    assert rx.check(fid, bytes(forged), is_fd=True) is None and rx.counts.auth == 2
    # a frame lost on the way is no harm: the next one still authenticates (its FV is rebuilt from 8 bits)
    request(tx, 30.0)
    assert rx.check(fid, request(tx, 40.0)[1], is_fd=True)[1]["MotorTorqueRequest"] == pytest.approx(40.0)


def test_a_receiver_with_another_key_rejects_the_syncs_and_so_every_frame():
    spec, tx, _, _ = pair()
    wrong = SecOC(CODEC, KeyRing({"TCU": bytes(16)}), "EM_INV", [], [spec])
    wrong.challenge(paced=False)
    assert sync(tx, wrong, wrong.nonces[-1]) == ["auth"]
    assert wrong.verify("TCU_MotorRequest", request(tx, 10.0)[1], 8) == "unsynced"
    wrong.rx_fv["TCU_MotorRequest"] = tx.secoc.tx_fv["TCU_MotorRequest"]  # even told the right freshness
    assert wrong.verify("TCU_MotorRequest", request(tx, 10.0)[1], 8) == "auth"


def test_a_restarted_sender_is_taken_again_and_its_old_frames_stay_rejected():
    spec, tx, rx, layer = pair(start=1_000_000)
    layer.challenge(paced=False)
    sync(tx, layer, layer.nonces[-1])
    fid = spec.frame_id
    old = [request(tx, 140.0)[1] for _ in range(5)]
    assert all(rx.check(fid, f, is_fd=True) for f in old)
    # the TCU is killed and started again: its freshness starts at the wall clock (in us), above every old value
    restarted = Transmitter(CODEC, ["TCU_MotorRequest"], SecOC(CODEC, KEYS, "TCU", [spec], [], clock_us=lambda: 9_000_000))
    assert rx.check(fid, request(restarted, 5.0)[1], is_fd=True) is None and rx.counts.auth == 1  # not yet announced
    assert sync(restarted, layer, 0) == ["ok"]  # its start-up announcement: taken by a receiver that kept its state
    # authentic and fresh now; the first one back fails E2E (the alive counter restarted at 0: a jump), the next is taken
    assert rx.check(fid, request(restarted, 6.0)[1], is_fd=True) is None and rx.counts.counter == 1
    assert rx.check(fid, request(restarted, 7.0)[1], is_fd=True)[1]["MotorTorqueRequest"] == pytest.approx(7.0)
    assert all(rx.check(fid, f, is_fd=True) is None for f in old) and rx.counts.auth == 1 + len(old)
    # an old announcement replayed cannot move the receiver back
    before = layer.rx_fv["TCU_MotorRequest"]
    assert sync(tx, layer, 0) == ["ok"] and layer.rx_fv["TCU_MotorRequest"] == before


def _restart(start_us: int, uptime_us: int, frames: int, downtime_us: int, behind_us: int):
    """A sender (the TCU) that ran ``uptime_us`` of its clock from ``start_us`` and sent ``frames`` frames, all
    taken by a receiver that kept its state, then restarted ``downtime_us`` later with its clock ``behind_us``
    behind, and its announcement taken: ``(restarted transmitter, receiver, receiver's layer, old frames)``."""
    spec, tx, rx, layer = pair(start=start_us)
    layer.challenge(paced=False)
    sync(tx, layer, layer.nonces[-1])
    old = [request(tx, 100.0)[1] for _ in range(frames)]
    assert all(rx.check(spec.frame_id, f, is_fd=True) for f in old)
    clock = start_us + uptime_us + downtime_us - behind_us
    restarted = Transmitter(CODEC, [spec.name], SecOC(CODEC, KEYS, "TCU", [spec], [], clock_us=lambda: clock))
    sync(restarted, layer, 0)  # its start-up announcement
    return restarted, rx, layer, old


def test_the_restart_rule_as_measured_behind_by_less_than_uptime_plus_downtime():
    """A restarted sender's freshness starts at its clock (µs) and counts one a frame; its receivers, which kept
    their state, take its frames once that passes what they hold: at once while its clock is behind by less
    than the old instance's uptime plus the downtime (less the frames it sent: each took one value), else
    only after as many frames as the µs it is short (60 s short: 6 million frames, 17 h at 100 a second).
    The docs said "behind by more than the downtime": a clock 1 s behind after a 0.5 s downtime, 5 s up, is
    taken at once."""
    start, up, n, down = 1_700_000_000_000_000, 5_000_000, 500, 500_000
    fid = CODEC.by_name["TCU_MotorRequest"].frame_id
    margin = up + down - n
    for behind, expected in ((margin, [False, True, True, True]), (margin + 1, [False, False, True, True]),
                             (margin + 2, [False, False, False, True]), (1_000_000, [False, True, True, True]),
                             (60_000_000, [False] * 4)):
        restarted, rx, _, _ = _restart(start, up, n, down, behind)
        # the first frame taken by SecOC fails E2E once: the alive counter restarted, a jump
        ok = [rx.check(fid, request(restarted, 5.0 + k)[1], is_fd=True) is not None for k in range(4)]
        assert ok == expected, behind


def test_a_restarted_sender_behind_asks_its_receivers_and_comes_back():
    """The way back: at start-up a sender asks its receivers what freshness they hold of its messages
    (``ask_receivers``, a challenge about its own message); each answers with a report on its own sync id,
    and the sender moves above it. A TCU 60 s behind (it never came back before, until its receivers
    restarted) is taken from its next frame; the old instance's frames stay rejected; a report replayed
    later moves nothing (not an answer to a question of its own)."""
    restarted, rx, layer, old = _restart(1_700_000_000_000_000, 5_000_000, 500, 500_000, 60_000_000)
    fid = CODEC.by_name["TCU_MotorRequest"].frame_id
    assert rx.check(fid, request(restarted, 1.0)[1], is_fd=True) is None  # stale: 60 s behind
    ((_, question),) = restarted.secoc.ask_receivers()
    outcome, reports = layer.on_challenge(question)
    assert outcome == "ok" and len(reports) == 1 and reports[0][0] == CODEC.by_name["INV_FvSync"].frame_id
    assert restarted.secoc.on_sync(*reports[0]) == "ok"
    assert restarted.secoc.tx_fv["TCU_MotorRequest"] == layer.rx_fv["TCU_MotorRequest"]
    ok = [rx.check(fid, request(restarted, 5.0 + k)[1], is_fd=True) is not None for k in range(3)]
    assert ok == [False, True, True]  # the first: the E2E counter's jump
    assert all(rx.check(fid, f, is_fd=True) is None for f in old)  # the old instance's frames: stale still
    assert layer.on_challenge(question) == ("replay", [])  # the question asked again: answered once
    before = restarted.secoc.tx_fv["TCU_MotorRequest"]
    restarted.secoc.nonces.clear()  # later: the question is no longer outstanding
    assert restarted.secoc.on_sync(*reports[0]) == "replay" and restarted.secoc.tx_fv["TCU_MotorRequest"] == before
    assert restarted.secoc.rival is None  # a receiver's report is never a second sender


def test_a_restarted_receiver_takes_freshness_only_from_an_answer_to_its_own_challenge():
    spec, tx, rx, layer = pair()
    fid = spec.frame_id
    layer.challenge(paced=False)
    recorded_sync = tx.secoc.sync_frames(layer.nonces[-1])  # what an attacker records
    layer.on_sync(*recorded_sync[0])
    recorded = [request(tx, 140.0)[1] for _ in range(20)]  # ... and 20 real frames
    for f in recorded:
        rx.check(fid, f, is_fd=True)
    current = request(tx, 0.0)[1]
    # the receiver restarts: no state; the attacker replays the old sync and the old frames first
    _, _, rx2, layer2 = pair()
    assert layer2.on_sync(*recorded_sync[0]) == "ignored"  # not the nonce of a challenge of its own
    assert all(rx2.check(fid, f, is_fd=True) is None for f in recorded) and rx2.counts.unsynced == len(recorded)
    layer2.challenge(paced=False)
    assert sync(tx, layer2, layer2.nonces[-1]) == ["ok"]
    assert rx2.check(fid, current, is_fd=True)[1]["MotorTorqueRequest"] == 0.0  # the sender's latest frame, once
    assert all(rx2.check(fid, f, is_fd=True) is None for f in recorded) and rx2.counts.auth == len(recorded)


class Clock:
    """A hand-set clock: ``now_us`` for challenges, ``monotonic`` for the pacers (the same time)."""

    def __init__(self, t_s: float = 1.7e9) -> None:
        self.t = t_s

    def now_us(self) -> int:
        return int(self.t * 1e6)

    def monotonic(self) -> float:
        return self.t


def layers(clock: Clock):
    """The plant's SecOC layer (it sends the car's frames), and the TCU's and the ECM's, which receive one."""
    clocks = {"now_us": clock.now_us, "monotonic": clock.monotonic}
    plant = SecOC(CODEC, KEYS, "PLANT", [CODEC.by_name[n] for n in ("VEH_Speeds", "VEH_RoadLoad", "DRV_Request")], [],
                  **clocks)
    tcu = SecOC(CODEC, KEYS, "TCU", [], [CODEC.by_name["VEH_Speeds"]], **clocks)
    ecm = SecOC(CODEC, KEYS, "ECM", [], [CODEC.by_name["VEH_Speeds"]], **clocks)
    return plant, tcu, ecm


def asked(node: SecOC) -> bytes:
    ((_, frame),) = node.challenge(paced=False)
    return frame


def test_only_a_key_holder_can_ask_each_question_is_answered_once_and_at_a_paced_rate():
    clock = Clock()
    plant, tcu, ecm = layers(clock)
    question = asked(tcu)
    assert plant.on_challenge(question)[0] == "ok" and plant.on_challenge(question) == ("replay", [])  # answered once
    forged = bytearray(question)
    forged[5] ^= 1  # another nonce, the authenticator kept
    assert plant.on_challenge(bytes(forged)) == ("auth", [])
    outsider = SecOC(CODEC, KeyRing({"PLANT": bytes(16)}), "TCU", [], [CODEC.by_name["VEH_Speeds"]])
    assert plant.on_challenge(asked(outsider)) == ("auth", [])  # no key, no answer
    sent = 0
    for i in range(4000):  # one second of authentic challenges of one node, each a new nonce, at the bus's limit
        clock.t += 1 / 4000
        sent += len(plant.on_challenge(asked(tcu))[1])
    # 3 messages each: the burst of 8 (one taken above), then 10/s for the second of the flood
    assert sent == 3 * (SecOC.ANSWER_BURST - 1 + int(SecOC.ANSWER_RATE * 1.0)) == 51
    # each challenger has its own budget: the TCU's flood leaves the ECM's question answered at once
    outcome, frames = plant.on_challenge(asked(ecm))
    assert outcome == "ok" and len(frames) == 3


def test_recorded_challenges_replayed_cost_nothing_and_starve_no_one():
    """Issue 24: 874 authentic challenges recorded over 24 s, replayed at 400/s, used up the senders' shared
    answer budget. Now each carries its challenger's time: older than 2 s by the sender's clock, or not later
    than the newest one seen of its challenger, it is a replay (no answer, no budget), and a node that asks
    in the middle of the replay is answered at once."""
    clock = Clock()
    plant, tcu, ecm = layers(clock)
    recorded = []
    for i in range(874):  # the TCU asking every ~27 ms for 24 s (a node that keeps losing track)
        clock.t += 24 / 874
        recorded.append(asked(tcu))
        plant.on_challenge(recorded[-1])
    for start in (0.0, 10.0):  # replayed at once after the last one, and 10 s later
        clock.t += start
        outcomes = []
        for i, frame in enumerate(recorded[-400:] + recorded[:400]):  # the newest first, then the oldest
            clock.t += 1 / 400
            outcomes.append(plant.on_challenge(frame)[0])
            if i == 200:  # a starting node asks in the middle of it: answered at once
                assert plant.on_challenge(asked(ecm))[0] == "ok"
                assert plant.on_challenge(asked(tcu))[0] == "ok"  # and the challenger itself, asking anew
        assert outcomes == ["replay"] * 800


def test_a_challenge_is_judged_on_its_time_not_a_memory_that_a_clock_step_would_break():
    clock = Clock()
    plant, tcu, _ = layers(clock)
    late = asked(tcu)
    clock.t += 2.5  # carried 2.5 s late: out of the window
    assert plant.on_challenge(late) == ("replay", [])
    clock.t -= 3600.0  # the host clock stepped back an hour (both nodes share it): the TCU asks anew
    assert plant.on_challenge(asked(tcu))[0] == "ok"
    clock.t += 0.2
    assert plant.on_challenge(asked(tcu))[0] == "ok"


def test_nodes_sync_on_a_bus_and_a_node_that_misses_frames_asks_again(open_virtual):
    """Two nodes on a virtual bus: the receiver asks at start-up, takes 3 frames, then loses 300 (more than 8
    bits of freshness tell, 3 s): the next frame fails authentication with nothing authentic within the
    message's timeout, so it asks again at once and takes the sender back from the frame after."""
    sender = BusNode("TCU", open_virtual(), CODEC, rx_names=(), tx_names=["TCU_MotorRequest"], keys=KEYS)
    receiver = BusNode("EM_INV", open_virtual(), CODEC, rx_names=["TCU_MotorRequest"], tx_names=(), keys=KEYS)
    receiver.on_message = lambda name, values, t: receiver.latest.__setitem__(name, values)
    receiver.announce()
    sender.poll()
    receiver.poll()
    assert receiver.secoc.synced
    for k in range(3):  # noqa: B007
        sender.send("TCU_MotorRequest", {"MotorTorqueRequest": 1.0, "MotorEnable": 1})
        receiver.now += 0.01
        receiver.poll()
    for k in range(300):
        sender.tx.encode("TCU_MotorRequest", {"MotorTorqueRequest": 1.0, "MotorEnable": 1})  # never arrive
        receiver.now += 0.01
    for k in range(6):
        sender.send("TCU_MotorRequest", {"MotorTorqueRequest": 2.0 + k, "MotorEnable": 1})
        receiver.now += 0.01
        receiver.poll()
        sender.poll()  # answers the challenge
    c = receiver.rx.counts
    # the E2E alive counter jumped 301 steps meanwhile: one counter error, then the counter is followed again
    assert c.auth == 1 and c.counter == 1 and c.ok == 3 + 4
    assert receiver.latest["TCU_MotorRequest"]["MotorTorqueRequest"] == 7.0
    fid = CODEC.by_name["TCU_MotorRequest"].frame_id
    assert receiver.events == {(fid, "auth"): 1, (fid, "counter"): 1}


def test_forged_frames_between_authentic_ones_make_no_input_bad_and_ask_nothing(open_virtual):
    """Three forged frames (a wrong authenticator, the wrong FD flag, the wrong length) and the previous genuine
    frame again after each authentic one: each is dropped and counted as a security event by id and kind, none
    counts toward the message's failures in a row, and none makes the receiver ask for the freshness again
    (its sender's frames get through). The sender, which sees them on its own id, takes none for a masquerade:
    none is a frame its receiver would take."""
    sender = BusNode("TCU", open_virtual(), CODEC, rx_names=(), tx_names=["TCU_MotorRequest"], keys=KEYS)
    receiver = BusNode("EM_INV", open_virtual(), CODEC, rx_names=["TCU_MotorRequest"], tx_names=(), keys=KEYS)
    attacker = open_virtual()
    receiver.announce()
    sender.poll()
    receiver.poll()
    asked = sender.rx.counts.secoc
    fid = CODEC.by_name["TCU_MotorRequest"].frame_id
    previous = None
    for k in range(20):
        sender.outbox = []
        sender.send("TCU_MotorRequest", {"MotorTorqueRequest": float(k), "MotorEnable": 1})
        (_, frame), = sender.outbox
        receiver.now += 0.01
        forged = bytearray(frame)
        forged[9] ^= 0x01
        # a wrong authenticator; the authentic PDU alone as an FD frame (the wrong length) and as a classic
        # one (the wrong format: the frame of the matrix without SecOC); the previous genuine frame
        bad = [(bytes(forged), True), (frame[:8], True), (frame[:8], False)] + ([(previous, True)] if previous else [])
        for data, fd in bad:
            attacker.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False, is_fd=fd,
                                      bitrate_switch=fd, check=False))
        receiver.poll()
        assert receiver.rx.consecutive_bad["TCU_MotorRequest"] == 0
        sender.poll()
        previous = frame
    assert sender.rx.counts.secoc == asked and receiver.rx.counts.ok == 20  # no challenge came
    assert receiver.events == {(fid, "auth"): 20 + 19, (fid, "dlc"): 20, (fid, "fd"): 20}
    assert sender.events == receiver.events and not sender.masquerades


def test_a_node_restarted_with_its_clock_behind_is_taken_again_over_the_bus(open_virtual):
    """The same through the nodes' receive path: the TCU restarted with its freshness 60 s behind announces
    itself and asks its receiver; the inverter reports what it holds (INV_FvSync) and takes the TCU's frames
    from the next one on."""
    receiver = BusNode("EM_INV", open_virtual(), CODEC, rx_names=["TCU_MotorRequest"], tx_names=["INV_Status"],
                       keys=KEYS)
    first = BusNode("TCU", open_virtual(), CODEC, rx_names=(), tx_names=["TCU_MotorRequest"], keys=KEYS)
    receiver.announce()
    first.announce()
    for _ in range(3):
        first.poll(), receiver.poll()
    for k in range(50):
        first.send("TCU_MotorRequest", {"MotorTorqueRequest": 10.0, "MotorEnable": 1})
    receiver.poll()
    assert receiver.rx.counts.ok == 50
    first.bus.shutdown()
    restarted = BusNode("TCU", open_virtual(), CODEC, rx_names=(), tx_names=["TCU_MotorRequest"], keys=KEYS)
    restarted.secoc.tx_fv["TCU_MotorRequest"] -= 60_000_000  # its clock 60 s behind the first one's start
    restarted.announce()
    receiver.poll()  # the announcement (not above what it holds: kept) and the question: answered
    assert restarted.poll() >= 1  # the report
    for k in range(3):
        restarted.send("TCU_MotorRequest", {"MotorTorqueRequest": 20.0 + k, "MotorEnable": 1})
    receiver.poll()
    # the first one back fails E2E once (its alive counter restarted: a jump), then it is taken
    assert receiver.rx.counts.ok == 52 and receiver.rx.counts.counter == 1 and receiver.rx.counts.auth == 0


# --- key files ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("text, needle", [
    ("[keys]\nTCU = \"zz\"\n", "[keys] TCU: expected an AES-128 key as 32 hex digits"),
    ("[keys]\nTCU = \"00112233\"\n", "[keys] TCU: expected an AES-128 key as 32 hex digits"),
    ("demo = 1\n[keys]\nTCU = \"00112233445566778899aabbccddeeff\"\n", "demo: expected true or false"),
    ("key = 3\n", "unknown entry 'key'"),
    ("demo = true\n", "missing [keys] table"),
    ("[keys\n", "not valid TOML"),
])
def test_malformed_key_files_are_named(tmp_path, text, needle):
    f = tmp_path / "keys.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=None) as e:
        KeyRing.load(f)
    assert str(f) in str(e.value) and needle in str(e.value)


def test_a_key_file_must_cover_the_messages_and_name_only_the_dbc_s(tmp_path):
    f = tmp_path / "keys.toml"
    f.write_text("[keys]\nTCU = \"00112233445566778899aabbccddeeff\"\nGEARBOX = \"00112233445566778899aabbccddeeff\"\n")
    with pytest.raises(ConfigError, match="GEARBOX: neither a message nor a key id"):
        KeyRing.load(f).require(CODEC, ["TCU_MotorRequest"])
    f.write_text("[keys]\nTCU = \"00112233445566778899aabbccddeeff\"\n")
    with pytest.raises(ConfigError, match="no key for ECM_Status .expected .keys. ECM_Status or .keys. ECM"):
        KeyRing.load(f).require(CODEC, ["TCU_MotorRequest", "ECM_Status"])
    f.write_text("[keys]\nTCU = \"00112233445566778899aabbccddeeff\"\nTCU_MotorRequest = \"ffeeddccbbaa99887766554433221100\"\n")
    keys = KeyRing.load(f)
    assert keys.key("TCU_MotorRequest", "TCU") != keys.key("TCU_EngineRequest", "TCU")  # a message's own key wins
    assert not keys.demo and KeyRing.load().demo and KeyRing.load().source == str(DEMO_KEY_FILE)


@pytest.mark.parametrize("prog", [["-m", "tcu"], ["-m", "hil_bench.hil_launch"]])
@pytest.mark.slow
def test_programs_refuse_a_bad_key_file_with_status_2(tmp_path, prog):
    f = tmp_path / "keys.toml"
    f.write_text("[keys]\nTCU = \"00112233445566778899aabbccddeeff\"\n")
    r = subprocess.run([sys.executable, *prog, "-i", "virtual", "--secoc-keys", str(f)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and f"{f}: no key for" in r.stderr and "Traceback" not in r.stderr
    # on a bus that opens (a missing SocketCAN device is said first: dbc.busprobe.said_missing_socketcan)
    r = subprocess.run([sys.executable, *prog, "-i", "virtual", "--secoc-keys", str(f), "--no-secoc"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "not allowed with argument" in r.stderr


def test_the_tcu_says_at_start_up_that_it_runs_on_demo_keys():
    r = subprocess.run([sys.executable, "-m", "tcu", "-i", "virtual", "-c", "secoc-banner", "--max-steps", "0"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "SecOC on with the DEMO keys of" in r.stderr and "not secret" in r.stderr


def test_a_trace_format_that_cannot_hold_can_fd_is_refused_with_secoc(tmp_path):
    from dbc.bus import BusOpenError, check_log_path

    check_log_path(str(tmp_path / "t.trc"))  # without SecOC every frame is classic
    with pytest.raises(BusOpenError, match="leaves CAN FD frames out"):
        check_log_path(str(tmp_path / "t.trc"), fd=True)
    check_log_path(str(tmp_path / "t.blf"), fd=True)
