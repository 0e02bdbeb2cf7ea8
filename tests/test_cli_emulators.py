"""``python -m ecu_emulators``: help, usage errors (status 2, no traceback), missing vcan0."""
from __future__ import annotations

import subprocess
import sys

import pytest

from ecu_emulators.params import DEFAULT_VEHICLE


def run(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "ecu_emulators", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_help_documents_every_option():
    r = run("--help")
    assert r.returncode == 0
    for opt in ("--nodes", "--scenario", "--lockstep", "--realtime", "--duration", "--params", "--channel",
                "--interface", "--bitrate", "paper-1", "paper-2", "flat", "vcan0"):
        assert opt in r.stdout, opt


@pytest.mark.parametrize("args, needle", [
    (("--scenario", "moon", "-i", "virtual"), "unknown scenario 'moon'"),
    (("--nodes", "plant,gearbox", "-i", "virtual"), "unknown node 'gearbox'"),
    (("--duration", "-1", "-i", "virtual"), "--duration"),
    (("--params", "/nonexistent/vehicle.toml", "-i", "virtual"), "/nonexistent/vehicle.toml: file not found"),
])
def test_usage_errors_exit_2_without_traceback(args, needle):
    r = run(*args)
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr
    assert "Traceback" not in r.stderr


def test_parameter_file_with_a_missing_key_or_wrong_unit_is_named(tmp_path):
    text = DEFAULT_VEHICLE.read_text()
    missing = tmp_path / "missing.toml"
    missing.write_text("\n".join(line for line in text.splitlines() if not line.startswith("tau_c ")))
    r = run("--params", str(missing), "-i", "virtual")
    assert r.returncode == 2 and "[clutch_actuator].tau_c: missing" in r.stderr and "Traceback" not in r.stderr
    wrong = tmp_path / "wrong.toml"
    wrong.write_text(text.replace('tau_m = { value = 0.05, unit = "s"', 'tau_m = { value = 50, unit = "ms"'))
    r = run("--params", str(wrong), "-i", "virtual")
    assert r.returncode == 2 and "[inverter].tau_m: unit 'ms' where 's' was expected" in r.stderr


def test_missing_vcan0_says_how_to_create_it():
    # this machine's kernel has no CAN: the socketcan default cannot open
    r = run("--duration", "0.1")
    assert r.returncode == 2
    assert "'socketcan' channel 'vcan0'" in r.stderr
    assert "ip link add dev vcan0 type vcan" in r.stderr and "ip link set up vcan0" in r.stderr
    assert "--interface udp_multicast" in r.stderr
    assert "Traceback" not in r.stderr


def test_lockstep_without_a_tcu_names_the_silent_node():
    r = run("-i", "virtual", "--duration", "0.1", "--join-timeout", "1")
    assert r.returncode == 1
    assert "TCU sent no TCU_ClutchRequest, TCU_EngineRequest, TCU_MotorRequest" in r.stderr


@pytest.mark.parametrize("spec, needle", [
    ("explode:ECM_Status", "unknown fault kind 'explode'"),
    ("drop:TCU_MotorRequest", "sent by TCU, not by an emulator"),
    ("noise:ECM_Status.Bogus,sigma=1", "needs MESSAGE.SIGNAL"),
    ("drop:ECM_Status@soon", "is not START or START+DURATION"),
    ("babble:0x001,rate=1e9", "option rate=1e9"),
])
def test_unknown_fault_spec_is_refused_before_anything_starts(spec, needle):
    r = run("-i", "virtual", "--fault", spec)
    assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr


def test_scenario_file_faults_are_checked_and_injected(tmp_path):
    from ecu_emulators.scenario import DEFAULT_SCENARIOS
    text = DEFAULT_SCENARIOS.read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('[flat]\n', '[flat]\nfaults = ["drop:Nothing@1"]\n'))
    r = run("-i", "virtual", "--scenarios", str(bad), "--scenario", "flat")
    assert r.returncode == 2 and "[flat].faults" in r.stderr and "unknown message 'Nothing'" in r.stderr
    from hil_bench.launch import LaunchRun
    from ecu_emulators.params import load_vehicle
    from ecu_emulators.scenario import load_scenarios
    from tcu.params import load_tcu_params
    good = tmp_path / "good.toml"
    good.write_text(text.replace('[paper-2]\n', '[paper-2]\nfaults = ["die:ecm@1.0+0.2"]\n'))
    run_ = LaunchRun(load_scenarios(good)["paper-2"], "hev", load_vehicle(), load_tcu_params())
    run_.run()
    ecm_times = [t for t, n, _ in run_.frames if n == "ECM_Status"]
    assert not any(1.0 <= t < 1.2 - 1e-9 for t in ecm_times) and any(t >= 1.2 for t in ecm_times)
