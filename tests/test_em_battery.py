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
