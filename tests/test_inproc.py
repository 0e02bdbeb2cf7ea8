"""The ``inproc`` python-can interface: virtual's delivery without its copies, and the same launch on it."""
from __future__ import annotations

import dataclasses
import threading
import time
import uuid

import can
import pytest

from dbc.inproc import InProcessBus
from hil_bench.launch import LaunchRun
from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario
from tcu.params import load_tcu_params


@pytest.fixture
def buses():
    opened: list[can.BusABC] = []
    channel = f"test-{uuid.uuid4().hex}"

    def open_(**kw) -> can.BusABC:
        opened.append(can.Bus(interface="inproc", channel=kw.pop("channel", channel), **kw))
        return opened[-1]

    yield open_
    for b in opened:
        b.shutdown()


def _msg(fid: int, *data: int, t: float = 0.0) -> can.Message:
    return can.Message(arbitration_id=fid, data=bytes(data), is_extended_id=False, timestamp=t)


def test_python_can_finds_the_interface_by_name(buses):
    assert isinstance(buses(), InProcessBus)  # the entry point "can.interface" of pyproject.toml


def test_every_other_bus_on_the_channel_gets_each_frame_in_order(buses):
    a, b, c = buses(), buses(), buses()
    elsewhere = buses(channel="another channel")
    for k in range(5):
        a.send(_msg(0x100 + k, k))
    for rx in (b, c):
        got = [rx.recv(0) for _ in range(5)]
        assert [m.arbitration_id for m in got] == [0x100 + k for k in range(5)]
        assert [bytes(m.data) for m in got] == [bytes([k]) for k in range(5)]
        assert all(m.is_rx and m.channel == a.channel_id for m in got)
        assert rx.recv(0) is None
    assert a.recv(0) is None  # not its own frames
    assert elsewhere.recv(0) is None


def test_receive_own_messages_on_request(buses):
    a = buses(receive_own_messages=True)
    a.send(_msg(0x123, 1))
    assert a.recv(0).arbitration_id == 0x123


def test_the_sender_may_reuse_its_message(buses):
    a, b = buses(), buses()
    m = _msg(0x200, 1, 2, 3)
    a.send(m)
    m.data[0] = 99
    m.arbitration_id = 0x201
    got = b.recv(0)
    assert got.arbitration_id == 0x200 and bytes(got.data) == b"\x01\x02\x03"


def test_timestamps_are_send_time_unless_preserved(buses):
    a, b = buses(), buses()
    keep = buses(preserve_timestamps=True)
    t0 = time.time()
    a.send(_msg(0x10, t=12.5))
    assert t0 <= b.recv(0).timestamp <= time.time()
    keep.send(_msg(0x11, t=12.5))
    assert b.recv(0).timestamp == 12.5


def test_acceptance_filter_drops_other_ids_and_recv0_goes_on_to_the_next(buses):
    a = buses()
    f = buses(can_filters=[{"can_id": 0x300, "can_mask": 0x7FF, "extended": False}])
    for fid in (0x400, 0x401, 0x300, 0x402, 0x300):
        a.send(_msg(fid))
    # python-can's software filter on virtual returns None at the first filtered frame; here the
    # filter acts on delivery, as a CAN controller's, and recv(0) returns every passing frame
    assert [f.recv(0).arbitration_id for _ in range(2)] == [0x300, 0x300]
    assert f.recv(0) is None


def test_new_filters_apply_to_the_next_frame(buses):
    """The filters' verdict per id is remembered for the filters it was worked out with only."""
    a = buses()
    f = buses(can_filters=[{"can_id": 0x300, "can_mask": 0x7FF, "extended": False}])
    a.send(_msg(0x300))
    a.send(_msg(0x301))
    f.set_filters([{"can_id": 0x301, "can_mask": 0x7FF, "extended": False}])
    a.send(_msg(0x300))
    a.send(_msg(0x301))
    f.set_filters(None)
    a.send(_msg(0x302))
    assert [f.recv(0).arbitration_id for _ in range(3)] == [0x300, 0x301, 0x302] and f.recv(0) is None


def test_a_received_frame_is_the_sent_one_as_python_can_builds_it(buses):
    a, b = buses(preserve_timestamps=True), buses()
    sent = can.Message(arbitration_id=0x123, data=bytes(range(12)), is_extended_id=False, is_fd=True,
                       bitrate_switch=True, error_state_indicator=False, timestamp=3.25, dlc=12)
    a.send(sent)
    got = b.recv(0)
    expected = can.Message(timestamp=3.25, arbitration_id=0x123, is_extended_id=False, is_remote_frame=False,
                           is_error_frame=False, channel=a.channel_id, dlc=12, data=bytearray(range(12)), is_fd=True,
                           is_rx=True, bitrate_switch=True, error_state_indicator=False)
    assert got.equals(expected, timestamp_delta=None, check_channel=True, check_direction=True)
    assert got.timestamp == 3.25 and type(got.data) is bytearray and got.data is not sent.data
    sent.data[0] = 99  # the copy is the receiver's own
    assert got.data[0] == 0


def test_a_blocked_recv_and_a_notifier_are_woken_by_a_frame(buses):
    a, b, c = buses(), buses(), buses()
    got: list[can.Message] = []
    th = threading.Thread(target=lambda: got.append(b.recv(timeout=5.0)))
    th.start()
    time.sleep(0.05)
    reader = can.BufferedReader()
    notifier = can.Notifier(c, [reader])
    try:
        a.send(_msg(0x55, 5))
        th.join(timeout=2.0)
        assert got and got[0].arbitration_id == 0x55
        m = reader.get_message(timeout=2.0)
        assert m is not None and m.arbitration_id == 0x55
    finally:
        notifier.stop()
    t = time.monotonic()
    assert b.recv(timeout=0.05) is None and time.monotonic() - t >= 0.04  # nothing sent: the timeout runs out


def test_a_closed_bus_refuses_and_leaves_the_channel(buses):
    a, b = buses(), buses()
    b.shutdown()
    a.send(_msg(0x1))  # nobody left to receive: no error
    with pytest.raises(can.CanOperationError):
        b.send(_msg(0x2))
    with pytest.raises(can.CanOperationError):
        b.recv(0)


def _deterministic(frame):
    t, name, values = frame
    if name == "TCU_Status":  # MpcSolveTime is wall time (and so is the CRC over it)
        values = {k: x for k, x in values.items() if k not in ("MpcSolveTime", "CRC")}
    return t, name, values


def test_the_launch_on_inproc_is_the_launch_on_virtual_frame_for_frame():
    scenario, vehicle, tcu_params = get_scenario("paper-2"), load_vehicle(), load_tcu_params()
    runs = {}
    for iface in ("virtual", "inproc"):
        run = LaunchRun(scenario, "hev", vehicle, tcu_params, duration_s=1.5,
                        bus={"interface": iface, "channel": f"t-{uuid.uuid4().hex}", "preserve_timestamps": True})
        run.run()
        runs[iface] = run
    v, i = runs["virtual"], runs["inproc"]
    assert len(i.frames) == len(v.frames) > 14 * 100
    # every frame the monitor saw: same order, same content, but for the MPC's measured solve time
    assert [_deterministic(f) for f in i.frames] == [_deterministic(f) for f in v.frames]
    assert i.summary == v.summary
    untimed = lambda cmds: [dataclasses.replace(c, mpc_solve_time_us=0.0) for c in cmds]
    assert untimed(i.commands) == untimed(v.commands)
    # the TCU's acceptance filter keeps HIL_* out of its queue on inproc; on virtual it drops them itself
    assert i.tcu.ignored == 0 < v.tcu.ignored
    assert i.tcu.rx.counts == v.tcu.rx.counts


def test_who_gets_a_frame_follows_the_buses_and_filters_of_the_moment(buses):
    """A sender's receivers of an id are worked out once (its route): a bus opened later, new filters and a bus
    shut down must each change who gets the next frame of that id (a stale route fails here)."""
    a, b = buses(), buses()
    a.send(_msg(0x123, 1))
    assert b.recv(0).data == bytearray([1])
    b.set_filters([{"can_id": 0x200, "can_mask": 0x7FF, "extended": False}])  # 0x123 no longer passes at b
    a.send(_msg(0x123, 2))
    assert b.recv(0) is None
    c = buses()  # opened after the route was worked out
    b.set_filters(None)
    a.send(_msg(0x123, 4))
    assert b.recv(0).data == bytearray([4]) and c.recv(0).data == bytearray([4])
    c.shutdown()
    a.send(_msg(0x123, 3))
    assert b.recv(0).data == bytearray([3]) and not c._queue  # nothing queued for a bus that is gone


def test_send_frame_delivers_what_send_of_the_same_message_does(buses):
    a, b = buses(preserve_timestamps=True), buses()
    a.send(can.Message(arbitration_id=0x6F0, data=bytes(range(12)), is_extended_id=False, is_fd=True,
                       bitrate_switch=True, timestamp=1.5))
    a.send_frame(0x6F0, bytes(range(12)), True, True, 1.5)
    sent, framed = b.recv(0), b.recv(0)
    fields = [f for f in can.Message.__slots__ if f != "__weakref__"]
    assert {f: getattr(framed, f) for f in fields} == {f: getattr(sent, f) for f in fields}
    assert type(framed.data) is bytearray and framed is not sent
