"""nodswarm.env and nodswarm.policies: the PettingZoo and Gymnasium conventions, the
seed test, and that the environment steps the same cores as the reference run."""

import numpy as np
import pytest

import nodswarm

env_mod = pytest.importorskip("nodswarm.env")
from gymnasium.utils.passive_env_checker import check_obs, check_space  # noqa: E402
from gymnasium.utils.env_checker import check_space_limit  # noqa: E402
from pettingzoo.test import parallel_api_test, parallel_seed_test  # noqa: E402

from nodswarm import policies  # noqa: E402


def short(duration_s=30.0):
    """The default scenario (12 robots, dt 0.05 s) cut to `duration_s`: 600 ticks at 30 s."""
    return nodswarm.Scenario.default().with_duration(duration_s)


def run_episode(e, seed, policy=None, options=None):
    """One whole episode of `e` under each robot's agent core (or `policy`); the
    per-agent reward totals, every step's observations stacked, and the step count."""
    obs, infos = e.reset(seed=seed, options=options)
    agents = policies.for_env(e, policy)
    totals = dict.fromkeys(e.possible_agents, 0.0)
    frames, steps = [], 0
    while e.agents:
        obs, rewards, _, _, infos = e.step(policies.act(agents, obs, infos))
        for a, r in rewards.items():
            totals[a] += r
        frames.append(np.stack([obs[a] for a in sorted(obs)]))
        steps += 1
    return totals, frames, steps


@pytest.mark.parametrize("control", ["velocity", "patch"])
def test_the_parallel_env_passes_pettingzoo_s_parallel_api_test(control):
    # 1 000 cycles cover the 600-tick episode, so the test also sees every agent leave
    # at truncation.
    parallel_api_test(env_mod.parallel_env(short(), control=control), num_cycles=1000)


@pytest.mark.parametrize("control", ["velocity", "patch"])
def test_the_parallel_env_passes_pettingzoo_s_seed_test(control):
    parallel_seed_test(lambda: env_mod.parallel_env(short(), control=control), num_cycles=500)


def test_the_same_seed_gives_the_same_trajectory_over_1000_steps_and_another_seed_does_not():
    e1, e2 = env_mod.parallel_env(short(60.0)), env_mod.parallel_env(short(60.0))
    _, a, steps = run_episode(e1, 11)
    _, b, _ = run_episode(e2, 11)
    _, c, _ = run_episode(e2, 12)
    assert steps == 1200  # 60 s at dt 0.05 s
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


def test_the_spaces_pass_gymnasium_s_checks_and_hold_every_observation_of_a_run():
    e = env_mod.parallel_env(short())
    obs, infos = e.reset(seed=2)
    for agent in e.possible_agents:
        check_space(e.observation_space(agent), "observation", lambda s: None)
        check_space(e.action_space(agent), "action", lambda s: None)
        check_space_limit(e.observation_space(agent), "observation")
        check_space_limit(e.action_space(agent), "action")
        check_obs(obs[agent], e.observation_space(agent), "reset")
    agents = policies.for_env(e)
    while e.agents:
        obs, _, _, _, infos = e.step(policies.act(agents, obs, infos))
        for agent, o in obs.items():
            check_obs(o, e.observation_space(agent), "step")
            assert e.observation_space(agent).contains(o), (agent, o)


def test_velocity_actions_are_bounded_by_each_robot_s_speed_limit():
    s = short()
    e = env_mod.parallel_env(s)
    v = s["robots.speed_max_mps"]
    for agent in e.possible_agents:
        space = e.action_space(agent)
        assert space.shape == (2,)
        assert np.all(space.high == v) and np.all(space.low == -v)


def test_nod_policies_in_the_velocity_env_reproduce_the_reference_run():
    """Every robot's pieces and its final position equal `nodswarm.sim` for the same
    seed: the environment steps the same world and agent cores."""
    s = nodswarm.Scenario.default().with_duration(40.0)
    totals, _, _ = run_episode(env_mod.parallel_env(s), 5)
    e = env_mod.parallel_env(s)
    run_episode(e, 5)
    ref = nodswarm.sim(s, seed=5)
    collected = dict(zip(ref.agents["agent"], ref.agents["collected"]))
    assert {f"robot_{i}": float(c) for i, c in collected.items()} == totals
    last = ref.trajectories[ref.trajectories["tick"] == ref.trajectories["tick"].max()]
    assert last["tick"].iloc[0] == s.ticks
    ref_xy = last.sort_values("agent")[["x", "y"]].to_numpy()
    # trajectories.csv holds positions with 6 decimals.
    np.testing.assert_allclose(e.state(), ref_xy, atol=5e-7, rtol=0)


def test_the_rewards_add_up_to_the_trash_that_left_the_patches():
    s = short()
    e = env_mod.parallel_env(s, control="patch")
    totals, _, _ = run_episode(e, 8)
    placed = sum(s["trash.initial"])
    assert sum(totals.values()) == placed - sum(e.unwrapped_core.trash_left())
    assert sum(totals.values()) > 0


def test_a_kill_share_terminates_that_many_robots_at_the_kill_and_the_rest_truncate():
    s = short()
    e = env_mod.parallel_env(s, kill_at_s=10.0)
    obs, infos = e.reset(seed=4, options={"kill_share": 0.25})
    tick, killed = e.unwrapped_core.kill
    assert tick == 200 and len(killed) == 3  # 10 s / 0.05 s; round(0.25 x 12)
    agents = policies.for_env(e)
    terminated_at, truncated_at = {}, {}
    while e.agents:
        obs, _, term, trunc, infos = e.step(policies.act(agents, obs, infos))
        now = e.unwrapped_core.tick
        terminated_at.update({a: now for a, t in term.items() if t})
        truncated_at.update({a: now for a, t in trunc.items() if t})
    assert sorted(terminated_at) == sorted(f"robot_{i}" for i in killed)
    # Dead from tick 200's start: the step that begins tick 200 reports it.
    assert set(terminated_at.values()) == {tick}
    assert set(truncated_at.values()) == {s.ticks}
    assert len(truncated_at) == 12 - 3


def test_patch_control_sends_robots_to_the_patch_they_choose():
    e = env_mod.parallel_env(short(), control="patch")
    obs, _ = e.reset(seed=1)
    while e.agents:
        obs, *_ = e.step({a: 2 for a in e.agents})
    xy = e.state()
    assert np.all(xy[:, 0] < 0.0), xy  # patch 2 is the one at x < 0


def test_the_nod_policy_under_patch_control_chooses_the_patch_its_opinion_favours():
    e = env_mod.parallel_env(short(), control="patch")
    obs, infos = e.reset(seed=6)
    agents = policies.for_env(e, "nod")
    actions = policies.act(agents, obs, infos)
    for a, p in actions.items():
        z = agents[a].z
        assert p == (1 if z > 0 else 2 if z < 0 else p)
        assert p in (1, 2)


def test_every_named_policy_drives_robots_and_an_unknown_one_is_refused():
    e = env_mod.parallel_env(short(5.0))
    for name in policies.NAMES:
        totals, _, steps = run_episode(e, 3, policy=name)
        assert steps == 100
    e.reset(seed=3)
    with pytest.raises(ValueError, match="no such policy"):
        policies.for_env(e, "greedy")


def test_bad_actions_and_settings_raise_value_errors_that_name_them():
    with pytest.raises(ValueError, match="control \"steer\""):
        env_mod.parallel_env(short(), control="steer")
    e = env_mod.parallel_env(short())
    e.reset(seed=0)
    with pytest.raises(ValueError, match="robot 3's action .* not finite"):
        e.step({"robot_3": [float("nan"), 0.0]})
    with pytest.raises(ValueError, match="two values"):
        e.step({"robot_0": [0.1]})
    with pytest.raises(KeyError, match="robot_99"):
        e.step({"robot_99": [0.0, 0.0]})
    p = env_mod.parallel_env(short(), control="patch")
    p.reset(seed=0)
    with pytest.raises(ValueError, match="robot 0's action: patch 3 is neither 1 nor 2"):
        p.step({"robot_0": 3})
    with pytest.raises(ValueError, match="kill share 1.5"):
        e.reset(seed=0, options={"kill_share": 1.5})
    with pytest.raises(ValueError, match="kill_at_s = 99"):
        env_mod.parallel_env(short(), kill_at_s=99.0)


def test_an_episode_that_ended_refuses_to_step_until_reset():
    e = env_mod.parallel_env(short(1.0))
    run_episode(e, 0)
    with pytest.raises(RuntimeError, match="reset before stepping"):
        e.step({})
    obs, _ = e.reset(seed=0)
    assert len(obs) == 12


# ---- VecEnv -------------------------------------------------------------------------


def test_the_vector_s_arrays_have_gymnasium_s_shapes_and_lie_in_its_spaces():
    v = env_mod.VecEnv(short(), 3)
    obs, infos = v.reset(seed=1)
    assert obs.shape == (3, 12, 8) and obs.dtype == np.float64
    assert v.observation_space.contains(obs)
    assert v.metadata["autoreset_mode"].name == "NEXT_STEP"
    actions = v.action_space.sample()
    assert actions.shape == (3, 12, 2)
    obs, rew, term, trunc, infos = v.step(actions)
    assert rew.shape == term.shape == trunc.shape == infos["observed"].shape == (3, 12)
    assert infos["autoreset"].shape == (3,)
    assert v.observation_space.contains(obs)


def test_the_vector_resets_a_finished_world_at_the_next_step_with_its_next_episode():
    s = short(1.0)  # 20 ticks
    v = env_mod.VecEnv(s, 2)
    v.reset(seed=9)
    zero = np.zeros((2, 12, 2))
    first_episode = []
    for _ in range(20):
        obs, rew, term, trunc, infos = v.step(zero)
        first_episode.append(obs)
    assert trunc.all() and not term.any() and not infos["autoreset"].any()
    assert np.all(obs[:, :, 7] == 1.0)  # t_s at the last tick
    obs, rew, term, trunc, infos = v.step(zero + 0.2)  # ignored: the worlds reset
    assert infos["autoreset"].all() and list(infos["episode"]) == [1, 1]
    assert np.all(obs[:, :, 7] == 0.0) and not rew.any() and not trunc.any()
    # The two worlds have different episode seeds, so their trash differs; the same
    # base seed gives the same first episode again.
    v.reset(seed=9)
    again = [v.step(zero)[0] for _ in range(20)]
    assert all(np.array_equal(a, b) for a, b in zip(first_episode, again))


def test_the_vector_under_patch_control_takes_one_patch_per_robot():
    v = env_mod.VecEnv(short(15.0), 2, control="patch")  # 300 ticks, 3 m at 0.2 m/s
    v.reset(seed=0)
    assert v.single_action_space.shape == (12,)
    sample = v.action_space.sample()
    assert set(np.unique(sample)) <= {1, 2}
    for _ in range(300):
        obs, *_ = v.step(np.full((2, 12), 2.0))
    assert np.all(obs[:, :, 0] < 0.0)
    with pytest.raises(ValueError, match="actions: 24 values, expected 48"):
        env_mod.VecEnv(short(), 2).step(np.zeros((2, 12)))


def closest_pair_m(xy):
    d = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)
    return d[np.triu_indices(len(xy), 1)].min()


@pytest.mark.parametrize("enabled", [True, False])
def test_velocity_actions_pass_the_safety_filter_when_the_scenario_enables_it(enabled):
    """Every robot is commanded straight at the arena's centre at full speed for 10 s
    (0.2 m/s: 2 m, more than any robot's distance to it). The random placement puts some
    pairs closer than the safety radius at the start, which the filter pushes apart; from
    3 s on, with the filter on, no two are closer than the radius (less one tick's travel
    of both, 0.02 m); with it off, they pile up at the centre."""
    s = short(10.0)
    s.update({"safety.enabled": enabled, "safety.safety_radius_m": 0.15})
    e = env_mod.parallel_env(s)
    e.reset(seed=2)
    closest = np.inf
    while e.agents:
        xy = e.state()
        to_centre = -xy / np.maximum(np.linalg.norm(xy, axis=1, keepdims=True), 1e-9)
        e.step({f"robot_{i}": 0.2 * to_centre[i] for i in range(12)})
        if e.unwrapped_core.tick >= 60:
            closest = min(closest, closest_pair_m(e.state()))
    if enabled:
        assert closest >= 0.15 - 2 * 0.2 * 0.05, closest
    else:
        assert closest < 0.05, closest
