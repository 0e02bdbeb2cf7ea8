"""The EM's losses and heat and the 48 V pack in a launch on the bus (issue 21, items 1-2): energy balance, the
BMS's status on its own cycle time, the winding's derating, the inverter inside the BMS's limit."""
from __future__ import annotations

import dataclasses
import math

import pytest

from dbc.codec import Codec
from ecu_emulators.inverter.model import Inverter, battery_torque
from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario
from hil_bench.launch import LaunchRun
from tcu.params import load_tcu_params

VEHICLE, TCU = load_vehicle(), load_tcu_params()
CODEC = Codec()


def launch(**scenario_values) -> LaunchRun:
    sc = dataclasses.replace(get_scenario("paper-2"), **scenario_values)
    run = LaunchRun(sc, "hev", VEHICLE, TCU)
    run.run()
    return run


@pytest.fixture(scope="module")
def paper2() -> LaunchRun:
    return launch()


def test_energy_balance_shaft_plus_losses_is_the_battery_energy_within_1_percent(paper2):
    """EM shaft energy + losses (the inverter's) = the energy drawn at the pack's terminals (the BMS's
    integral of V I); the BMS hears the inverter's last current a tick later, so that last tick is left out."""
    inv, bms = paper2.nodes["inverter"].model, paper2.nodes["bms"].model
    E_em = inv.E_shaft + inv.E_loss - inv.P_dc * paper2.nodes["inverter"].dt
    assert inv.E_shaft > 10e3  # an assisted launch: 13 kJ at the shaft
    assert bms.E_net == pytest.approx(E_em, rel=0.01)
    print(f"\nenergy balance paper-2 HEV: shaft {inv.E_shaft / 1e3:.2f} kJ + losses {inv.E_loss / 1e3:.2f} kJ = "
          f"{(inv.E_shaft + inv.E_loss) / 1e3:.3f} kJ; battery {bms.E_net / 1e3:.3f} kJ "
          f"({100 * (bms.E_net / E_em - 1):+.2f} %), SOC {bms.soc * 100:.2f} %")


def test_bms_status_every_100_ms_in_lockstep_and_its_frames_decode(paper2):
    ticks = len(paper2.commands)
    frames = [v for _, name, v in paper2.frames if name == "BMS_Status"]
    assert CODEC.by_name["BMS_Status"].cycle_time_s == pytest.approx(0.1)
    assert len(frames) == math.ceil(ticks / CODEC.every("BMS_Status"))
    inv = [v for _, name, v in paper2.frames if name == "INV_Status"]
    thermal = [v for _, name, v in paper2.frames if name == "INV_Thermal"]
    assert len(inv) == ticks and len(thermal) == math.ceil(ticks / CODEC.every("INV_Thermal")) == len(frames)
    soc = [f["StateOfCharge"] for f in frames]
    assert soc[0] == pytest.approx(70.0, abs=0.2) and soc[-1] < soc[0]  # discharged by the assist
    assert min(f["PackVoltage"] for f in frames) >= 36.0
    assert max(f["PackCurrent"] for f in frames) > 100.0 and not any(f["BmsFault"] for f in frames)
    # the inverter never drew more than the BMS allowed (at the 4 A the frame carries)
    lim = min(f["DischargeCurrentLimit"] for f in frames)
    assert max(f["DcCurrent"] for f in inv) <= lim
    assert max(f["DcCurrent"] for f in inv) > 150.0


def test_a_hot_winding_derates_the_em_and_it_heats_on(paper2):
    hot = Inverter(VEHICLE.inverter, 1.33, 3.9, theta_w_0=165.0)
    assert hot.available(60.0, 46.0, 300.0) == pytest.approx(140.0 * (180 - 165) / 30)  # 70 N m
    assert Inverter(VEHICLE.inverter, 1.33, 3.9, theta_w_0=180.0).available(60.0, 46.0, 300.0) == 0.0
    p = paper2.nodes["inverter"].model
    assert p.theta_w > 60.0  # the winding heated in the launch
    winding = [v["WindingTemp"] for _, name, v in paper2.frames if name == "INV_Thermal"]
    assert winding[0] == pytest.approx(60.0, abs=0.01) and max(winding) == pytest.approx(p.theta_w, abs=0.5)


def test_the_inverter_stays_inside_a_low_discharge_limit():
    """The torque whose DC power is the BMS's limit: at 60 rad/s and 2 kW left after the iron and constant
    losses, k_cu T^2 + 60 T = 2000 -> T = (-60 + sqrt(3600 + 400)) / 0.1 = 32.46 N m (k_cu = 0.05); the DC
    current then is the limit."""
    p = VEHICLE.inverter
    assert battery_torque(p, 60.0, 2000.0) == pytest.approx((-60 + math.sqrt(3600 + 4 * 0.05 * 2000)) / 0.1)
    inv = Inverter(p, 1.33, 3.9)
    V, I_lim, w = 44.0, (2000.0 + p.k_fe * 60.0 + p.P_0) / 44.0, 60.0
    for _ in range(200):
        inv.step(0.01, 140.0, True, w, V, I_lim)
        assert inv.I_dc <= I_lim + 1e-9
    assert inv.T_m == pytest.approx(32.46, abs=0.01) and inv.I_dc == pytest.approx(I_lim) and inv.limited_s > 1.9


# ------------------------------------------------------------------------------- the TCU inside the limits (item 4)
@pytest.fixture(scope="module")
def tradeoff(paper2) -> dict[str, dict]:
    """paper-2 HEV at 70 % and 60 degC (the default), at 25 % and with a 165 degC winding: in process, lockstep."""
    return {"70 %": paper2.summary, "25 %": launch(soc_0_pct=25.0).summary,
            "165 degC": launch(theta_w_0_C=165.0).summary}


@pytest.mark.parametrize("case", ["25 %", "165 degC"])
def test_a_low_soc_or_a_hot_winding_limits_the_assist_and_the_clutch_heats_more(tradeoff, case):
    full, cut = tradeoff["70 %"], tradeoff[case]
    print(f"\npaper-2 HEV {case}: rise {cut['theta_cm_rise_C']} K (70 %: {full['theta_cm_rise_C']} K), assist limited "
          f"{cut['em_assist_limited_s']} s, battery {cut['battery_energy_Wh']} Wh ({full['battery_energy_Wh']} Wh)")
    assert full["em_assist_limited_s"] == 0.0 and cut["em_assist_limited_s"] > 1.0  # cut for most of the launch
    assert cut["theta_cm_rise_C"] > full["theta_cm_rise_C"] + 3.0
    assert cut["battery_energy_Wh"] < full["battery_energy_Wh"]
    assert cut["em_torque_max_Nm"] < full["em_torque_max_Nm"]
    assert cut["failure"] is None and cut["lockup_time_s"] is not None  # it still launches


def test_the_reserve_takes_the_whole_assist_at_25_percent_and_the_derating_half_at_165_degC(tradeoff):
    """The SOC reserve (tcu.toml [battery]: none at and below 25 %) and the winding's derating (150 -> 180 degC:
    70 N m at 165 degC; the winding cools here towards its housing, which starts where 165 degC would hold it, and
    the bound follows: 84 N m at 162 degC)."""
    assert tradeoff["25 %"]["em_torque_max_Nm"] <= 1.0
    assert 65.0 <= tradeoff["165 degC"]["em_torque_max_Nm"] <= 140.0 * (180.0 - 160.0) / 30.0


def test_pack_voltage_and_winding_stay_inside_their_limits(tradeoff):
    for case, s in tradeoff.items():
        assert s["pack_voltage_min_V"] >= 36.0, case  # LV 148's lowest operating voltage, the BMS's 12 x 3.0 V
        assert s["em_winding_peak_C"] <= 180.0, case  # insulation class H
