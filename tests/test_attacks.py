"""Issue 11's attacks, in lockstep in one process, each through the nodes' real receive path (python-can's
``recv`` on their own bus objects): what the nodes accepted, what they rejected and why, and what the
car did. The same cases make the attack table of docs/security.md (``python -m hil_bench.fault_report --markdown``);
across processes over ``udp_multicast`` they are in ``tests/test_multiprocess.py``."""
from __future__ import annotations

import math
import os
import subprocess
import sys

import pytest
from test_hil_launch import read_scalars

from dbc.codec import Codec
from ecu_emulators.registry import NODE_NAMES
from ecu_emulators.faults import parse_fault
from ecu_emulators.params import load_vehicle
from ecu_emulators.runner import build_nodes, run_lockstep
from ecu_emulators.scenario import get_scenario
from hil_bench.attacks import ATTACKS, run_attack
from hil_bench.launch import LaunchRun
from dbc.monitor import BusMonitor
from dbc.secoc import KeyRing
from tcu.bus_io import TcuNode
from tcu.control import TcuController
from tcu.params import load_tcu_params

VEHICLE, TCU = load_vehicle(), load_tcu_params()
CODEC_ = Codec()
CASES = {c.name.split(",")[0].split(" (")[0]: c for c in ATTACKS}
TICKS = 400


@pytest.fixture(scope="module")
def clean() -> dict:
    """The undisturbed launch, SecOC on, per mode."""
    return {m: LaunchRun(get_scenario("paper-2"), m, VEHICLE, TCU).run() for m in ("hev", "ice")}


def attack(prefix: str) -> dict:
    (case,) = [c for n, c in CASES.items() if n.startswith(prefix)]
    r = run_attack(case, VEHICLE, TCU)
    return r


def test_malformed_frames_kill_no_node_and_are_counted_by_kind(clean):
    r = attack("malformed")
    assert r["error"] is None and r["tcu_steps"] == r["ticks"] == TICKS  # every node ran the whole launch
    # each tick: the nodes' acceptance filters (a CAN controller's, on the in-process bus) pass each its own ids
    # and what it receives; the plant, the time master, has none. So the 2 bad ids reach the plant only; the rest
    # reach whom the message is for: a DLC that is not the data's on ECM_Status (the TCU, the plant, the ECM, its
    # sender), on HIL_EngineShaft a classic frame of 64 bytes, a bit-rate switch on a classic frame and an FD frame
    # on a classic message (each to the ECM and the plant, its sender), a classic ECM_Status (the TCU, the plant and
    # the ECM: a secured message as a classic frame). None is a masquerade: no receiver would take it
    assert r["rejected"] == {"bad_id": 2 * TICKS, "dlc": (3 + 2) * TICKS, "fd": (2 + 2 + 3) * TICKS}, r["rejected"]
    assert r["summary"] == clean["hev"]


def test_spoofed_motor_request_never_moves_the_em_and_the_tcu_counts_it_without_stopping(clean):
    r = attack("TCU_MotorRequest 140")
    assert r["attacker_sent"] >= 340
    assert r["rejected"] == {"auth": r["attacker_sent"]}  # each within its tick, the last one too
    assert r["em_max_nm"] == 0.0  # ICE mode: the real TCU never asks for torque, and no forged frame got in
    # its own id from a node without the key: no receiver takes the frames, so no masquerade; before issue 24 it
    # was SafeState for as long as it lasted, a launch lost to a keyless node
    assert not r["safe_state"] and r["summary"] == clean["ice"]


@pytest.mark.parametrize("prefix", ["TCU_ClutchRequest", "TCU_EngineRequest"])
def test_spoofed_requests_in_standby_move_no_actuator(prefix):
    r = attack(prefix)
    assert r["rejected"] == {"auth": r["attacker_sent"]} and r["attacker_sent"] == 40
    assert r["x_to_min_mm"] == pytest.approx(9.5)  # the clutch stayed released (a 0 mm request would close it)
    assert r["omega_e_max_rad_s"] < 90.0  # the engine idled (a 100 % pedal would rev it past 300 rad/s)
    assert not r["safe_state"] and r["lockup_time_s"] is not None  # the launch at 1.0 s as without them


def test_spoofed_speeds_are_rejected_and_change_nothing(clean):
    r = attack("VEH_Speeds")
    assert r["rejected"] == {"auth": 10}
    assert not r["safe_state"] and r["summary"] == clean["hev"]  # no early lock-up: not one frame got in


def test_replayed_motor_requests_are_rejected_by_their_stale_freshness():
    case = next(c for c in ATTACKS if c.name.startswith("1 s of real TCU_MotorRequest"))
    attacker = case.make(Codec())
    run = LaunchRun(get_scenario("paper-2"), "hev", VEHICLE, TCU, extra_nodes=(attacker.attach,))
    run.run()
    assert len(attacker.recorded) == 16 and attacker.sent >= 140  # a counter-aligned frame for every tick
    inv = run.nodes["inverter"].rx.per_message["TCU_MotorRequest"]
    # every real frame and every replay, each within its tick (a tick ends once its receivers have its answers)
    assert inv.auth == attacker.sent and inv.ok == run.tcu.steps
    # the TCU sees copies of its own frames it did not send (on a bus that does not hear itself): stale, so no
    # receiver takes them, counted (auth), no masquerade and no SafeState
    fid = CODEC_.by_name["TCU_MotorRequest"].frame_id
    assert run.tcu.events == {(fid, "auth"): attacker.sent} and not run.tcu.masquerades
    assert all(c.phase != 3 for c in run.commands) and run.summary["lockup_time_s"] is not None


def test_fd_flagged_classic_frame_is_rejected_without_secoc():
    r = attack("8-byte TCU_MotorRequest")
    assert not r["secoc"] and r["rejected"] == {"fd": r["attacker_sent"]} and r["em_max_nm"] == 0.0


def test_fd_flagged_pdu_is_rejected_with_secoc():
    """With SecOC the secured frame is 12 bytes: the same 8-byte FD frame has the wrong length."""
    case = next(c for c in ATTACKS if c.name.startswith("8-byte TCU_MotorRequest"))
    attacker = case.make(Codec())
    run = LaunchRun(get_scenario("paper-2"), "ice", VEHICLE, TCU, extra_nodes=(attacker.attach,))
    run.run()
    inv = run.nodes["inverter"].rx.per_message["TCU_MotorRequest"]
    assert inv.dlc == attacker.sent and inv.ok == run.tcu.steps
    assert max(v["MotorTorqueActual"] for _, n, v in run.frames if n == "INV_Status") == 0.0


@pytest.mark.slow
def test_spoofed_syncs_leave_the_lockstep_result_unchanged(clean):
    r = attack("HIL_Sync")
    assert r["attacker_sent"] == 20 * TICKS
    assert r["rejected"] == {"auth": r["attacker_sent"]}  # by the ECM (and as much by the clutch and inverter)
    assert r["summary"] == clean["hev"] and r["tcu_steps"] == TICKS


def test_a_second_time_master_stops_the_run_with_a_clear_error():
    r = attack("a second time master")
    assert r["error"] is not None and "a second time master on the bus" in r["error"]
    assert "an authentic VEH_FvSync for HIL_Sync that this plant did not send" in r["error"]


def test_replayed_syncs_of_the_time_master_are_replays_not_a_second_master(clean):
    """Issue 24: one authentic VEH_FvSync replayed off the bus (this run's or an earlier one's) stopped every
    lockstep run as a second time master. Its freshness value is not above the plant's own: a replay."""
    r = attack("VEH_FvSync replayed")
    assert r["error"] is None and r["rejected"] == {"replay": r["attacker_sent"]}
    assert r["summary"] == clean["hev"]


def test_a_key_holder_behind_the_plant_is_stale_for_every_node(clean):
    """A second plant with the keys, started before this one: its announcement and ticks are behind the plant's
    freshness, so no node takes them (the plant counts its announcement a replay, itself and every emulator its
    ticks auth; the emulators take the announcement only forward, so not at all)
    and the run goes on, unchanged: only a fresher master, which the nodes would follow, is a second one."""
    r = attack("a holder of the plant's key started before")
    ticks = r["attacker_sent"] - 1  # after its announcement (one sync: of HIL_Sync, the one message it sends)
    receivers = len(Codec().by_name["HIL_Sync"].receivers)  # the emulators that step on its tick and the TCU
    assert r["error"] is None and r["rejected"] == {"replay": 1, "auth": (1 + receivers) * ticks}
    assert r["summary"] == clean["hev"]


@pytest.mark.parametrize("prefix", ["random 8-byte classic frames on ECM_Status", "the same on TCU_EngineRequest",
                                    "forged ECM_Status", "the previous genuine ECM_Status"])
def test_bad_frames_on_the_status_and_request_ids_make_no_input_bad(clean, prefix):
    """Issue 24: three bad frames between two real ones (a wrong MAC, the wrong FD flag, the wrong length, the
    previous frame again) made that input bad and lost the launch. Now they are dropped, counted by id and
    kind, and the launch is the one without them to the last digit."""
    r = attack(prefix)
    kind = "auth" if prefix.startswith(("forged", "the previous")) else "fd"
    assert r["error"] is None and set(r["rejected"]) == {kind} and r["rejected"][kind] >= 3 * 340
    assert not r["safe_state"] and r["summary"] == clean["hev"]


def test_a_node_with_another_key_rejects_every_secured_frame_and_says_why(clean):
    r = attack("a node with another key")
    # it never learnt a freshness value: every data frame unsynced, every sync answering it failed authentication
    codec = Codec()  # every secured message, each on its own cycle time
    frames = sum(math.ceil(TICKS / codec.every(s.name)) for s in codec.by_name.values() if s.secoc is not None)
    assert set(r["rejected"]) == {"unsynced", "auth"} and r["rejected"]["unsynced"] == frames
    assert r["summary"] == clean["hev"]


def test_the_tcu_steps_exactly_once_per_tick_while_the_master_resends(open_virtual):
    """A TCU that is late to every tenth tick (not polled the first 6 times phase B asks) makes the master
    re-send phase B: the same frames, which the TCU takes once (and the inverter, which has them, drops).
    Lateness counted in the master's polls, not in milliseconds, so a loaded machine changes nothing."""
    codec, keys = Codec(), KeyRing.load()
    scenario = get_scenario("paper-2")
    nodes = build_nodes(NODE_NAMES, VEHICLE, scenario, lambda _n: open_virtual(), codec,
                        keys=keys)
    tcu = TcuNode(open_virtual(), codec, TcuController(TCU, "hev", scenario.theta_0_C), keys=keys)
    plant = nodes["plant"]

    class Late:
        """Polls the TCU, but not the first ``SKIP`` times in phase B of every tenth tick."""

        SKIP = 6
        fv, skipped = None, 0

        def poll(self) -> int:
            fv = plant.secoc.tx_fv["VEH_Speeds"]  # a new speed frame: phase B began (a re-send is not one)
            if fv != self.fv:
                self.fv, self.skipped = fv, 0
            if plant.tick % 10 == 5 and self.skipped < self.SKIP:
                self.skipped += 1
                return 0
            return tcu.poll()

    late = Late()
    # re-send at once whenever a poll round brings nothing (rejoin_resend_s 0)
    ticks = run_lockstep(nodes, 1.0, extra=[late, BusMonitor(open_virtual(), codec, lambda: plant.tick * 0.01, keys=keys)],
                         rejoin_resend_s=0.0)
    assert ticks == 100
    assert tcu.steps == ticks  # one step per tick: on main (re-encoded re-sends) it stepped once per re-send
    # re-sends dropped, at least one at each of the 10 late ticks, by the TCU and by a node that had them too
    assert tcu.rx.per_message["VEH_Speeds"].repeat >= 10
    assert nodes["inverter"].rx.per_message["VEH_Speeds"].repeat >= 10


BABBLE_IDS = ("0x200", "0x201", "0x202", "0x100", "0x101", "0x102")  # the status ids, the TCU's request ids


@pytest.mark.parametrize("fid", BABBLE_IDS)
@pytest.mark.slow
def test_babble_at_300_frames_a_second_on_a_status_or_request_id_leaves_a_clean_lock_up(clean, fid):
    """Issue 24's done-criterion, as ``hil-launch --scenario paper-2 --modes hev --fault babble:ID@0.5+6,rate=300``:
    before, no lock-up, ω_e down to 63.8 rad/s and 69 constraint violations on 0x200. The babbler's frames are
    classic 8-byte frames on a secured id: dropped by every receiver (fd), counted by the TCU as security
    events on that id (a frame on its own request id that no receiver would take is no masquerade)."""
    run = LaunchRun(get_scenario("paper-2"), "hev", VEHICLE, TCU,
                    faults=(parse_fault(f"babble:{fid}@0.5+6,rate=300", CODEC_),))
    s = run.run()
    assert s["lockup_time_s"] is not None and s["omega_e_min_rad_s"] >= 80.0 and s["constraint_violations"] == 0
    assert s == clean["hev"]  # the launch without the babbler, to the last digit
    n = 300 * (4.0 - 0.5)
    assert run.tcu.events == {(int(fid, 16), "fd"): n} and not run.tcu.masquerades
    assert all(not c.invalid_inputs for c in run.commands)
    # TCU_Status says so: the kind of the last event and the count modulo 256, on the frames as they crossed the bus
    status = [v for _, name, v in run.frames if name == "TCU_Status"]
    assert status[10]["SecEventCount"] == 0 and status[-1]["SecEventKind"] == 1  # Format
    assert status[-1]["SecEventCount"] == run.tcu.event_count % 256 == 1050 % 256


@pytest.mark.slow
def test_security_events_are_recorded_by_node_message_and_kind(tmp_path):
    rrd = tmp_path / "b.rrd"
    r = subprocess.run([sys.executable, "-m", "hil_bench.hil_launch", "--scenario", "paper-2", "--modes", "hev",
                        "--fault", "babble:0x200@0.5+6,rate=300", "--save", str(rrd)],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path,
                       env={**os.environ, "RERUN_TELEMETRY_ENABLED": "false"})
    assert r.returncode == 0, r.stderr
    for node in ("tcu", "plant"):  # the receivers of ECM_Status
        events = read_scalars(str(rrd), f"/paper-2/hev/rx/{node}/events/ECM_Status/fd")
        assert events and 1000 <= events[-1][1] <= 1050 and events[0][1] < events[-1][1]
