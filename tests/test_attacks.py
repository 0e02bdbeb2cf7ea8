"""Issue 11's attacks, in lockstep in one process, each through the nodes' real receive path (python-can's
``recv`` on their own bus objects): what the nodes accepted, what they rejected and why, and what the
car did. The same cases make the README's attack table (``python -m hil_bench.fault_report --markdown``);
across processes over ``udp_multicast`` they are in ``tests/test_multiprocess.py``."""
from __future__ import annotations

import time

import pytest

from dbc.codec import Codec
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
    # each tick, to each of the 4 emulators (the TCU's acceptance filter, a CAN controller's on the in-process bus,
    # passes its own ids only): 2 bad ids, a DLC that is not the data's (on ECM_Status: the TCU's too) and a classic
    # frame of 64 bytes, a bit-rate switch on a classic frame; then, to whom the message is for: an FD
    # HIL_EngineShaft (the ECM: FD on a classic message; the plant, its sender: a masquerade), a classic ECM_Status
    # (the TCU and the plant: a secured message as a classic frame; the ECM, its sender: a masquerade)
    n = 4 * TICKS
    assert r["rejected"] == {"bad_id": 2 * n, "dlc": 2 * n + TICKS, "fd": n + 3 * TICKS, "masquerade": 2 * TICKS}, \
        r["rejected"]
    assert r["summary"] == clean["hev"]


def test_spoofed_motor_request_never_moves_the_em_and_the_tcu_sees_the_masquerade():
    r = attack("TCU_MotorRequest 140")
    assert r["attacker_sent"] >= 340
    assert r["rejected"] == {"auth": r["attacker_sent"] - 1}  # all but the last one, sent after the run's end
    assert r["em_max_nm"] == 0.0  # ICE mode: the real TCU never asks for torque, and no forged frame got in
    assert r["safe_state"]  # its own id from another node: SafeState while it lasts


@pytest.mark.parametrize("prefix", ["TCU_ClutchRequest", "TCU_EngineRequest"])
def test_spoofed_requests_in_standby_move_no_actuator(prefix):
    r = attack(prefix)
    assert r["rejected"] == {"auth": r["attacker_sent"]} and r["attacker_sent"] == 40
    assert r["x_to_min_mm"] == pytest.approx(9.5)  # the clutch stayed released (a 0 mm request would close it)
    assert r["omega_e_max_rad_s"] < 90.0  # the engine idled (a 100 % pedal would rev it past 300 rad/s)
    assert r["safe_state"] and r["lockup_time_s"] is not None  # recovered to Standby, then launched at 1.0 s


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
    assert inv.auth == attacker.sent - 1 and inv.ok == run.tcu.steps - 1  # every real frame but the last, no replay
    # the TCU sees copies of its own frames it did not send (on a bus that does not hear itself): a masquerade each
    assert run.tcu.masquerades["TCU_MotorRequest"] == attacker.sent - 1
    assert run.commands[-1].phase == 3 and run.commands[-1].invalid_inputs == ("TCU_MotorRequest",)


def test_fd_flagged_classic_frame_is_rejected_without_secoc():
    r = attack("8-byte TCU_MotorRequest")
    assert not r["secoc"] and r["rejected"] == {"fd": r["attacker_sent"] - 1} and r["em_max_nm"] == 0.0


def test_fd_flagged_pdu_is_rejected_with_secoc():
    """With SecOC the secured frame is 12 bytes: the same 8-byte FD frame has the wrong length."""
    case = next(c for c in ATTACKS if c.name.startswith("8-byte TCU_MotorRequest"))
    attacker = case.make(Codec())
    run = LaunchRun(get_scenario("paper-2"), "ice", VEHICLE, TCU, extra_nodes=(attacker.attach,))
    run.run()
    inv = run.nodes["inverter"].rx.per_message["TCU_MotorRequest"]
    assert inv.dlc == attacker.sent - 1 and inv.ok == run.tcu.steps - 1
    assert max(v["MotorTorqueActual"] for _, n, v in run.frames if n == "INV_Status") == 0.0


def test_spoofed_syncs_leave_the_lockstep_result_unchanged(clean):
    r = attack("HIL_Sync")
    assert r["attacker_sent"] == 20 * TICKS
    assert r["rejected"] == {"auth": r["attacker_sent"]}  # by the ECM (and as much by the clutch and inverter)
    assert r["summary"] == clean["hev"] and r["tcu_steps"] == TICKS


def test_a_second_time_master_stops_the_run_with_a_clear_error():
    r = attack("a second time master")
    assert r["error"] is not None and "a second time master on the bus" in r["error"]
    assert "VEH_FvSync" in r["error"] and "that this plant did not send" in r["error"]


def test_a_node_with_another_key_rejects_every_secured_frame_and_says_why(clean):
    r = attack("a node with another key")
    # it never learnt a freshness value: every data frame unsynced, every sync answering it failed authentication
    assert set(r["rejected"]) == {"unsynced", "auth"} and r["rejected"]["unsynced"] == 10 * TICKS
    assert r["summary"] == clean["hev"]


def test_the_tcu_steps_exactly_once_per_tick_while_the_master_resends(open_virtual):
    """A TCU that is late to every tenth tick (not polled for 3 ms) makes the master re-send phase B three
    times or more: the same frames, which the TCU takes once (and the inverter, which has them, drops)."""
    codec, keys = Codec(), KeyRing.load()
    scenario = get_scenario("paper-2")
    nodes = build_nodes(("plant", "ecm", "clutch", "inverter"), VEHICLE, scenario, lambda _n: open_virtual(), codec,
                        keys=keys)
    tcu = TcuNode(open_virtual(), codec, TcuController(TCU, "hev", scenario.theta_0_C), keys=keys)
    plant = nodes["plant"]

    class Late:
        """Polls the TCU, but not in the first 3 ms of phase B of every tenth tick."""

        fv, t0 = None, 0.0

        def poll(self) -> int:
            fv = plant.secoc.tx_fv["VEH_Speeds"]  # a new speed frame: phase B began (a re-send is not one)
            if fv != self.fv:
                self.fv, self.t0 = fv, time.monotonic()
            if plant.tick % 10 == 5 and time.monotonic() - self.t0 < 0.003:
                return 0
            return tcu.poll()

    late = Late()
    ticks = run_lockstep(nodes, 1.0, extra=[late, BusMonitor(open_virtual(), codec, lambda: plant.tick * 0.01, keys=keys)],
                         rejoin_resend_s=0.0005)
    assert ticks == 100
    assert tcu.steps == ticks  # one step per tick: on main (re-encoded re-sends) it stepped once per re-send
    assert tcu.rx.per_message["VEH_Speeds"].repeat >= 10 * 2  # re-sends it dropped, 2 or more at each late tick
    assert nodes["inverter"].rx.per_message["VEH_Speeds"].repeat >= 10 * 2  # a node that had them dropped them too
