"""Robot-steps per second of the environment against the Rust reference loop, on one
scenario (the default: 12 robots, 2 400 ticks)::

    python -m nodswarm.bench            # the table in docs/python.md
    python -m nodswarm.bench --quick    # a few seconds, to check it runs
    python -m nodswarm.bench --json     # the figures as JSON

Rows, each the median of ``--repeat`` measurements (3) taken back to back:

- the Rust ``sim`` loop (``nodswarm sim``'s tick loop with no output) on one thread and
  on every core, one whole run per thread at a time;
- the Rust environment with every robot driven by its NOD agent core in Rust, one
  thread: what ``parallel_env`` costs without Python;
- ``parallel_env`` stepped from Python with :mod:`nodswarm.policies`' NOD: its overhead
  per step is the difference from the row above;
- ``VecEnv`` from Python at 1, 64 and 1 024 worlds on one fixed action array (drawn once
  within the speed limit: the environment's cost alone, as under a policy evaluated
  elsewhere), and the same vector stepped in Rust alone (no arrays in or out) at the
  largest count, also under patch control (fixed patch choices, every robot driven by
  its committed agent core in Rust, as much work per robot as the sim loop's).

The last lines compare the largest ``VecEnv`` with the Rust loop on every core.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from typing import Callable, Dict, List, Tuple

import numpy as np

from . import _core
from ._core import Scenario

Timing = Tuple[int, float]


def _median(measure: Callable[[], Timing], repeat: int) -> Dict[str, float]:
    """The median of `repeat` measurements of (robot_steps, seconds)."""
    runs = [measure() for _ in range(repeat)]
    rates = [steps / seconds for steps, seconds in runs]
    rate = statistics.median(rates)
    return {"robot_steps": runs[0][0], "robot_steps_per_s": rate, "us_per_robot_step": 1e6 / rate}


def _parallel_env(scenario: Scenario, episodes: int) -> Timing:
    from . import env, policies

    e = env.parallel_env(scenario)
    steps = 0
    started = time.perf_counter()
    for seed in range(episodes):
        obs, infos = e.reset(seed=seed)
        agents = policies.for_env(e, "nod")
        while e.agents:
            obs, _, _, _, infos = e.step(policies.act(agents, obs, infos))
            steps += len(obs)
    return steps, time.perf_counter() - started


def _vec_env(scenario: Scenario, num_envs: int, steps: int) -> Timing:
    from . import env

    v = env.VecEnv(scenario, num_envs)
    speed = scenario["robots.speed_max_mps"]
    actions = np.random.default_rng(1).uniform(-speed, speed, (num_envs, v.n_robots, 2))
    v.reset(seed=0)
    for _ in range(_core.VEC_WARM_UP_STEPS):  # as the Rust loop: a new vector's first touches
        v.step(actions)
    started = time.perf_counter()
    for _ in range(steps):
        v.step(actions)
    return steps * num_envs * v.n_robots, time.perf_counter() - started


def measure(scenario: Scenario, quick: bool = False, repeat: int = 3) -> List[Dict[str, object]]:
    """Every row of the table (see the module) for `scenario`, as dicts."""
    cores = os.cpu_count() or 1
    n = scenario["robots.count"]
    budget = 200_000 if quick else 3_000_000  # robot-steps per VecEnv row
    runs = 2 if quick else 20  # whole runs per thread of the sim loop
    episodes = 1 if quick else 2
    rows: List[Dict[str, object]] = []

    def row(what: str, threads: int, timing: Callable[[], Timing]) -> None:
        rows.append({"what": what, "threads": threads, **_median(timing, repeat)})
        print(f"  {what}", file=sys.stderr)

    row("Rust sim loop", 1, lambda: _core.time_sim_loop(scenario, runs, 1))
    row("Rust sim loop", cores, lambda: _core.time_sim_loop(scenario, runs * cores, cores))
    row("Rust Env, NOD agent cores in Rust", 1, lambda: _core.time_env_with_agents(scenario, episodes, "nod"))
    row("parallel_env from Python, NOD policies", 1, lambda: _parallel_env(scenario, episodes))
    worlds = [1, 64, 1024]
    for num_envs in worlds:
        steps = max(budget // (num_envs * n), 10)
        label = f"{num_envs} world" + ("s" if num_envs > 1 else "")
        row(f"VecEnv from Python, {label}", cores, lambda: _vec_env(scenario, num_envs, steps))
    largest = worlds[-1]
    steps = max(budget // (largest * n), 10)
    row(f"VecEnv in Rust alone, {largest} worlds", cores, lambda: _core.time_vec_env(scenario, largest, steps))
    row(
        f"VecEnv in Rust alone, {largest} worlds, patch control",
        cores,
        lambda: _core.time_vec_env(scenario, largest, steps, "patch"),
    )
    return rows


def _table(rows: List[Dict[str, object]], scenario: Scenario) -> str:
    lines = [
        f"scenario {scenario['name']!r}: {scenario['robots.count']} robots, {scenario.ticks} ticks; "
        f"{os.cpu_count()} cores",
        "",
        "| what | threads | robot-steps/s | us per robot-step |",
        "|---|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['what']} | {r['threads']} | {r['robot_steps_per_s']:,.0f} | {r['us_per_robot_step']:.3f} |"
        )
    by = {(r["what"], r["threads"]): r for r in rows}
    cores = os.cpu_count() or 1
    sim_all = by[("Rust sim loop", cores)]["robot_steps_per_s"]
    vec = [r for r in rows if str(r["what"]).startswith("VecEnv from Python")][-1]
    rust_env = by[("Rust Env, NOD agent cores in Rust", 1)]
    py_env = by[("parallel_env from Python, NOD policies", 1)]
    n = scenario["robots.count"]
    overhead_us = (py_env["us_per_robot_step"] - rust_env["us_per_robot_step"]) * n
    lines += [
        "",
        f"{vec['what']}: {vec['robot_steps_per_s'] / sim_all:.0%} of the Rust sim loop on {cores} cores "
        f"({vec['robot_steps_per_s']:,.0f} against {sim_all:,.0f} robot-steps/s)",
        f"parallel_env's overhead from Python: {overhead_us:,.0f} us per step of {n} robots "
        f"({py_env['us_per_robot_step'] / rust_env['us_per_robot_step']:.1f} times the Rust loop's time)",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m nodswarm.bench", description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", help="a scenario file (the default scenario without one)")
    parser.add_argument("--quick", action="store_true", help="a small budget: seconds, to check it runs")
    parser.add_argument("--repeat", type=int, default=3, help="measurements per row, the median kept (3)")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error(f"--repeat {args.repeat}: must be at least 1")
    scenario = Scenario.load(args.scenario) if args.scenario else Scenario.default()
    rows = measure(scenario, quick=args.quick, repeat=args.repeat)
    print(json.dumps(rows, indent=2) if args.json else _table(rows, scenario))
    return 0


if __name__ == "__main__":
    sys.exit(main())
