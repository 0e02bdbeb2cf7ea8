"""What a new user hits: trace files in every format, viewers that are not there, signals, bad options."""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from dbc.codec import Codec
from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario
from hil_bench.launch import LaunchRun
from tcu.params import load_tcu_params

from netns import run_in_netns
from test_hil_launch import blueprint_views, read_scalars

VEHICLE, TCU = load_vehicle(), load_tcu_params()
ENV = {**os.environ, "RERUN_TELEMETRY_ENABLED": "false"}
#: SecOC's freshness challenge and syncs: frames on the bus, no message of the application
SECOC_IDS = {s.frame_id for s in Codec().by_name.values() if s.management is not None}
FORMATS = ("asc", "blf", "log", "csv", "trc", "mf4")
RERUN = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")


def frames_in(ticks: int) -> int:
    """The matrix's frames of ``ticks`` lockstep ticks, each message on its own cycle time (the DBC's)."""
    codec = Codec()
    return sum(-(-ticks // codec.every(s.name)) for s in codec.by_name.values() if s.cycle_time_s > 0)


def hil_launch(*args, cwd, timeout=120):
    return subprocess.run([sys.executable, "-m", "hil_bench.hil_launch", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, env=ENV)


def verify_rrd(path) -> None:
    r = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120, env=ENV)
    assert r.returncode == 0 and "verified without error" in r.stdout + r.stderr, r.stderr


# --- traces -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("ext", FORMATS)
@pytest.mark.slow
def test_every_trace_format_reads_back_whole_with_a_channel_that_does_not_depend_on_the_run(tmp_path, ext):
    """20 short runs each (the channel of an in-process run used to come from a random channel name,
    which overflowed BLF's and MF4's channel fields about one run in four)."""
    channels, counts = set(), []
    for i in range(20):
        path = tmp_path / f"run{i}.{ext}"
        # python-can's TRC writer leaves CAN FD frames out (the programs refuse .trc with SecOC): without SecOC
        run = LaunchRun(get_scenario("paper-2"), "hev", VEHICLE, TCU, trace_path=path, duration_s=0.1,
                        **({"keys": None} if ext == "trc" else {}))
        run.run()
        frames = list(can.LogReader(str(path)))
        # every frame on the bus: the monitor decoded the matrix's frames the trace holds too (and for
        # SecOC's freshness exchange at the start, which is no message of the application)
        matrix = [f for f in frames if f.arbitration_id not in SECOC_IDS]
        assert len(matrix) == len(run.frames) == frames_in(10) and (len(frames) > len(matrix)) == (ext != "trc"), (ext, i)
        channels |= {f.channel for f in frames}
        counts.append(len(frames))
    assert len(channels) == 1, channels


@pytest.mark.parametrize("interface", ["inproc", "virtual"])
def test_an_in_process_trace_carries_simulated_time_from_the_run_start(tmp_path, interface):
    """A 1 s launch spans 1 s in the trace on every interface (inproc stamps frames with the wall
    clock of an in-process run that goes 10x faster than real time), and MF4's start time (its
    header, python-can takes the wall clock) is where the frames are."""
    path = tmp_path / "t.mf4"
    t0 = time.time()
    LaunchRun(get_scenario("paper-2"), "hev", VEHICLE, TCU, trace_path=path, duration_s=1.0,
              bus={"interface": interface, "channel": f"trace-{interface}"}).run()
    frames = list(can.LogReader(str(path)))
    span = frames[-1].timestamp - frames[0].timestamp
    assert span == pytest.approx(0.99, abs=1e-6)
    assert t0 - 1.0 <= frames[0].timestamp <= time.time()
    asammdf = pytest.importorskip("asammdf")
    start = asammdf.MDF(str(path)).header.start_time.timestamp()
    assert start - 1e-6 <= frames[0].timestamp <= start + 0.1  # issue 23: it was 4.9 ms before the start


def test_mf4_without_asammdf_is_refused_before_the_run(tmp_path):
    """With asammdf hidden, hil-launch --log x.mf4 says what to install, exit 2, nothing written."""
    shim = tmp_path / "shim"
    shim.mkdir()
    (shim / "asammdf.py").write_text("raise ImportError('hidden by the test')\n")
    (shim / "sitecustomize.py").write_text(
        "import importlib.util, sys\n"
        "orig = importlib.util.find_spec\n"
        "importlib.util.find_spec = lambda n, *a: None if n == 'asammdf' else orig(n, *a)\n")
    env = {**ENV, "PYTHONPATH": str(shim)}
    r = subprocess.run([sys.executable, "-m", "hil_bench.hil_launch", "--log", "x.mf4"], capture_output=True,
                       text=True, timeout=60, cwd=tmp_path, env=env)
    assert r.returncode == 2 and "asammdf" in r.stderr and "pip install -e '.[mf4]'" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "launch.rrd").exists()


# --- viewers ----------------------------------------------------------------------------------------

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_connect_without_a_viewer_says_so_and_finishes_promptly(tmp_path):
    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    t0 = time.monotonic()
    r = hil_launch("--scenario", "paper-2", "--modes", "hev", "--connect", url, "--save", "x.rrd", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert f"no Rerun viewer at {url}" in r.stderr and time.monotonic() - t0 < 60
    verify_rrd(tmp_path / "x.rrd")


def gone(pgid: int, within_s: float = 10.0) -> bool:
    """Every process of the group ``pgid`` has exited (waited for up to ``within_s``)."""
    t_end = time.monotonic() + within_s
    while time.monotonic() < t_end:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


@pytest.mark.slow
def test_connect_streams_to_a_running_headless_viewer(tmp_path):
    port = free_port()
    # `rerun` is a Python script that runs the viewer binary as its child: stopping the script alone left the
    # binary serving after the suite (issue 23), so both go in a process group of their own, stopped together
    server = subprocess.Popen([RERUN, "--serve-grpc", "--port", str(port)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, env=ENV, start_new_session=True)
    try:
        for _ in range(100):
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.1)
        r = hil_launch("--scenario", "paper-2", "--modes", "hev", "--duration", "3.2",
                       "--connect", f"rerun+http://127.0.0.1:{port}/proxy", cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert "no Rerun viewer" not in r.stderr
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(10)
        if not gone(server.pid):
            os.killpg(server.pid, signal.SIGKILL)
            pytest.fail("the Rerun viewer was still running 10 s after SIGTERM")


def test_spawn_without_a_display_says_so_and_goes_on(tmp_path):
    env = {k: v for k, v in ENV.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = subprocess.run([sys.executable, "-m", "hil_bench.hil_launch", "--modes", "hev", "--scenario", "paper-2",
                        "--spawn", "--save", "x.rrd"], capture_output=True, text=True, timeout=120, cwd=tmp_path,
                       env=env)
    assert r.returncode == 0 and "--spawn: no display" in r.stderr, r.stderr
    verify_rrd(tmp_path / "x.rrd")


@pytest.mark.parametrize("prog", [["-m", "hil_bench.hil_launch"], ["-m", "tcu", "-i", "virtual"],
                                  ["-m", "ecu_emulators", "-i", "virtual"]])
def test_a_connect_url_that_is_not_one_is_a_usage_error(tmp_path, prog):
    r = subprocess.run([sys.executable, *prog, "--connect", "foo://bar"], capture_output=True, text=True,
                       timeout=60, cwd=tmp_path, env=ENV)
    assert r.returncode == 2 and "--connect 'foo://bar': expected a Rerun viewer URL" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and not list(tmp_path.iterdir())


# --- signals ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.slow
def test_hil_launch_stopped_by_a_signal_keeps_what_finished(tmp_path, signum):
    """Long runs (30 s simulated each): stop during the second; the first's row, the table, the JSON,
    a recording Rerun verifies and complete traces stay; the status is 128 + the signal."""
    p = subprocess.Popen([sys.executable, "-m", "hil_bench.hil_launch", "--scenario", "paper-2", "--duration", "30",
                          "--json", "o.json", "--log", "t.asc"], cwd=tmp_path, env=ENV, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    err = ""
    deadline = time.monotonic() + 120
    while "done in" not in err and time.monotonic() < deadline:  # the first run finished, the second started
        err += p.stderr.readline()
    time.sleep(0.5)
    p.send_signal(signum)
    out, rest = p.communicate(timeout=60)
    err += rest
    assert p.returncode == 128 + signum, err
    assert f"interrupted ({signal.Signals(signum).name})" in err and "Traceback" not in err
    doc = json.loads((tmp_path / "o.json").read_text())
    assert [r["mode"] for r in doc["runs"]] == ["ice"] and "paper-2   mpc ice" in out
    verify_rrd(tmp_path / "launch.rrd")
    for mode in ("ice", "hev"):  # the interrupted run's trace is closed too
        text = (tmp_path / f"t-paper-2-{mode}.asc").read_text()
        assert text.rstrip().endswith("End TriggerBlock"), mode
    assert sum(f.arbitration_id not in SECOC_IDS for f in can.LogReader(str(tmp_path / "t-paper-2-ice.asc"))) \
        == frames_in(3000)


@pytest.mark.slow
def test_emulators_killed_mid_run_leave_a_recording_trace_and_summary_up_to_the_last_flush(tmp_path):
    """SIGKILL runs nothing: what survives is what was flushed, every 0.2 s (recording, trace) and
    every 1 s (the --json summary) of simulated time. Lockstep against a TCU, across processes."""
    r = run_in_netns("""
        $PY -m tcu $BUS --mode hev --theta-0 210 2> tcu.err & T=$!
        $PY -m ecu_emulators $BUS --scenario paper-2 --duration 30 --save emu.rrd --log trace.log \\
            --json emu.json 2> emu.err & E=$!
        for i in $(seq 200); do grep -q "t=  3.00" emu.err && break; sleep 0.1; done
        sleep 0.5  # Rerun's own writer thread (its batcher, the file sink) gets what was handed over up to t = 3
        kill -KILL $E; wait $E || true
        stop $T tcu.err; wait $T || true
        cat emu.err tcu.err >&2
    """, tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "emu.json").read_text())
    assert doc["complete"] is False and doc["runs"][0]["lockup_time_s"] is not None
    frames = list(can.LogReader(str(tmp_path / "trace.log")))
    assert frames[-1].timestamp - frames[0].timestamp >= 2.8  # the last 0.2 s flush before t = 3.0
    theta = read_scalars(str(tmp_path / "emu.rrd"), "/paper-2/hev/plant/theta_cm")
    assert theta and theta[-1][0] >= 2.8  # the same flush: handed over in the loop, written by Rerun


# --- bad options ------------------------------------------------------------------------------------

@pytest.mark.parametrize("prog, args, needle", [
    (["-m", "hil_bench.hil_launch"], ["--duration", "inf"], "--duration: expected a finite number of seconds > 0"),
    (["-m", "hil_bench.hil_launch"], ["--fault", "drop:ECM_Status@9"], "at or after the end of the paper-1 run"),
    (["-m", "ecu_emulators", "-i", "virtual"], ["--join-timeout", "-1"], "--join-timeout: expected a finite"),
    (["-m", "ecu_emulators", "-i", "virtual"], ["--fault", "noise:ECM_Status.EngineSpeed@1,sigma=-3"],
     "option sigma=-3: expected a standard deviation > 0"),
    (["-m", "tcu", "-i", "virtual"], ["--theta-0", "5000"], "--theta-0: expected a finite number in [-40, 400] degC"),
    (["-m", "tcu", "-i", "virtual"], ["--theta-0", "nan"], "--theta-0: expected a finite number in [-40, 400] degC"),
])
def test_bad_options_exit_2_with_a_message_and_no_traceback(tmp_path, prog, args, needle):
    r = subprocess.run([sys.executable, *prog, *args], capture_output=True, text=True, timeout=60, cwd=tmp_path,
                       env=ENV)
    assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not list(tmp_path.iterdir())  # nothing written


def test_a_bus_that_cannot_open_leaves_no_recording(tmp_path):
    r = hil_launch("-i", "socketcan", "--save", "y.rrd", cwd=tmp_path)
    assert r.returncode == 2 and "'socketcan' channel 'vcan0'" in r.stderr and "recording:" not in r.stderr
    assert not (tmp_path / "y.rrd").exists()


NO_VCAN0 = pytest.mark.skipif(Path("/sys/class/net/vcan0").exists(), reason="this machine has a vcan0")


@NO_VCAN0
def test_tcu_without_its_can_device_says_so_before_importing_python_can_or_itself():
    """Issue 23: `tcu --channel vcan0` without the device took 5-11 s to say so (python-can's and the TCU's
    imports, then the bus). Now the console script tries the device first: status 2, the same message."""
    code = ("import sys; from tcu.cli import main; rc = main(['--channel', 'vcan0']); "
            "print(' '.join(m for m in ('can', 'tcu.__main__', 'tcu.control') if m in sys.modules) or 'none'); "
            "sys.exit(rc)")
    env = {k: v for k, v in ENV.items() if k not in ("CAN_INTERFACE", "CAN_CHANNEL")}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 2 and r.stdout.strip() == "none", (r.stdout, r.stderr)
    assert r.stderr.startswith("tcu: error: cannot open CAN interface 'socketcan' channel 'vcan0': "), r.stderr
    assert "ip link add dev vcan0 type vcan" in r.stderr and "Traceback" not in r.stderr


@NO_VCAN0
@pytest.mark.parametrize("prog", ["tcu", "ecu_emulators"])
def test_python_m_without_the_can_device_says_so_before_importing_python_can(prog):
    """The same for ``python -m tcu`` and ``python -m ecu_emulators`` (the README's way to start the
    emulators): their ``__main__`` probes the device before its imports. ``-X importtime`` lists every
    module imported: neither python-can nor the package's own modules are among them."""
    env = {k: v for k, v in ENV.items() if k not in ("CAN_INTERFACE", "CAN_CHANNEL")}
    r = subprocess.run([sys.executable, "-X", "importtime", "-m", prog, "--channel", "vcan0"],
                       capture_output=True, text=True, timeout=60, env=env)
    imported = {line.rsplit("|", 1)[-1].strip() for line in r.stderr.splitlines() if line.startswith("import time:")}
    said = [line for line in r.stderr.splitlines() if not line.startswith("import time:")]
    assert r.returncode == 2, r.stderr
    assert said[0].startswith(f"{prog}: error: cannot open CAN interface 'socketcan' channel 'vcan0': "), said
    assert "Traceback" not in r.stderr
    assert "dbc.busprobe" in imported and not {"can", f"{prog}.params", "dbc.codec"} & imported, sorted(imported)


def test_the_device_probe_leaves_every_other_bus_to_python_can(monkeypatch):
    from dbc.busprobe import missing_socketcan
    monkeypatch.delenv("CAN_INTERFACE", raising=False)
    monkeypatch.delenv("CAN_CHANNEL", raising=False)
    monkeypatch.setenv("HOME", "/nonexistent")  # no python-can config file of the user's
    for argv in (["-i", "virtual"], ["--interface=udp_multicast"], ["--help"], ["--version"], ["-i"],
                 ["--bus-kwargs", "channel=can1"]):
        assert missing_socketcan(argv) is None, argv
    monkeypatch.setenv("CAN_INTERFACE", "udp_multicast")
    assert missing_socketcan([]) is None
    if not Path("/sys/class/net/vcan0").exists() and not Path("/etc/can.conf").exists():
        assert "channel 'vcan0'" in missing_socketcan(["-i", "socketcan"])
        monkeypatch.delenv("CAN_INTERFACE")
        assert "channel 'nocan7'" in missing_socketcan(["-c", "nocan7"])


@pytest.mark.parametrize("prog", [["-m", "hil_bench.hil_launch"], ["-m", "tcu"], ["-m", "ecu_emulators"]])
@pytest.mark.slow
def test_version_and_help_without_markup(prog):
    v = subprocess.run([sys.executable, *prog, "--version"], capture_output=True, text=True, timeout=60, env=ENV)
    assert v.returncode == 0 and "mhev-launch-hil" in v.stdout
    h = subprocess.run([sys.executable, *prog, "--help"], capture_output=True, text=True, timeout=60, env=ENV)
    assert h.returncode == 0 and "``" not in h.stdout and ":mod:" not in h.stdout and "exit status" in h.stdout


@pytest.mark.slow
def test_virtual_interface_still_runs_the_same_launch(tmp_path):
    a = hil_launch("--scenario", "paper-2", "--modes", "hev", "--json", "a.json", "--save", "", cwd=tmp_path)
    b = hil_launch("--scenario", "paper-2", "--modes", "hev", "--json", "b.json", "--save", "", "-i", "virtual",
                   "-c", "user-virtual", cwd=tmp_path)
    assert a.returncode == b.returncode == 0, a.stderr + b.stderr
    assert json.loads((tmp_path / "a.json").read_text()) == json.loads((tmp_path / "b.json").read_text())


@pytest.mark.slow
def test_tcu_and_emulators_stopped_by_sigint_leave_complete_recordings(tmp_path):
    """Ctrl-C of each program of a lockstep run across processes: status 130, recordings Rerun
    verifies, the trace with its end block, the TCU's safe last word on the bus."""
    r = run_in_netns("""
        $PY -m tcu $BUS --mode hev --theta-0 210 --save tcu.rrd 2> tcu.err & T=$!
        $PY -m ecu_emulators $BUS --scenario paper-2 --duration 60 --save emu.rrd --log trace.asc 2> emu.err & E=$!
        for i in $(seq 300); do grep -q "t=  2.00" emu.err && break; sleep 0.1; done
        kill -INT $T; wait $T || echo "tcu exited with $?" >&2
        sleep 0.3
        kill -INT $E; wait $E || echo "emulators exited with $?" >&2
        cat emu.err tcu.err >&2
    """, tmp_path)
    assert r.returncode == 0, r.stderr
    assert "tcu exited with 130" in r.stderr and "emulators exited with 130" in r.stderr, r.stderr
    for f in ("tcu.rrd", "emu.rrd"):
        verify_rrd(tmp_path / f)
    # issue 23: separate processes record under the run's prefix, with the paper's blueprint, as hil-launch
    # does: the emulators the bus and the plant, the TCU its internals, one figure across the two files
    views = blueprint_views(str(tmp_path / "emu.rrd"))
    assert views == blueprint_views(str(tmp_path / "tcu.rrd"))
    figure = views["paper-2: clutch material temperature (Fig. 9)"]
    assert figure == ["/paper-2/hev/plant/theta_cm", "/paper-2/hev/tcu/theta_cm_hat"]
    assert read_scalars(str(tmp_path / "emu.rrd"), figure[0]) and read_scalars(str(tmp_path / "tcu.rrd"), figure[1])
    assert read_scalars(str(tmp_path / "emu.rrd"), "/paper-2/hev/bus/ECM_Status/EngineSpeed")
    assert (tmp_path / "trace.asc").read_text().rstrip().endswith("End TriggerBlock")
    db = Codec().db
    motor = db.get_message_by_name("TCU_MotorRequest")
    last = [m for m in can.LogReader(str(tmp_path / "trace.asc")) if m.arbitration_id == motor.frame_id][-1]
    assert motor.decode(bytes(last.data))["MotorTorqueRequest"] == 0.0  # the TCU's last word: EM torque 0


def test_a_run_that_never_locks_up_says_so_in_its_progress_line(tmp_path):
    r = hil_launch("--scenario", "paper-1", "--modes", "ice", "--duration", "0.5", "--save", "n.rrd", cwd=tmp_path)
    assert r.returncode == 1, r.stderr  # a launch that did not lock up: a failed run
    assert "no lock-up" in r.stderr and "None" not in r.stderr, r.stderr
