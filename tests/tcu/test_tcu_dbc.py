"""The TCU's names agree with the DBC, read by an independent parser (canmatrix, not cantools)."""
from __future__ import annotations

import math

import canmatrix.formats
import pytest

from dbc import DBC_PATH
from dbc.codec import Codec
from dbc.secoc import SECOC_SIGNALS
from tcu.bus_io import (LIMITS_HEV, LOCKSTEP_TICK, MEASUREMENT_FIELDS, NODE, REQUIRED, REQUIRED_HEV, RX_MESSAGES,
                        SAFE_VALUES, TX_MESSAGES, TcuNode, command_frames, measurement)
from tcu.control import make_controller
from tcu.interface import LaunchPhase, MpcStatus
from tcu.params import load_tcu_params

DB = canmatrix.formats.loadp_flat(str(DBC_PATH))
PRM = load_tcu_params()


@pytest.mark.parametrize("enum,message,signal", [(LaunchPhase, "TCU_EngineRequest", "LaunchPhase"),
                                                 (MpcStatus, "TCU_Status", "MpcStatus")])
def test_enums_are_the_dbc_value_tables(enum, message, signal):
    table = DB.frame_by_name(message).signal_by_name(signal).values
    assert {int(k): v for k, v in table.items()} == {m.value: m.name for m in enum}


#: the application's messages: not SecOC's own (its freshness challenge and syncs, dbc/secoc.py), not the
#: diagnostics (UDS on ISO-TP, dbc/diag/link.py)
FRAMES = [f for f in DB.frames if f.attribute("SecOCManagement", DB) in (None, "None")
          and f.attribute("DiagRequest", DB) in (None, "No") and f.attribute("DiagResponse", DB) in (None, "No")]


def test_receive_and_transmit_sets_are_the_dbcs():
    rx = {f.name for f in FRAMES if any(NODE in s.receivers for s in f.signals)}
    tx = {f.name for f in FRAMES if NODE in f.transmitters}
    assert set(RX_MESSAGES) == rx and set(TX_MESSAGES) == tx
    assert set(REQUIRED) | set(REQUIRED_HEV) <= rx
    # no truth frame of the bench; its lockstep tick only to know a master waits (not its SimTick)
    assert [m for m in rx if m.startswith("HIL_")] == [LOCKSTEP_TICK]
    assert NODE not in DB.frame_by_name(LOCKSTEP_TICK).signal_by_name("SimTick").receivers


def test_the_control_period_is_the_dbc_cycle_time_and_the_mpc_sampling_time():
    cycles = {DB.frame_by_name(m).cycle_time for m in TX_MESSAGES}
    assert cycles == {round(PRM.mpc.Ts * 1000)}


def test_the_frames_the_tcu_builds_and_reads_use_the_dbc_signals():
    cmd = make_controller("mpc", PRM, "hev", 200.0).safe_command()
    for name, values in command_frames(cmd):
        payload = {s.name for s in DB.frame_by_name(name).signals} - {"CRC", "AliveCounter", *SECOC_SIGNALS}
        assert set(values) == payload
    latest = {m: {s.name: 1.0 for s in DB.frame_by_name(m).signals} for m in RX_MESSAGES}
    meas = measurement(latest, 0.0, awaiting=())
    assert meas.valid and all(math.isfinite(x) for x in (meas.omega_e, meas.omega_c, meas.T_w, meas.x_to_actual_mm))


@pytest.mark.parametrize("degraded", [(), LIMITS_HEV])
def test_the_measurement_sets_every_field_and_is_the_dataclass_built_from_them(degraded):
    """measurement() fills the frozen dataclass's __dict__ directly: every field of TcuMeasurement is set (a field
    added to the dataclass and not to measurement() fails here), it equals TcuMeasurement(**its fields) and stays
    frozen; each signal lands in its field (distinct values), the safe values over a degraded input's."""
    import dataclasses

    from tcu.interface import TcuMeasurement

    values = iter(range(1, 10_000))
    latest = {m: {s.name: float(next(values)) for s in DB.frame_by_name(m).signals} for m in RX_MESSAGES}
    meas = measurement(latest, 0.25, lost=("CLU_Status",), degraded=degraded)
    assert set(vars(meas)) == MEASUREMENT_FIELDS == {f.name for f in dataclasses.fields(TcuMeasurement)}
    assert meas == TcuMeasurement(**vars(meas)) and hash(meas) == hash(TcuMeasurement(**vars(meas)))
    with pytest.raises(dataclasses.FrozenInstanceError):
        meas.omega_e = 0.0  # type: ignore[misc]
    assert (meas.t, meas.omega_e, meas.omega_c, meas.T_w) == (0.25, latest["ECM_Status"]["EngineSpeed"],
                                                              latest["VEH_Speeds"]["ClutchSpeed"],
                                                              latest["VEH_RoadLoad"]["RoadLoadTorque"])
    assert not meas.valid and meas.lost_inputs == ("CLU_Status",) and meas.degraded_inputs == degraded
    bms = SAFE_VALUES["BMS_Status"] if degraded else latest["BMS_Status"]
    assert meas.I_dis_max == bms["DischargeCurrentLimit"] and meas.soc_pct == latest["BMS_Status"]["StateOfCharge"]


def test_a_controller_for_another_period_is_refused(tmp_path):
    import can
    import dataclasses

    c = make_controller("pi", dataclasses.replace(PRM, mpc=dataclasses.replace(PRM.mpc, Ts=0.02)), "ice")
    bus = can.Bus(interface="virtual", channel="tcu-dbc-period")
    try:
        with pytest.raises(ValueError, match="GenMsgCycleTime"):
            TcuNode(bus, Codec(), c)
    finally:
        bus.shutdown()
