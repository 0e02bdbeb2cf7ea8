"""Issue 11's attacks across processes, over ``udp_multicast`` in a private network namespace: every frame and
datagram goes through the real ``recv()`` of the interface (python-can's, through :mod:`dbc.udp`)."""
from __future__ import annotations

import json
import re
from pathlib import Path

import can
import pytest

from dbc.codec import Codec
from ecu_emulators.registry import NODE_NAMES
from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario
from hil_bench.launch import LaunchRun
from tcu.params import load_tcu_params

from netns import run_in_netns
from test_multiprocess import ATTEMPTS, EMU, TCU, figures, platform_stall, real_time, repeated_or_skipped

pytestmark = pytest.mark.slow  # whole programs, campaigns or benchmarks: pyproject.toml's markers

ATTACKER = f"$PY {Path(__file__).with_name('udp_attacker.py')}"
CHALLENGE_ID = Codec().by_name["SEC_FvChallenge"].frame_id


def rx_line(text: str, node: str) -> dict[str, int]:
    """The receive counters a node printed at exit (``RxCounters.line``), by kind."""
    pattern = rf"^\s*{node}\s+rx ok (\d+), lost (\d+), repeats (\d+), dropped: (.*)$" if node != "tcu" else \
        r"^tcu: \d+ control steps.*; rx ok (\d+), lost (\d+), repeats (\d+), dropped: (.*)$"
    m = re.search(pattern, text, re.M)
    assert m, (node, text)
    counts = {"ok": int(m.group(1)), "lost": int(m.group(2)), "repeat": int(m.group(3))}
    counts.update({k.strip().replace(" ", "_"): int(v) for k, v in re.findall(r"([a-z ]+?) (\d+)(?:,|$)", m.group(4))})
    return counts


#: one real-time launch under attack, its TCU killed a second in (run in a fresh namespace each attempt)
MALFORMED_RUN = f"""
        trap 'kill $(jobs -p) 2> /dev/null || true' EXIT    # nothing left running, whatever fails
        {TCU} 2> tcu.err & T=$!
        $PY -m tcu -i udp_multicast -c 239.74.163.3 --mode hev 2> tcu3.err & T3=$!
        sleep 1
        {EMU} --realtime --duration 5 --log trace.blf 2> emu.err & E=$!
        # from 0.4 s into the run: a flood from the first tick, while the launch starts, made the clutch actuator
        # follow its first request 30-40 ms late in about 1 run in 6 (SafeState at 0.25 s, nothing left to test)
        {ATTACKER} malformed 6 40 > attack.json 2> attack.err & A=$!
        until grep -q "t=  1.00/5 s" emu.err; do sleep 0.02; done
        kill -0 $T && echo "tcu alive" >> codes
        kill -KILL $T                            # the TCU dies a second into the launch, the EM assisting
        rc=0; wait $E || rc=$?; echo "emu $rc" >> codes
        rc=0; wait $A || rc=$?; echo "attacker $rc" >> codes
        kill -TERM $T3; rc=0; wait $T3 || rc=$?; echo "tcu3 $rc" >> codes
        cat emu.err tcu3.err attack.err >&2
"""


@pytest.mark.realtime
def test_no_datagram_kills_a_node_spoofed_syncs_are_not_read_in_real_time_and_groups_are_apart(tmp_path):
    """One real-time launch, everything at once: a rogue process sends, every 10 ms, frames that are not valid
    CAN, datagrams that are not frames, random fuzz, and after every INV_Status a HIL_Sync with a huge SimTick;
    the TCU is killed (SIGKILL) mid-launch; a second TCU listens on another multicast group of the same port."""
    codec = Codec()
    for attempt in range(1, ATTEMPTS + 1):
        d = tmp_path / f"attempt{attempt}"
        d.mkdir()
        r = run_in_netns("watch_stalls; " + MALFORMED_RUN, d)
        assert r.returncode == 0, r.stderr
        frames = [(m.timestamp, codec.by_id[m.arbitration_id].name, m) for m in can.LogReader(str(d / "trace.blf"))
                  if m.arbitration_id in codec.by_id and len(m.data) == codec.by_id[m.arbitration_id].length]
        engine = codec.by_name["TCU_EngineRequest"].message
        phases = [engine.decode(bytes(m.data[:8]), decode_choices=False)["LaunchPhase"] for _, n, m in frames
                  if n == "TCU_EngineRequest"]
        t_dead = max(t for t, n, _ in frames if n.startswith("TCU_"))
        motor = [codec.by_name[n].message.decode(bytes(m.data[:8]))["MotorTorqueActual"] for t, n, m in frames
                 if n == "INV_Status" and t > t_dead]
        if phases[-1] == 1 and motor and motor[0] > 20.0:  # Slipping, the EM assisting: what the test is about
            break
        # a stall of this VM longer than 3 cycles (benchmarks/bench_realtime.py) is a lost plant to the TCU: it went
        # to SafeState (and back to Standby, the request held) before it was killed, and what follows its death
        # would say nothing of the emulators' fallback of an assisting EM (test_multiprocess.real_time)
        repeated_or_skipped(attempt, platform_stall(d, f"the TCU was in phase {phases[-1]} with the EM at "
                                                        f"{motor[:1]} N*m when it was killed, not Slipping with the "
                                                        f"EM assisting"))
    tmp_path = d
    assert r.returncode == 0, r.stderr
    codes = dict(line.split() for line in (tmp_path / "codes").read_text().splitlines())
    # alive to the end (the TCU on the other group stopped by our SIGTERM: 128 + 15); the emulators' status 1:
    # a launch whose TCU died did not lock up, and no fault of theirs explains it
    assert codes == {"tcu": "alive", "emu": "1", "attacker": "0", "tcu3": "143"}, (codes, r.stderr)
    assert "ecu_emulators: the launch failed: no lock-up within" in r.stderr, r.stderr
    # the forged HIL_Syncs (no key) did not make the real-time TCU take itself for one behind a lockstep master
    assert "tcu: lockstep" not in (tmp_path / "tcu.err").read_text()
    assert "ran 500 ticks" in r.stderr
    sent = json.loads((tmp_path / "attack.json").read_text())
    assert sent["huge_simtick"] > 50 and sent["garbage"] > 100 and sent["fuzz"] > 2000
    for node in NODE_NAMES:
        c = rx_line(r.stderr, node)
        # each frame that is not valid CAN by what is wrong with it, each datagram that is no frame as undecodable
        assert c.get("bad_id", 0) > 100 and c.get("dlc", 0) > 100 and c.get("fd", 0) > 100, (node, c)
        assert c.get("undecodable", 0) >= 2 * sent["garbage"] // 2, (node, c)
        assert c.get("tick", 0) == 0  # in real time no emulator reads HIL_Sync at all
    # the other group heard nothing: not a frame, not a datagram
    assert re.search(r"^tcu: 0 control steps .*rx ok 0, lost 0, repeats 0, dropped: none$", r.stderr, re.M), r.stderr
    # the TCU's death: from its last frame on, each emulator's fallback, whatever HIL_Sync says
    after = lambda name, sig, dt: [(t - t_dead, codec.by_name[name].message.decode(bytes(m.data[:8]))[sig])
                                   for t, n, m in frames if n == name and t > t_dead + dt]
    torque = after("INV_Status", "MotorTorqueActual", 0.0)  # from the EM assisting (the attempt's condition)
    ramp_s = 140.0 / load_vehicle().inverter.ramp_out_rate
    assert all(m == 0.0 for t, m in torque if t > 0.03 + ramp_s + 0.05)  # the inverter ramped out
    # the ECM's request lost: its pedal drops to 0 after the timeout, then its idle governor holds the engine at idle
    assert min(p for t, p in after("ECM_Status", "AccelPedalActual", 0.03) if t < 0.1) == 0.0
    idle = [w for t, w in after("ECM_Status", "EngineSpeed", 1.0)]
    assert idle and all(abs(w - load_vehicle().engine.omega_idle) < 10.0 for w in idle), idle[:5]
    # the clutch actuator holds where it was for hold_s after the timeout, then opens, no faster than open_rate
    # (its timeout is judged on its own task clock, which stamps a frame up to a task before it came: 0.1 s margin at
    # either end; until its timeout it still follows the last request through its lag, and a stall of its task
    # delays that timeout: once, under the host's steal, 0.05 mm of travel inside a window that began at 0.05 s)
    act = load_vehicle().clutch_actuator
    position = after("CLU_Status", "ThrowoutPosActual", 0.05)
    held = [x for t, x in position if 0.03 + 0.1 < t < act.hold_s - 0.1]
    assert held and max(held) - min(held) < 0.01
    opening = [(t, x) for t, x in position if t > 0.03 + act.hold_s + 0.05]
    assert all(x >= held[-1] - 0.01 for _, x in opening)
    assert all(x1 - x0 <= act.open_rate * 0.01 + 1e-3 for (_, x0), (_, x1) in zip(opening, opening[1:]))  # a task's step
    if len(opening) > 20:  # and over the whole of it (the trace's stamps jitter by a few ms frame to frame)
        (t0, x0), (t1, x1) = opening[0], opening[-1]
        assert x1 - x0 <= act.open_rate * (t1 - t0) * 1.1 + 0.05


def test_the_udp_bus_hears_only_its_own_group_and_no_unicast(tmp_path):
    r = run_in_netns("""$PY - <<'EOF'
import socket, can, msgpack
from dbc.bus import open_bus
mine = open_bus({"interface": "udp_multicast", "channel": "239.74.163.2"})
other = open_bus({"interface": "udp_multicast", "channel": "239.74.163.3"})
raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
frame = lambda i: msgpack.packb({"arbitration_id": i, "dlc": 1, "data": b"x", "timestamp": 0.0}, use_bin_type=True)
raw.sendto(frame(1), ("239.74.163.3", 43113))   # the other group
raw.sendto(frame(2), ("127.0.0.1", 43113))      # unicast to the port
other.send(can.Message(arbitration_id=3, data=b"y"))
raw.sendto(frame(4), ("239.74.163.2", 43113))   # its group
got = []
while (m := mine.recv(0.3)) is not None:
    got.append(m.arbitration_id)
while other.recv(0.05) is not None:
    pass
# the kernel hands a unicast datagram to one socket of those sharing the port (SO_REUSEPORT): either drops it
print("got", got, "dropped", mine._multicast.foreign + other._multicast.foreign)
EOF""", tmp_path)
    assert r.returncode == 0, r.stderr
    assert "got [4] dropped 1" in r.stdout, r.stdout  # the unicast datagram read and dropped; the .3 ones never seen


def test_a_second_time_master_stops_the_lockstep_run(tmp_path):
    """Two benches on one bus by mistake (the same keys): the first plant sees an authentic freshness sync of
    its own messages that it did not send, and stops with a clear error instead of running on two clocks."""
    r = run_in_netns(f"""
        trap 'kill $(jobs -p) 2> /dev/null || true' EXIT
        {EMU} --lockstep --duration 30 --join-timeout 20 2> emu.err & E=$!
        {TCU} 2> tcu.err & T=$!
        sleep 2.5
        {EMU} --lockstep --nodes plant --join-timeout 5 2> emu2.err & E2=$!
        rc=0; wait $E || rc=$?; echo "emu $rc" >> codes
        rc=0; wait $E2 || rc=$?; echo "emu2 $rc" >> codes
        stop $T tcu.err; wait $T || true
        cat emu.err emu2.err >&2
    """, tmp_path)
    assert r.returncode == 0, r.stderr
    codes = dict(line.split() for line in (tmp_path / "codes").read_text().splitlines())
    assert codes["emu"] == "1", r.stderr
    err = (tmp_path / "emu.err").read_text()
    assert "error: a second time master on the bus: an authentic VEH_FvSync" in err, err
    assert "Traceback" not in err


def test_replayed_syncs_of_the_time_master_leave_the_lockstep_run_as_it_is(tmp_path):
    """Issue 24: one authentic VEH_FvSync recorded off the bus (in this run or an earlier one) and replayed was
    taken for a second time master: "error: a second time master on the bus", status 1. Here a rogue process
    records every freshness frame of a first run (the plant's announcement, its answers, the challenges),
    then replays them, with the second run's own VEH_FvSync frames as it hears them, 1000 a second: the plant
    counts them as replays, no node moves back, and the run is the in-process one to the last digit."""
    r = run_in_netns(f"""
        trap 'kill $(jobs -p) 2> /dev/null || true' EXIT
        {ATTACKER} record 60 rec.txt > rec.json 2> rec.err & R=$!
        {TCU} 2> tcu1.err & T=$!
        {EMU} --lockstep --duration 1 2> emu1.err || test $? -eq 1  # 1 s: no lock-up yet, a failed launch
        kill -TERM $T; wait $T || true
        kill -TERM $R; wait $R || true
        test -s rec.txt
        {TCU} 2> tcu.err & T=$!
        {ATTACKER} replay 60 rec.txt 1000 live > replay.json 2> replay.err & A=$!
        {EMU} --lockstep --json emu.json 2> emu.err
        kill -TERM $T $A; wait $T || test $? -eq 143; wait $A || true
        cat emu.err tcu.err >&2
    """, tmp_path)
    assert r.returncode == 0, r.stderr
    assert "second time master" not in r.stderr
    recorded = (tmp_path / "rec.txt").read_text().split()
    assert str(Codec().by_name["VEH_FvSync"].frame_id) in recorded[::2]  # the plant's syncs were recorded
    (across,) = json.loads((tmp_path / "emu.json").read_text())["runs"]
    inproc = LaunchRun(get_scenario("paper-2"), "hev", load_vehicle(), load_tcu_params()).run()
    assert {k: v for k, v in across.items() if k != "mode"} == {k: v for k, v in inproc.items() if k != "mode"}
    plant = rx_line(r.stderr, "plant")
    # its own syncs played again: replays, counted (1000 a second over the run's wall time, about a second
    # on a quiet machine; the count follows the wall time, so a floor a tenth of it)
    assert plant.get("replay", 0) > 100, r.stderr
    print(f"\nsync replay: plant {plant}")


@pytest.mark.realtime
def test_replayed_challenges_starve_no_starting_node(tmp_path):
    """Issue 24: 874 distinct authentic SEC_FvChallenge frames recorded in 24 s, replayed at 400/s, passed the
    64-nonce replay memory and used up the senders' shared answer budget: a starting TCU was not synchronised in
    3 of 4 runs. Here a TCU that keeps losing track asks every 27 ms for 3 s (the key holder, its challenges
    authentic) while a rogue process records them; replayed at 400/s from then on, round and round, every sender
    refuses them (older than the newest it has seen of that challenger, then out of its 2 s window), and each of
    10 TCUs started one after the other knows the freshness of every input within 1 s of its start-up."""
    r = run_in_netns(f"""
        trap 'kill $(jobs -p) 2> /dev/null || true' EXIT
        {EMU} --realtime --duration 90 2> emu.err & E=$!
        until grep -q "t=  1.00" emu.err; do sleep 0.05; done
        {ATTACKER} record 4 rec.txt > rec.json 2> rec.err & R=$!
        sleep 0.3
        {ATTACKER} ask 3 27 > ask.json 2> ask.err
        wait $R
        grep "^{CHALLENGE_ID} " rec.txt > challenges.txt
        {ATTACKER} replay 80 challenges.txt 400 > replay.json 2> replay.err & A=$!
        sleep 1
        for i in $(seq 10); do {TCU} --max-steps 30 2> tcu$i.err || true; done
        kill -TERM $A; wait $A || true
        stop $E emu.err; wait $E || true
        cat emu.err tcu*.err replay.json ask.json >&2
    """, tmp_path, timeout=400.0)
    assert r.returncode == 0, r.stderr
    challenges = (tmp_path / "challenges.txt").read_text().splitlines()
    asked = json.loads((tmp_path / "ask.json").read_text())["asked"]
    senders = {s.sender for s in Codec().received_by("TCU") if s.secoc is not None}  # the TCU asks each of them
    # ~110 each asked on a quiet machine (every 27 ms for 3 s): the asker's own pace follows the wall clock, its floor
    # half of it (490 of 500 once in a realtime set with 10-40 % steal time); what matters is that they were recorded
    assert len(set(challenges)) >= 0.9 * asked >= 0.5 * len(senders) * 100, (len(challenges), asked)
    synced = [re.search(r"tcu: SecOC: the freshness of every input known (\d+) ms after start-up",
                        (tmp_path / f"tcu{i}.err").read_text()) for i in range(1, 11)]
    assert all(synced), r.stderr
    ms = [int(m.group(1)) for m in synced]
    assert max(ms) < 1000, ms
    replays = sum(rx_line(r.stderr, n).get("replay", 0) for n in NODE_NAMES)
    assert replays > 1000, r.stderr  # the replayed challenges arrived and were refused as replays
    print(f"\nchallenge replay: {len(challenges)} recorded, replayed at 400/s; 10 TCUs synchronised after {ms} ms; "
          f"the senders refused {replays} as replays")


@pytest.mark.realtime
def test_bad_frames_at_the_bus_limit_on_the_status_and_request_ids_leave_the_launch_completing(tmp_path):
    """4000 bad frames a second on the ids the TCU reads and sends, in real time from 0.5 s (as the malformed
    flood above: from the first tick, the nodes' own start-up, 4 emulators in one process, falls 30-40 ms
    late): the emulators' babbler sends 2000 random classic frames a second on ECM_Status (dropped as fd by
    the TCU and the plant), a rogue process 2000 frames a second in the messages' own format, CRC valid,
    authenticator random, round CLU_Status, INV_Status and the TCU's three requests (each costs its receivers
    a CMAC: auth). No input turns bad: the launch locks up as without them, and the TCU never overruns in
    CPU time (the machine's load is printed)."""
    ids = ",".join(hex(Codec().by_name[n].frame_id) for n in ("CLU_Status", "INV_Status", "TCU_EngineRequest",
                                                               "TCU_ClutchRequest", "TCU_MotorRequest"))
    real_time(tmp_path, f"""
        {TCU} 2> tcu.err & T=$!
        sleep 1
        cat /proc/loadavg > load.before
        {ATTACKER} forge 5.5 2000 {ids} 50 > forge.json 2> forge.err & A=$!
        {EMU} --realtime --duration 6 --json emu.json --fault babble:0x200@0.5+5.5,rate=2000 2> emu.err || echo $? > emu.rc
        cat /proc/loadavg > load.after
        stop $T tcu.err; wait $T || test $? -eq 143
        wait $A || true
        cat emu.err tcu.err forge.json >&2
    """, check_bad_frames_run, run_end_s=6.0)


def check_bad_frames_run(tmp_path, r):
    (run,) = json.loads((tmp_path / "emu.json").read_text())["runs"]
    assert run["lockup_time_s"] is not None and run["lockup_time_s"] < 3.0 and run["omega_e_min_rad_s"] >= 80.0
    assert run["constraint_violations"] == 0
    m = re.search(r"tcu: (\d+) ticks, (\d+) overruns \((\d+) in CPU time\)", r.stderr)
    assert m and int(m.group(3)) == 0, r.stderr
    tcu = rx_line(r.stderr, "tcu")
    assert tcu.get("fd", 0) > 10000 and tcu.get("auth", 0) > 4000, tcu  # the babble on ECM_Status, the forged frames
    safe = [float(t) for t in re.findall(r"tcu: SafeState at t=([\d.]+) s", r.stderr)]
    assert all(t > 5.9 for t in safe), safe  # only once the plant has stopped
    load = [(tmp_path / f).read_text().split()[:3] for f in ("load.before", "load.after")]
    cpu = figures("task CPU", r.stderr[r.stderr.index("tcu: "):])
    print(f"\nbad frames at 4000/s: lock-up {run['lockup_time_s']} s, omega_e min {run['omega_e_min_rad_s']} rad/s; TCU "
          f"{m.group(1)} ticks, {m.group(2)} overruns ({m.group(3)} in CPU time), task CPU p50/p99/max {cpu} us; "
          f"dropped by the TCU: fd {tcu.get('fd')}, auth {tcu.get('auth')}; load average before/after {load}")
