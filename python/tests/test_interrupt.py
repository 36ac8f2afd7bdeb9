"""Ctrl-C stops a long call with KeyboardInterrupt, soon, while the GIL is released."""

import signal
import subprocess
import sys
import time

import pytest

LONG_SIM = """
import nodswarm
s = nodswarm.Scenario.default().with_duration(36000.0)  # 720 000 ticks, about a minute
print("started", flush=True)
nodswarm.sim(s, progress=False)
"""

LONG_SWEEP = """
import nodswarm
spec = 'seeds = 40\\n[set]\\nduration_s = 600.0\\n'  # 40 runs of 12 000 ticks each
print("started", flush=True)
nodswarm.sweep(spec, jobs=1)
"""


def interrupted(script, tmp_path):
    """Runs `script` in a fresh interpreter, sends SIGINT 1 s after it starts the call;
    its exit code, stderr and the seconds from the signal to its exit."""
    p = subprocess.Popen(
        [sys.executable, "-c", script],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert p.stdout.readline().strip() == "started"
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    sent = time.monotonic()
    try:
        _, err = p.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        p.kill()
        pytest.fail("still running 30 s after Ctrl-C")
    return p.returncode, err, time.monotonic() - sent


def test_ctrl_c_stops_a_long_sim_with_keyboard_interrupt(tmp_path):
    code, err, after = interrupted(LONG_SIM, tmp_path)
    assert code != 0 and "KeyboardInterrupt" in err, err
    # The run polls for signals every 0.1 s of wall time.
    assert after < 5.0


def test_ctrl_c_stops_a_sweep_once_the_run_under_way_finishes(tmp_path):
    code, err, after = interrupted(LONG_SWEEP, tmp_path)
    assert code != 0 and "KeyboardInterrupt" in err, err
    # One run of 12 000 ticks at about 10 000 ticks/s is under way; the 39 others never start.
    assert after < 15.0
