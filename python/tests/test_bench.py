"""python -m nodswarm.bench: every row, each counting the robot-steps it was asked for
(no timing is asserted: the machine is shared)."""

import json
import os

import pytest

pytest.importorskip("nodswarm.env")
from nodswarm import bench  # noqa: E402


def test_the_quick_bench_prints_every_row_with_the_robot_steps_it_did(capsys):
    assert bench.main(["--quick", "--repeat", "1", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    by = {(r["what"], r["threads"]): r for r in rows}
    cores = os.cpu_count() or 1
    run = 12 * 2400  # one whole default run: 12 robots, 120 s at 0.05 s
    assert by[("Rust sim loop", 1)]["robot_steps"] == 2 * run
    assert by[("Rust sim loop", cores)]["robot_steps"] == 2 * cores * run
    assert by[("Rust Env, NOD agent cores in Rust", 1)]["robot_steps"] == run
    assert by[("parallel_env from Python, NOD policies", 1)]["robot_steps"] == run
    # 200 000 robot-steps asked per vector row: 16 666 steps of 1 world of 12 robots,
    # 260 of 64 worlds, 16 of 1 024.
    assert by[("VecEnv from Python, 1 world", cores)]["robot_steps"] == 16_666 * 12
    assert by[("VecEnv from Python, 64 worlds", cores)]["robot_steps"] == 260 * 64 * 12
    assert by[("VecEnv from Python, 1024 worlds", cores)]["robot_steps"] == 16 * 1024 * 12
    assert by[("VecEnv in Rust alone, 1024 worlds", cores)]["robot_steps"] == 16 * 1024 * 12
    assert by[("VecEnv in Rust alone, 1024 worlds, patch control", cores)]["robot_steps"] == 16 * 1024 * 12
    for r in rows:
        assert r["robot_steps_per_s"] > 0
        assert r["us_per_robot_step"] == pytest.approx(1e6 / r["robot_steps_per_s"])


def test_a_repeat_below_one_is_refused(capsys):
    with pytest.raises(SystemExit) as e:
        bench.main(["--repeat", "0"])
    assert e.value.code == 2
    assert "--repeat 0: must be at least 1" in capsys.readouterr().err
