"""Closed loop on python-can's virtual bus: the TCU against the emulators, in lockstep."""
from __future__ import annotations

import dataclasses
import math

import can
import numpy as np
import pytest

from dbc.codec import Codec
from hil_bench.launch import LaunchRun
from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario
from tcu.bus_io import LOCKSTEP_TICK, RX_MESSAGES, TX_MESSAGES, rx_filters
from tcu.interface import LaunchPhase
from tcu.params import load_tcu_params

VEHICLE, TCU = load_vehicle(), load_tcu_params()


def launch(scenario: str, mode: str, **kw) -> LaunchRun:
    run = LaunchRun(get_scenario(scenario), mode, VEHICLE, TCU, **kw)
    run.run()
    return run


@pytest.fixture(scope="module")
def paper2():
    return {mode: launch("paper-2", mode) for mode in ("ice", "hev")}


@pytest.mark.parametrize("mode", ["ice", "hev"])
def test_paper2_locks_up_within_3_s_without_stalling_and_within_limits(paper2, mode):
    run = paper2[mode]
    s = run.summary
    assert s["lockup_time_s"] is not None and s["lockup_time_s"] < 3.0
    assert s["omega_e_min_rad_s"] >= 80.0
    assert s["constraint_violations"] == 0
    lim = TCU.limits
    for c in run.commands:
        assert lim.T_e_min <= c.T_e_ref <= lim.T_e_max
        assert lim.T_fc_min <= c.T_fc_ref <= lim.T_fc_max
        assert lim.T_m_min <= c.T_m_ref <= lim.T_m_max
        assert all(math.isfinite(x) for x in (c.accel_pedal_pct, c.x_to_ref_mm, c.theta_cm_hat))
    phases = [c.phase for c in run.commands]
    assert phases[0] == LaunchPhase.Standby and phases[-1] == LaunchPhase.Locked
    assert LaunchPhase.SafeState not in phases
    if mode == "ice":
        assert max(c.T_m_ref for c in run.commands) == 0.0


def test_hev_heats_the_clutch_less_than_ice(paper2):
    assert paper2["hev"].summary["theta_cm_rise_C"] < paper2["ice"].summary["theta_cm_rise_C"] - 5.0
    assert paper2["hev"].summary["slip_energy_kJ"] < paper2["ice"].summary["slip_energy_kJ"]


@pytest.mark.parametrize("mode", ["ice", "hev"])
def test_observer_error_against_the_truth(paper2, mode):
    """The TCU's estimate (fed with its own T_fc reference) against the plant's thermal truth."""
    run = paper2[mode]
    truth = {round(t, 2): v["ClutchMaterialTemp"] for t, name, v in run.frames if name == "HIL_ClutchThermal"}
    est = {round(t, 2): v["ClutchTempEstimate"] for t, name, v in run.frames if name == "TCU_Status"}
    common = sorted(set(truth) & set(est))
    err = np.array([est[t] - truth[t] for t in common])
    rms, worst = float(np.sqrt(np.mean(err ** 2))), float(np.max(np.abs(err)))
    print(f"\nobserver error {mode}: RMS {rms:.2f} K, max {worst:.2f} K over {len(common)} samples")
    assert len(common) > 300
    assert rms < 3.0 and worst < 6.0


def test_tcu_bus_filter_passes_exactly_its_inputs(open_virtual):
    codec = Codec()
    tcu_bus = open_virtual(can_filters=rx_filters(codec))
    sender = open_virtual()
    for spec in codec.by_name.values():
        sender.send(can.Message(arbitration_id=spec.frame_id, data=bytes(8), is_extended_id=False))
    seen = set()
    while (msg := tcu_bus.recv(0.05)) is not None:
        seen.add(codec.by_id[msg.arbitration_id].name)
    # its inputs, its own ids (a masquerade is seen), SecOC's challenge and the freshness syncs of its inputs' senders,
    # a tester's diagnostic requests (physical and functional; not its own responses)
    assert seen == (set(RX_MESSAGES) | set(TX_MESSAGES) | {s.name for s in codec.by_name.values() if s.management}
                    | {"TCU_DiagRequest", "DIAG_Functional"})
    assert {s.name for s in codec.by_name.values() if s.management} >= {"SEC_FvChallenge", "TCU_FvSync", "BMS_FvSync"}
    assert [n for n in seen if n.startswith("HIL_")] == [LOCKSTEP_TICK]  # of the bench's frames its tick alone


def test_tcu_node_drops_every_hil_frame_before_decoding(paper2):
    # inproc (the default) applies the TCU's acceptance filter on delivery, as a CAN controller does:
    # the HIL_* truth frames never reach the node (the lockstep tick does: it tells the TCU it is in lockstep,
    # its values are not inputs); the monitor saw them on the bus
    run = paper2["hev"]
    tcu = run.tcu
    assert set(tcu.latest) == set(RX_MESSAGES) - {LOCKSTEP_TICK} and tcu.lockstep and tcu.lockstep_since == 0
    assert set(tcu.rx.per_message) == set(RX_MESSAGES)
    assert tcu.ignored == 0 and tcu.rx.counts.unknown_id == 0
    codec = Codec()
    ticks = len(run.commands)
    hil = sum(math.ceil(ticks / codec.every(m)) for m in codec.by_name if m.startswith("HIL_"))  # on their cycle times
    assert sum(name.startswith("HIL_") for _, name, _ in run.frames) == hil
    # python-can's virtual bus filters in software only: there the HIL_* frames of every tick (and the frames
    # of the matrix for other nodes) reach the node and are dropped unread, before any decoding
    virtual = launch("paper-2", "hev", bus={"interface": "virtual", "channel": "hil-drop-test",
                                            "preserve_timestamps": True})
    others = [s.name for s in codec.by_name.values() if s.management is None and s.diag is None and "TCU" not in s.receivers
              and s.sender != "TCU"]
    expected = sum(math.ceil(ticks / codec.every(m)) for m in others)
    # plus, on a loaded machine, phase A of the first tick re-sent while the nodes join (the same frames again)
    extra = virtual.tcu.ignored - expected
    assert extra >= 0 and extra % len(others) == 0, (virtual.tcu.ignored, expected)
    assert virtual.summary == run.summary


def test_commands_identical_without_the_plant_truth_frames(paper2):
    """The TCU never needs HIL_*: suppressing the truth frames changes no command."""
    blind = launch("paper-2", "hev", suppress=frozenset({"HIL_ClutchThermal", "HIL_ClutchTorque"}))
    def control(commands):  # everything but the wall-clock solve time
        return [dataclasses.replace(c, mpc_solve_time_us=0.0) for c in commands]

    ref = control(paper2["hev"].commands)
    assert len(blind.commands) == len(ref)
    assert control(blind.commands) == ref
    assert not any(name in ("HIL_ClutchThermal", "HIL_ClutchTorque") for _, name, _ in blind.frames)
