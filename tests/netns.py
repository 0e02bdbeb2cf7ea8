"""Run shell scripts inside a private network namespace, where udp_multicast cannot leave the host.

DESIGN.md section 7: ``unshare -n`` gives a namespace with only a loopback device; the
multicast route goes to it, so no frame ever reaches a real interface.
"""
from __future__ import annotations

import functools
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

GROUP = "239.74.163.2"
#: a command that fails (``set -e``) names itself, its line and its status on stderr, with every ``*.err`` file
#: of the script's directory, so a failure says which step it was; at its exit (failed or not) whatever it left
#: running in the background is killed (a TCU left behind held the script's stdout: a failure became a 240 s
#: timeout); a script's own EXIT trap replaces this one;
#: ``watch_stalls``: a witness of the machine's stalls (:mod:`stall_watch`) until the script ends, to ``stalls.txt``;
#: ``stop PID ERRFILE``: SIGTERM, then up to 10 s for it to exit; still running, its Python stacks (faulthandler,
#: on SIGABRT) are appended to the script's stderr with ERRFILE, so a hang is a failure that says where, not a
#: subprocess timeout minutes later
#: the script ``watch_stalls`` starts (its lines read back by :func:`stalls`)
STALL_WATCH = Path(__file__).with_name("stall_watch.py")
SETUP = ("set -e; trap 'rc=$?; echo \"netns script: line $LINENO: $BASH_COMMAND: status $rc\" >&2; "
         "for f in *.err; do test -s \"$f\" && { echo \"--- $f\"; cat \"$f\"; }; done >&2 2> /dev/null' ERR; "
         "trap 'kill $(jobs -p) 2> /dev/null || true' EXIT; "
         "ip link set lo up; ip route add 224.0.0.0/4 dev lo; export RERUN_TELEMETRY_ENABLED=false "
         "PYTHONFAULTHANDLER=1; "
         "stop() { kill -TERM $1 2> /dev/null || true; "
         "for _ in $(seq 100); do kill -0 $1 2> /dev/null || return 0; sleep 0.1; done; "
         "echo \"pid $1 still running 10 s after SIGTERM; its stacks:\" >&2; "
         "kill -ABRT $1; sleep 1; cat $2 >&2; return 1; }; "
         f"watch_stalls() {{ $PY {STALL_WATCH} > stalls.txt 2> /dev/null & }}; ")


@functools.cache
def netns_available() -> str | None:
    """``None`` when a private namespace can be made here, else why not."""
    if not shutil.which("unshare") or not shutil.which("ip"):
        return "unshare/ip not installed"
    r = subprocess.run(["unshare", "-n", "sh", "-c", "ip link set lo up"], capture_output=True, text=True)
    return None if r.returncode == 0 else f"cannot create a network namespace: {r.stderr.strip()}"


def run_in_netns(script: str, cwd, timeout: float = 240.0) -> subprocess.CompletedProcess:
    """Run ``script`` (bash) in a fresh private network namespace; ``$PY`` is this Python."""
    reason = netns_available()
    if reason:
        pytest.skip(reason)
    return subprocess.run(["unshare", "-n", "bash", "-c", SETUP + f"PY={sys.executable}; BUS='-i udp_multicast -c {GROUP}'; "
                           + script], capture_output=True, text=True, timeout=timeout, cwd=cwd)


def stalls(directory) -> list[float]:
    """The stalls ``watch_stalls`` saw in a script run in ``directory``, ms each (none: an empty list)."""
    path = Path(directory) / "stalls.txt"
    if not path.exists():
        return []
    return [float(line.split()[1]) for line in path.read_text().splitlines() if len(line.split()) == 2]
