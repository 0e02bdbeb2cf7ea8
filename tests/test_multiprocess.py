"""The bench as separate processes over udp_multicast, inside a private network namespace."""
from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import can
import pytest

from dbc.codec import Codec
from ecu_emulators.lockstep import stepping_nodes
from ecu_emulators.registry import NODE_NAMES, by_dbc_node
from hil_bench.launch import LaunchRun
from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario
from tcu.params import load_tcu_params

from netns import run_in_netns, stalls
from test_hil_launch import read_scalars

pytestmark = pytest.mark.slow  # whole programs, campaigns or benchmarks: pyproject.toml's markers

TCU = "$PY -m tcu $BUS --mode hev --theta-0 210"
EMU = "$PY -m ecu_emulators $BUS --scenario paper-2"


def figures(pattern: str, text: str) -> tuple[float, float, float]:
    m = re.search(pattern + r" p50/p99/max (\d+)/(\d+)/(\d+) us", text)
    assert m, text
    return tuple(float(x) for x in m.groups())


#: This machine is a VM whose vCPUs are sometimes descheduled for 40-140 ms (benchmarks/
#: bench_realtime.py measures it with a sleep-only baseline; ``vmstat`` shows 10-40 % steal time at times). A stall
#: of the emulators' process longer than 3 cycles is, to the TCU, a lost plant: it rightly goes to SafeState and
#: the launch is over (without a fault injected the emulators then exit with status 1, the launch failed; the
#: scripts write a status other than 0 to ``emu.rc``). A real-time run that shows exactly that (the TCU says which
#: inputs it lost) while a witness beside it (``watch_stalls``, tests/stall_watch.py: a process that only sleeps)
#: woke up :data:`STALL_MS` or more late is repeated, up to ATTEMPTS times, and when every attempt was cut so the
#: test is skipped, saying so: the machine gave no real time to test. A cut the witness saw no stall for is the
#: bench's own (one node's stall: the emulators' summary once summed the whole run every second) and fails at once.
ATTEMPTS = 3
#: a witness's wake-up this late excuses a cut run, ms
STALL_MS = 10.0


class RetriedOnPlatformStall(UserWarning):
    """A real-time run was cut by a stall of the VM and repeated."""


def platform_stall(d: Path, what: str) -> str:
    """Why the cut run in ``d`` (``what``) is the platform's: the witness's stalls; else the test fails here."""
    seen = stalls(d)
    worst = max(seen, default=0.0)
    if worst < STALL_MS:
        pytest.fail(f"{what}, and the stall witness beside it saw no stall of {STALL_MS:g} ms or more (its "
                    f"worst {worst:.0f} ms): the bench stalled itself", pytrace=False)
    return f"{what}; the witness saw {len(seen)} stalls of 8 ms or more, the worst {worst:.0f} ms"


def repeated_or_skipped(attempt: int, why: str) -> None:
    """After a cut ``attempt`` excused by :func:`platform_stall`: said in the test report's warnings summary (a
    retry is news), and after the last one the test skipped."""
    warnings.warn(f"real-time attempt {attempt} of {ATTEMPTS} repeated: {why}", RetriedOnPlatformStall)
    if attempt == ATTEMPTS:
        pytest.skip(f"every one of {ATTEMPTS} real-time runs was cut by a platform stall (the last: {why})")


def real_time(tmp_path, script: str, check, run_end_s: float, safe_state_matters: bool = True) -> None:
    for attempt in range(1, ATTEMPTS + 1):
        d = tmp_path / f"attempt{attempt}"
        d.mkdir()
        r = run_in_netns("watch_stalls; " + script, d)
        assert r.returncode == 0, r.stderr
        # SafeState while the plant still ran (after its end the TCU rightly sees it gone)
        cut = [l for l in r.stderr.splitlines()
               if (m := re.match(r"tcu: SafeState at t=([\d.]+) s", l)) and float(m.group(1)) < run_end_s - 0.1]
        if not cut or not safe_state_matters:
            assert not (d / "emu.rc").exists(), r.stderr  # the emulators' status: 0
            check(d, r)
            return
        repeated_or_skipped(attempt, platform_stall(d, f"the TCU went to SafeState: {cut[0]}"))


@pytest.mark.realtime
def test_real_time_separate_processes_lock_up_and_the_trace_decodes(tmp_path):
    real_time(tmp_path, f"""
        {TCU} --save tcu.rrd 2> tcu.err & T=$!
        sleep 1
        {EMU} --realtime --duration 4 --log trace.blf --json emu.json 2> emu.err || echo $? > emu.rc
        stop $T tcu.err; wait $T || test $? -eq 143  # stopped by SIGTERM, cleanly
        cat emu.err tcu.err >&2
    """, check_real_time_run, run_end_s=4.0)


def check_real_time_run(tmp_path, r):
    doc = json.loads((tmp_path / "emu.json").read_text())
    (run,) = doc["runs"]
    assert run["lockup_time_s"] is not None and run["lockup_time_s"] < 3.0
    assert run["omega_e_min_rad_s"] >= 80.0
    assert run["theta_cm_rise_C"] < 30.0  # the EM assisted: 18-19 K in lockstep
    lat = figures("latency", r.stderr)
    overruns = {m.group(1): int(m.group(2)) for m in re.finditer(r"(\w+): \d+ ticks, (\d+) overruns", r.stderr)}
    assert set(overruns) == {*NODE_NAMES, "tcu"}
    print(f"\nreal time, separate processes: TCU latency p50/p99/max {lat} us, overruns {overruns}")
    codec = Codec()
    names = set()
    n = 0
    for msg in can.LogReader(str(tmp_path / "trace.blf")):
        codec.db.decode_message(msg.arbitration_id, decode_choices=False, data=bytes(msg.data))
        names.add(codec.by_id[msg.arbitration_id].name)
        n += 1
    # no sync frame in real time, no tester on this bus
    assert names == {s.name for s in codec.by_name.values() if s.diag is None} - {"HIL_Sync"}
    periodic = [s.name for s in codec.by_name.values() if s.cycle_time_s > 0 and s.name != "HIL_Sync"]
    assert n > sum(350 / codec.every(m) for m in periodic)  # 3.5 s of every message on its cycle time


@pytest.mark.realtime
def test_real_time_emulators_end_a_stop_and_go_cycle_when_its_driver_is_done(tmp_path):
    """``python -m ecu_emulators --realtime`` with a stop-and-go scenario (two launches, 3 s gaps, ~19 s) and the
    TCU beside it: the emulators end the run 2 s after the last stop, not at the 60 s of --duration."""
    from test_stop_and_go import _short_cycle

    short = _short_cycle(tmp_path, 2)

    def check(d, r):
        doc = json.loads((d / "emu.json").read_text())
        (run,) = doc["runs"]
        assert doc["complete"] is True and doc["status"] == 0, r.stderr
        assert [x["launch"] for x in run["launches"]] == [1, 2] and run["failure"] is None, run["launches"]
        assert all(x["lockup_time_s"] is not None for x in run["launches"])
        assert 12.0 < run["duration_s"] < 30.0, run["duration_s"]  # the cycle's end, not the duration's
        steps = [float(m.group(1)) for m in re.finditer(r"t=\s*([\d.]+)/60 s", r.stderr)]
        assert steps and max(steps) < 30.0, r.stderr

    real_time(tmp_path, f"""
        $PY -m tcu $BUS --mode hev --theta-0 120 --scenario stop-and-go 2> tcu.err & T=$!
        sleep 1
        $PY -m ecu_emulators $BUS --scenarios {short} --scenario stop-and-go --mode hev --realtime --duration 60 \\
            --json emu.json 2> emu.err || echo $? > emu.rc
        stop $T tcu.err; wait $T || test $? -eq 143
        cat emu.err tcu.err >&2
    """, check, run_end_s=17.0)


def test_lockstep_across_processes_gives_the_in_process_summary_under_spoofed_syncs(tmp_path):
    """The issue's lockstep attack: after every HIL_Sync, five forged ones with the next SimTick (E2E valid,
    authenticator guessed). Every emulator rejects them: the result is the in-process one to the last digit."""
    r = run_in_netns(f"""
        trap 'kill $(jobs -p) 2> /dev/null || true' EXIT
        {TCU} 2> tcu.err & T=$!
        $PY {Path(__file__).with_name('udp_attacker.py')} syncs 30 > attack.json 2> attack.err & A=$!
        {EMU} --lockstep --json emu.json 2> emu.err
        kill -TERM $T $A; wait $T || test $? -eq 143; wait $A || true
        cat emu.err tcu.err >&2
    """, tmp_path)
    assert r.returncode == 0, r.stderr
    (across,) = json.loads((tmp_path / "emu.json").read_text())["runs"]
    inproc = LaunchRun(get_scenario("paper-2"), "hev", load_vehicle(), load_tcu_params()).run()
    assert across["mode"] is None  # the emulators do not know the TCU's mode
    # not told --lockstep: it took the master's first authentic tick, before its first step, and not the forged ones
    assert "tcu: lockstep: an authentic HIL_Sync after 0 steps" in r.stderr, r.stderr
    assert {k: v for k, v in across.items() if k != "mode"} == {k: v for k, v in inproc.items() if k != "mode"}
    stepping = [by_dbc_node()[n].name for n in stepping_nodes(Codec())]  # the emulators on the tick
    rejected = [int(x) for x in re.findall(rf"^  (?:{'|'.join(stepping)}) .* auth (\d+)", r.stderr, re.M)]
    assert len(rejected) == len(stepping) and min(rejected) > 1000, r.stderr  # the forged syncs arrived, and were rejected


@pytest.mark.realtime
def test_sigterm_mid_launch_leaves_a_complete_recording_and_trace(tmp_path):
    real_time(tmp_path, f"""
        {TCU} --save tcu.rrd 2> tcu.err & T=$!
        sleep 1
        {EMU} --realtime --duration 30 --save emu.rrd --log trace.blf 2> emu.err & E=$!
        # mid-launch by the plant's own clock (its progress line), not a fixed sleep: on a loaded
        # machine the emulators take 1-2 s to start
        for i in $(seq 300); do grep -q "t=  2.00" emu.err && break; sleep 0.1; done
        stop $T tcu.err; wait $T || test $? -eq 143  # stopped by SIGTERM, cleanly
        sleep 0.3
        stop $E emu.err; wait $E || echo "emulators exited with $?" >&2
        cat emu.err tcu.err >&2
    """, check_sigterm_run, run_end_s=30.0)


def check_sigterm_run(tmp_path, r):
    assert "interrupted (SIGTERM): stopping cleanly" in r.stderr
    assert "emulators exited with 143" in r.stderr  # the one convention of dbc/cli.py: 128 + SIGTERM
    theta = read_scalars(str(tmp_path / "emu.rrd"), "/paper-2/hev/plant/theta_cm")
    assert len(theta) > 100 and 1.0 < theta[-1][0] < 30.0
    est = read_scalars(str(tmp_path / "tcu.rrd"), "/paper-2/hev/tcu/theta_cm_hat")
    assert len(est) > 100
    frames = list(can.LogReader(str(tmp_path / "trace.blf")))
    assert frames and frames[-1].timestamp - frames[0].timestamp > 1.5
    codec = Codec()
    motor = [codec.db.decode_message(m.arbitration_id, decode_choices=False, data=bytes(m.data))
             for m in frames if m.arbitration_id == 0x102]
    # the TCU's last word before it went: EM torque 0, EM disabled
    assert motor[-1]["MotorTorqueRequest"] == 0.0 and motor[-1]["MotorEnable"] == 0
    assert max(m["MotorTorqueRequest"] for m in motor) > 100.0  # it was assisting before


def test_a_launch_that_did_not_lock_up_or_went_to_safe_state_exits_1_and_says_why(tmp_path):
    """Issue 23: the README's two-process flow ended "not locked" and the emulators exited 0. A launch cut short
    (lockstep, 1 s: no lock-up yet) and one whose TCU went to SafeState (real time, the engine ECU not on the
    bus) exit 1, their JSON saying why; the same short launch with a fault injected is the fault's result: 0."""
    r = run_in_netns(f"""
        trap 'kill $(jobs -p) 2> /dev/null || true' EXIT
        {TCU} 2> tcu1.err & T=$!
        rc=0; {EMU} --lockstep --duration 1 --json short.json 2> short.err || rc=$?; echo "short $rc" >> codes
        stop $T tcu1.err; wait $T || true
        {TCU} 2> tcu2.err & T=$!
        rc=0; {EMU} --lockstep --duration 1 --json faulted.json --fault drop:VEH_RoadLoad@0.9+0.05 2> faulted.err \
            || rc=$?; echo "faulted $rc" >> codes
        stop $T tcu2.err; wait $T || true
        {TCU} 2> tcu3.err & T=$!
        sleep 1
        rc=0; {EMU} --realtime --nodes plant,clutch,inverter --duration 2 --json safe.json 2> safe.err || rc=$?
        echo "safe $rc" >> codes
        stop $T tcu3.err; wait $T || true
        cat short.err faulted.err safe.err >&2
    """, tmp_path)
    assert r.returncode == 0, r.stderr
    codes = dict(line.split() for line in (tmp_path / "codes").read_text().splitlines())
    assert codes == {"short": "1", "faulted": "0", "safe": "1"}, (codes, r.stderr)
    docs = {k: json.loads((tmp_path / f"{k}.json").read_text()) for k in codes}
    short, faulted, safe = docs["short"], docs["faulted"], docs["safe"]
    assert short["complete"] and short["status"] == 1 and short["runs"][0]["lockup_time_s"] is None
    assert re.fullmatch(r"the launch failed: no lock-up within 0\.\d\d s of the launch request \(Slipping at the end\)",
                        short["failure"]), short["failure"]
    assert short["failure"] in (tmp_path / "short.err").read_text()
    # the fault explains it: the run's failure (the road load dropped, lost to the TCU), not the program's
    assert faulted["status"] == 0 and faulted["failure"] is None
    assert faulted["runs"][0]["safe_state_cause"] == "VEH_RoadLoad_lost" and faulted["runs"][0]["failure"]
    # the engine ECU's status never came (ECM_Status_missing); on a loaded machine a stall of the real-time
    # emulators can make another input lost first (CLU_Status_lost, seen in CI): either way an input's loss
    assert safe["status"] == 1 and re.fullmatch(r"\w+_Status_(missing|lost)", safe["runs"][0]["safe_state_cause"])
    assert safe["failure"] == f"the launch failed: {safe['runs'][0]['failure']}" and "SafeState at" in safe["failure"]


def test_tcu_without_vcan0_exits_2_and_says_how_to_create_it():
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "tcu"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "'socketcan' channel 'vcan0'" in r.stderr and "ip link add dev vcan0 type vcan" in r.stderr
    assert "ip link set up vcan0" in r.stderr and "--interface udp_multicast" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.realtime
def test_a_flood_at_the_bus_limit_leaves_the_launch_completing_in_real_time(tmp_path):
    """4000 foreign 8-byte frames a second, what 500 kbit/s carries at most (135 bits each): the TCU drops them
    unread, never overruns in CPU time, and the launch locks up as without them."""
    real_time(tmp_path, f"""
        {TCU} 2> tcu.err & T=$!
        sleep 1
        {EMU} --realtime --duration 6 --json emu.json --fault babble:0x001@0+6,rate=4000 2> emu.err || echo $? > emu.rc
        stop $T tcu.err; wait $T || test $? -eq 143  # stopped by SIGTERM, cleanly
        cat emu.err tcu.err >&2
    """, check_flood_run, run_end_s=6.0)


def check_flood_run(tmp_path, r):
    """No overrun of the TCU's own making: its task's CPU time never exceeds the 10 ms period (wall-time
    overruns, printed too, also count the VM's stalls; bench_realtime.py sets them against a baseline)."""
    m = re.search(r"tcu: (\d+) ticks, (\d+) overruns \((\d+) in CPU time\)", r.stderr)
    assert m, r.stderr
    unknown = int(re.search(r"tcu: \d+ control steps.*unknown id (\d+)", r.stderr).group(1))
    assert 23000 <= unknown <= 24100  # the flood, 4000 frames/s for 6 s, reached the TCU and was dropped unread
    steps, wall_overruns, cpu_overruns = (int(g) for g in m.groups())
    assert steps >= 590 and cpu_overruns == 0, r.stderr
    (run,) = json.loads((tmp_path / "emu.json").read_text())["runs"]
    assert run["lockup_time_s"] is not None and run["lockup_time_s"] < 3.0 and run["omega_e_min_rad_s"] >= 80.0
    print(f"\nflood: TCU {steps} steps, {cpu_overruns} overruns in CPU time ({wall_overruns} in wall time), "
          f"{unknown} foreign frames dropped, lock-up {run['lockup_time_s']} s; latency p50/p99/max "
          f"{figures('latency', r.stderr)} us")


def test_lockstep_waits_for_a_late_tcu_and_a_restarted_one_rejoins(tmp_path):
    r = run_in_netns(f"""
        {EMU} --lockstep --tick-timeout 30 --json emu.json 2> emu.err & E=$!   # the new TCU's start-up, loaded
        sleep 2                                  # the plant waits at tick 0 for the TCU
        {TCU} --max-steps 150 2> tcu1.err        # the TCU goes away mid-launch ...
        sleep 0.5
        {TCU} 2> tcu2.err & T=$!                 # ... and a new one takes its place
        trap 'kill $(jobs -p) 2> /dev/null || true' EXIT    # nothing left running (holding our pipes), whatever fails
        rc=0; wait $E || rc=$?; echo $rc > emu.rc
        stop $T tcu2.err; wait $T || test $? -eq 143  # stopped by SIGTERM, cleanly
        cat emu.err tcu1.err tcu2.err >&2
    """, tmp_path)
    assert r.returncode == 0, r.stderr
    assert "ran 400 ticks" in r.stderr
    doc = json.loads((tmp_path / "emu.json").read_text())
    (run,) = doc["runs"]
    # the leaving TCU's last word is SafeState (its safe command) with no fault injected: the launch failed
    # there, whatever the new TCU makes of it, and the emulators say so (status 1)
    assert (tmp_path / "emu.rc").read_text().strip() == "1" and doc["complete"], r.stderr
    assert re.fullmatch(r"the launch failed: SafeState at 1\.\d\d s: unknown", doc["failure"]), doc["failure"]
    steps = [int(x) for x in re.findall(r"tcu: (\d+) control steps", r.stderr)]
    # exactly one step per plant tick, also while the second TCU joins (the master's re-sends are the same
    # frames, dropped by who has them) and with authentication on across the restart. The leaving TCU puts
    # its safe command on the bus as it goes; on a loaded machine those frames reach the plant after it has
    # started tick 150, and the master takes any frame on an answer id as the answer (a known limitation of
    # the lockstep protocol): tick 150 then runs on that safe command and the new TCU steps 249 times
    assert steps[0] == 150 and steps[1] in (249, 250), steps
    assert run["constraint_violations"] == 0
    # the second TCU authenticated its inputs (it asked for their freshness; nothing replayed got in) and the
    # actuators took its requests (the first TCU's last freshness is below the second's)
    tcu2 = (tmp_path / "tcu2.err").read_text()
    # neither was told --lockstep; the first heard the first tick, the second the tick re-sent before the
    # speed frame it joined on
    assert "tcu: lockstep: an authentic HIL_Sync after 0 steps" in (tmp_path / "tcu1.err").read_text()
    assert "tcu: lockstep: an authentic HIL_Sync after 0 steps" in tcu2, tcu2
    ok = int(re.search(r"control steps .*; rx ok (\d+)", tcu2).group(1))
    unsynced = int(m.group(1)) if (m := re.search(r"control steps .*dropped: .*unsynced (\d+)", tcu2)) else 0
    # its six inputs and the tick every step: valid, but the few that came before their freshness was known
    # (dropped as unsynced: the tick's frames and their re-sends, the tick and three car frames each, while it
    # asked; measured 9 with 250 steps, rx ok 1800)
    assert "SecOC on" in tcu2 and ok + unsynced >= 7 * steps[1] and unsynced <= 16, tcu2
    assert " auth " not in tcu2, tcu2
    ecm = re.search(r"^  ecm .*$", r.stderr, re.M).group(0)
    # its crank speed and tick frames (800) and the requests of both TCUs (all but the few of the hand-over)
    assert int(re.search(r"rx ok (\d+)", ecm).group(1)) >= 3 * 400 - 5 and " auth " not in ecm, ecm
