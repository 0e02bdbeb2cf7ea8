"""``tcu --state``: the clutch estimate carried across key cycles, cooled for the time the TCU was off."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import pytest

from dbc.config import ConfigError
from tcu.params import load_tcu_params
from tcu.state import SavedEstimate, cooled, load_state, save_state

from netns import run_in_netns

OBS = load_tcu_params().observer
ENV = {**os.environ, "RERUN_TELEMETRY_ENABLED": "false"}


def test_open_clutch_cooling_is_eq5_with_beta_0():
    """With the clutch open (beta = 0) eq. (5b) is dtheta_cm/dt = -alpha_5 (theta_cm - theta_h) alone:
    theta_cm(t) = theta_h + (theta_cm0 - theta_h) exp(-alpha_5 t), whatever the other two nodes do."""
    saved = SavedEstimate((200.0, 230.0, 190.0), saved_at=1000.0)
    for off in (0.0, 60.0, 600.0, 7200.0):
        theta = cooled(saved, 1000.0 + off, OBS)
        expected = OBS.theta_h + (230.0 - OBS.theta_h) * math.exp(-OBS.alpha_5 * off)
        assert theta[1] == pytest.approx(expected, rel=1e-9), off
    assert cooled(saved, 0.0, OBS) == pytest.approx(saved.theta)  # a clock set back: no time at all


def test_state_round_trips_and_a_corrupt_file_is_named(tmp_path):
    f = tmp_path / "s.json"
    assert load_state(f) is None  # first start
    save_state(f, (201.0, 215.5, 199.0), 1234.5)
    assert load_state(f) == SavedEstimate((201.0, 215.5, 199.0), 1234.5)
    for bad in ("{", json.dumps({"version": 1, "theta_b_C": 1}),
                json.dumps({"version": 1, "theta_b_C": 1, "theta_cm_C": 9000, "theta_fs_C": 1, "saved_at_unix_s": 0})):
        f.write_text(bad)
        with pytest.raises(ConfigError, match=f"{f}: not a TCU state file"):
            load_state(f)


def test_what_was_learnt_round_trips_a_version_1_file_has_none_and_a_broken_one_is_named(tmp_path):
    from tcu.control.adaptation import Learnt

    f = tmp_path / "s.json"
    learnt = Learnt(142.0, 0.61, 0.93, -0.125, 4)
    save_state(f, (201.0, 215.5, 199.0), 1234.5, learnt)
    assert load_state(f) == SavedEstimate((201.0, 215.5, 199.0), 1234.5, learnt)
    f.write_text(json.dumps({"version": 1, "theta_b_C": 1, "theta_cm_C": 2, "theta_fs_C": 3, "saved_at_unix_s": 0}))
    assert load_state(f).learnt is None  # before adaptation: the nominal models
    doc = json.loads(json.dumps({"version": 2, "theta_b_C": 1, "theta_cm_C": 2, "theta_fs_C": 3, "saved_at_unix_s": 0,
                                 "learnt": {"T_NA": "x", "tau_tb": 1, "clutch_scale": 1, "kiss_shift_mm": 0,
                                            "launches": 1}}))
    f.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=f"{f}: not a TCU state file"):
        load_state(f)
    doc["learnt"]["T_NA"] = float("inf")
    f.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match="learnt values must be finite"):
        load_state(f)


def test_tcu_refuses_a_corrupt_state_file_with_status_2(tmp_path):
    f = tmp_path / "s.json"
    f.write_text("not json")
    r = subprocess.run([sys.executable, "-m", "tcu", "-i", "virtual", "--state", str(f)], capture_output=True,
                       text=True, timeout=60, env=ENV)
    assert r.returncode == 2 and f"{f}: not a TCU state file" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
def test_a_second_tcu_starts_from_the_estimate_the_first_left(tmp_path):
    """Two key cycles against the paper-2 emulators: the first TCU has no state (ambient estimate),
    launches and saves; the second starts from that estimate, cooled, and says so."""
    r = run_in_netns("""
        $PY -m tcu $BUS --mode hev --state s.json 2> tcu1.err & T=$!   # its inputs age in ticks (it hears the ticks)
        $PY -m ecu_emulators $BUS --scenario paper-2 --duration 3 2> emu.err   # status 1 if it did not launch
        kill -TERM $T; wait $T || test $? -eq 143
        $PY -m tcu $BUS --mode hev --state s.json --max-steps 1 2> tcu2.err & T=$!
        # its start-up banner, not a fixed sleep: on a loaded machine the TCU takes 3-8 s to start
        for i in $(seq 300); do grep -q "initial clutch estimate" tcu2.err && break; sleep 0.1; done
        kill -TERM $T; wait $T || true
        cat tcu1.err tcu2.err >&2
    """, tmp_path)
    assert r.returncode == 0, r.stderr
    assert "s.json does not exist yet, so the ambient theta_h" in r.stderr
    saved = load_state(tmp_path / "s.json")
    assert saved.theta[1] > OBS.theta_h + 5.0  # the launch heated the estimate
    assert "initial clutch estimate" in r.stderr and "from s.json (saved" in r.stderr
