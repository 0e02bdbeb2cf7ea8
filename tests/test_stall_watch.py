"""The stall witness of the real-time tests (tests/stall_watch.py) and the rule that excuses a cut run by it."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from netns import STALL_WATCH, stalls
from test_multiprocess import STALL_MS, platform_stall


def test_the_witness_reports_a_stop_of_its_process_as_a_stall(tmp_path):
    """SIGSTOP for 0.2 s: the witness's next wake-up is ~200 ms late, and it says so at once (flushed)."""
    with open(tmp_path / "stalls.txt", "w") as out:
        w = subprocess.Popen([sys.executable, str(STALL_WATCH)], stdout=out)
        try:
            time.sleep(0.5)  # started, sleeping its 2 ms at a time
            os.kill(w.pid, signal.SIGSTOP)
            time.sleep(0.2)
            os.kill(w.pid, signal.SIGCONT)
            time.sleep(0.2)
        finally:
            w.terminate()
            w.wait(5)
    assert w.returncode == 0  # SIGTERM: a clean exit
    seen = stalls(tmp_path)
    assert seen and 150.0 < max(seen) < 2000.0, seen


def test_a_cut_run_is_excused_only_by_a_stall_the_witness_saw(tmp_path):
    (tmp_path / "stalls.txt").write_text(f"12.0 {STALL_MS - 2:.1f}\n13.5 {STALL_MS + 12:.1f}\n")
    assert f"the worst {STALL_MS + 12:.0f} ms" in platform_stall(tmp_path, "cut")
    (tmp_path / "stalls.txt").write_text(f"12.0 {STALL_MS - 2:.1f}\n")
    with pytest.raises(pytest.fail.Exception, match="saw no stall of .* the bench stalled itself"):
        platform_stall(tmp_path, "cut")
    (tmp_path / "stalls.txt").unlink()
    with pytest.raises(pytest.fail.Exception, match="its worst 0 ms"):
        platform_stall(tmp_path, "cut")
