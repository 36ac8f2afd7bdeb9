//! What a user of the environment relies on: determinism, the reference's trajectory
//! under NOD's own agents, the bounds, conservation of trash, kills, truncation, the
//! vector of worlds and its autoreset.

use anyhow::Result;
use nalgebra::Vector2;
use nodswarm_protocol::WorldEvent;
use nodswarm_world_core::{Scenario, World};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::spaces::index;
use super::vector::episode_seed;
use super::*;
use crate::swarm::{Hooks, Swarm};

/// The default scenario with `robots` robots for `duration_s`.
fn small(robots: u32, duration_s: f64) -> Scenario {
    let mut s = Scenario::default_scenario().with_duration(duration_s);
    s.robots.count = robots;
    s.validate().expect("valid");
    s
}

/// Uniform velocity actions within each robot's box, from `rng`.
fn random_actions(env: &Env, rng: &mut ChaCha8Rng) -> Vec<f64> {
    (0..env.n_robots() as u32)
        .flat_map(|id| {
            let space = env.action_space(id);
            (0..2)
                .map(|k| rng.random_range(space.low[k]..=space.high[k]))
                .collect::<Vec<_>>()
        })
        .collect()
}

/// NOD's commands for every observed robot (zeros for the others).
fn nod_actions(agents: &mut [PolicyAgent], obs: &Observations) -> Vec<f64> {
    let mut actions = vec![0.0; 2 * agents.len()];
    for (id, agent) in agents.iter_mut().enumerate() {
        if obs.observed[id] {
            let a = agent.act(obs.of(id)).expect("acts");
            actions[2 * id..2 * id + 2].copy_from_slice(&a);
        }
    }
    actions
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn the_same_seed_and_actions_give_the_same_trajectory_bit_for_bit_over_1000_steps() {
    // 1 000 ticks of 0.05 s: 50 s.
    let s = small(4, 50.0);
    let run = |seed: u64| {
        let mut env = Env::new(&s, Control::Velocity).expect("env");
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        let mut trace = vec![bits(&env.reset(Some(seed), None).expect("reset").values)];
        for _ in 0..1000 {
            let step = env.step(&random_actions(&env, &mut rng)).expect("steps");
            trace.push(bits(&step.observations.values));
            trace.push(bits(&step.rewards));
        }
        assert!(env.is_over(), "1000 steps are the whole 50 s");
        trace
    };
    let a = run(5);
    assert_eq!(a.len(), 1 + 2 * 1000);
    assert_eq!(a, run(5));
    assert_ne!(a, run(6), "another seed, another world");
}

/// The sim loop's hooks that kill as `simulate_removing` does and record, after every
/// tick, each robot's position and pieces collected.
struct Recorder {
    kills: Vec<(u64, u32)>,
    ticks: Vec<Vec<(Vector2<f64>, u64)>>,
}

impl Hooks for Recorder {
    fn before_tick(&mut self, world: &mut World) -> Result<()> {
        for &(tick, id) in &self.kills {
            if tick <= world.tick() {
                world.mark_dead(id);
            }
        }
        Ok(())
    }
    fn on_event(&mut self, _event: WorldEvent) -> Result<()> {
        Ok(())
    }
    fn after_tick(&mut self, world: &World) -> Result<()> {
        let state = world.snapshot();
        let robots = state.robots.iter().map(|r| (r.position, r.collected));
        self.ticks.push(robots.collect());
        Ok(())
    }
}

#[test]
fn nod_policy_agents_driving_the_velocity_env_reproduce_the_sim_loop_bit_for_bit() {
    // With the safety filter on and a kill, so that both take part: 6 robots for 20 s,
    // half of them (3) killed at 8 s (tick 160).
    let mut s = small(6, 20.0);
    s.safety.enabled = true;
    s.validate().expect("valid");
    let mut env = Env::new(&s, Control::Velocity)
        .expect("env")
        .with_kill_at_s(8.0)
        .expect("within the run");
    let mut obs = env.reset(None, Some(0.5)).expect("reset");
    let (kill_tick, killed) = env.kill().expect("a kill");
    assert_eq!((kill_tick, killed.len()), (160, 3));
    let mut reference = Recorder {
        kills: killed.iter().map(|&id| (kill_tick, id)).collect(),
        ticks: Vec::new(),
    };
    let (mut swarm, _) = Swarm::join(&s).expect("joins");
    swarm.run(u64::MAX, &mut reference).expect("runs");
    assert_eq!(reference.ticks.len(), 400);
    let mut agents = PolicyAgent::for_every_robot(&env, None).expect("agents");
    let mut collected = [0u64; 6];
    for (tick, want) in reference.ticks.iter().enumerate() {
        let step = env.step(&nod_actions(&mut agents, &obs)).expect("steps");
        let world = env.world().snapshot();
        for (id, &(at, pieces)) in want.iter().enumerate() {
            collected[id] += step.rewards[id] as u64;
            assert_eq!(
                world.robots[id].position, at,
                "robot {id} after tick {tick}"
            );
            assert_eq!(
                collected[id], pieces,
                "robot {id}'s pieces after tick {tick}"
            );
        }
        obs = step.observations;
    }
    assert!(env.is_over());
    assert!(collected.iter().sum::<u64>() > 0, "nothing was collected");
}

#[test]
fn every_observation_lies_within_the_observation_space_over_a_run() {
    // 12 robots for 30 s, a signal to robot 3 at 1 s (u = 2.5), random actions and NOD's.
    let mut s = small(12, 30.0);
    s.signals.push(nodswarm_world_core::scenario::Signal {
        t_s: 1.0,
        robot: 3,
        u: 2.5,
    });
    s.validate().expect("valid");
    let mut env = Env::new(&s, Control::Velocity).expect("env");
    let space = env.observation_space();
    assert_eq!(space.names, OBSERVATION_NAMES);
    // 50 + 10 pieces (the event at 60 s falls after the end); q at most
    // (60 + 0.5) / 0.01 = 6050; u_signal at most 2.5.
    assert_eq!(space.high[index::PICKED_TOTAL], 60.0);
    assert_eq!(space.high[index::Q], 6050.0);
    assert_eq!(space.high[index::U_SIGNAL], 2.5);
    assert_eq!(space.high[index::T_S], 30.0);
    let check = |obs: &Observations| {
        for id in 0..12 {
            assert!(space.contains(obs.of(id)), "robot {id}: {:?}", obs.of(id));
        }
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for nod in [false, true] {
        let mut obs = env.reset(Some(11), None).expect("reset");
        let mut agents = PolicyAgent::for_every_robot(&env, None).expect("agents");
        check(&obs);
        while !env.is_over() {
            let actions = if nod {
                nod_actions(&mut agents, &obs)
            } else {
                random_actions(&env, &mut rng)
            };
            obs = env.step(&actions).expect("steps").observations;
            check(&obs);
        }
        assert_eq!(obs.of(3)[index::U_SIGNAL], 2.5, "the signal is observed");
        assert_eq!(obs.of(0)[index::T_S], 30.0);
    }
}

#[test]
fn the_rewards_sum_to_the_trash_collected_and_no_piece_is_lost() {
    // The default's trash (50 + 10, 30 more at 60 s) over 80 s under NOD.
    let s = small(12, 80.0);
    let mut env = Env::new(&s, Control::Velocity).expect("env");
    let mut obs = env.reset(None, None).expect("reset");
    let mut agents = PolicyAgent::for_every_robot(&env, None).expect("agents");
    let mut rewarded = 0.0;
    while !env.is_over() {
        let step = env.step(&nod_actions(&mut agents, &obs)).expect("steps");
        rewarded += step.rewards.iter().sum::<f64>();
        obs = step.observations;
    }
    let state = env.world().snapshot();
    let collected: u64 = state.patches.iter().map(|p| p.collected).sum();
    let by_robots: u64 = state.robots.iter().map(|r| r.collected).sum();
    assert_eq!(rewarded, collected as f64);
    assert_eq!(by_robots, collected);
    assert!(collected > 10, "only {collected} collected");
    for p in nodswarm_protocol::PatchId::ALL {
        let acc = state.patches[p.index()];
        // Placed = lying + collected, and what lies is what the world holds.
        assert_eq!(acc.initial + acc.added, acc.remaining + acc.collected);
        assert_eq!(acc.remaining, env.world().trash(p).len() as u64);
    }
    assert_eq!(
        state.patches[1].added, 30,
        "the event at 60 s placed its pieces"
    );
}

#[test]
fn killed_robots_terminate_at_the_kill_and_stay_terminated_and_still() {
    // 4 robots, a share of 0.5 killed at 2 s: round(0.5 x 4) = 2 robots, dead from the
    // start of tick 40, so the 40th step (ending tick 39) reports them terminated.
    let s = small(4, 5.0);
    let mut env = Env::new(&s, Control::Velocity)
        .expect("env")
        .with_kill_at_s(2.0)
        .expect("within the run");
    env.reset(Some(8), Some(0.5)).expect("reset");
    let (tick, killed) = env
        .kill()
        .map(|(t, ids)| (t, ids.to_vec()))
        .expect("a kill");
    assert_eq!((tick, killed.len()), (40, 2));
    // Every robot drives at full speed toward x = 0: the dead ones would move if they could.
    let actions = [-0.2, 0.0, 0.2, 0.0, -0.2, 0.0, 0.2, 0.0];
    let mut frozen = None;
    for k in 1..=100u64 {
        let step = env.step(&actions).expect("steps");
        for id in 0..4 {
            let dead = killed.contains(&(id as u32));
            let want = dead && k >= 40;
            assert_eq!(step.terminated[id], want, "robot {id} at step {k}");
            assert_eq!(step.observations.observed[id], !want);
            if want {
                assert_eq!(step.rewards[id], 0.0);
                assert!(!step.truncated[id], "a terminated robot is not truncated");
            }
        }
        let dead_rows: Vec<f64> = killed
            .iter()
            .flat_map(|&id| step.observations.of(id as usize).to_vec())
            .collect();
        let at: Vec<_> = killed
            .iter()
            .map(|&id| env.world().snapshot().robots[id as usize].position)
            .collect();
        if k >= 40 {
            let first = frozen.get_or_insert((dead_rows.clone(), at.clone()));
            assert_eq!(first, &(dead_rows, at), "a dead robot moved at step {k}");
        }
    }
    assert!(env.is_over());
    // The draw is the seed's: the same robots again.
    env.reset(Some(8), Some(0.5)).expect("reset");
    assert_eq!(
        env.kill().map(|(_, ids)| ids.to_vec()),
        Some(killed.clone())
    );
    assert!(env.reset(Some(8), Some(1.5)).is_err(), "a share past 1");
}

#[test]
fn the_episode_is_truncated_at_the_scenario_s_duration_and_then_refuses_to_step() {
    // 1 s at 0.05 s: 20 steps.
    let s = small(3, 1.0);
    let mut env = Env::new(&s, Control::Velocity).expect("env");
    let still = [0.0; 6];
    for k in 1..=20 {
        let step = env.step(&still).expect("steps");
        assert_eq!(step.truncated, vec![k == 20; 3], "step {k}");
        assert_eq!(step.terminated, vec![false; 3]);
        assert_eq!(env.is_over(), k == 20);
    }
    let err = env.step(&still).expect_err("stepped past the end");
    assert!(err.to_string().contains("reset"), "{err}");
    // The first reset without a seed starts the scenario's seed again, the next moves on
    // to the one after; the clock starts again.
    let obs = env.reset(None, None).expect("reset");
    assert_eq!(env.seed(), s.seed);
    assert_eq!(obs.of(0)[index::T_S], 0.0);
    env.reset(None, None).expect("reset");
    assert_eq!(env.seed(), s.seed + 1);
}

#[test]
fn an_action_that_is_not_finite_or_not_a_patch_is_refused_naming_the_robot() {
    let s = small(3, 1.0);
    let mut env = Env::new(&s, Control::Velocity).expect("env");
    let err = env
        .step(&[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0])
        .expect_err("NaN");
    assert!(err.to_string().contains("robot 1"), "{err}");
    assert!(env.step(&[0.0; 4]).is_err(), "too few values");
    let mut env = Env::new(&s, Control::Patch).expect("env");
    let err = env.step(&[1.0, 2.0, 0.0]).expect_err("patch 0");
    assert!(format!("{err:#}").contains("robot 2"), "{err:#}");
    // Nothing was stepped: a valid step still starts at tick 0.
    assert_eq!(env.world().tick(), 0);
    env.step(&[1.0, 2.0, 1.0]).expect("valid patches");
}

#[test]
fn robots_choosing_patch_2_all_work_in_patch_2_under_the_committed_motion() {
    // 4 robots, two starting in each patch. The committed motion approaches a waypoint
    // with time constant 1 / K_x = 9 s, so 40 s bring everyone from x = +0.75 to patch 2.
    let s = small(4, 40.0);
    let mut env = Env::new(&s, Control::Patch).expect("env");
    assert_eq!(env.action_space(0).high, vec![2.0]);
    let mut obs = env.observations();
    assert!((0..4).any(|id| obs.of(id)[index::PATCH] == 1.0));
    while !env.is_over() {
        obs = env.step(&[2.0; 4]).expect("steps").observations;
    }
    for id in 0..4 {
        assert_eq!(
            obs.of(id)[index::PATCH],
            2.0,
            "robot {id}: {:?}",
            obs.of(id)
        );
    }
}

#[test]
fn a_vector_of_4_worlds_steps_as_4_worlds_stepped_alone() {
    let s = small(3, 2.0);
    let mut vec = VecEnv::new(&s, Control::Velocity, 4, Some(0.34)).expect("vec");
    let mut alone: Vec<Env> = (0..4)
        .map(|i| {
            let mut e = Env::new(&s, Control::Velocity)
                .expect("env")
                .with_kill_at_s(1.0)
                .expect("in the run");
            e.reset(Some(episode_seed(s.seed, i, 0)), Some(0.34))
                .expect("reset");
            e
        })
        .collect();
    let per_world = 3 * OBSERVATION_DIM;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for k in 0..40 {
        let actions: Vec<f64> = alone
            .iter()
            .flat_map(|e| random_actions(e, &mut rng))
            .collect();
        let b = vec.step(&actions).expect("steps").clone();
        for (i, env) in alone.iter_mut().enumerate() {
            let step = env.step(&actions[6 * i..6 * (i + 1)]).expect("steps");
            let rows = &b.observations[per_world * i..per_world * (i + 1)];
            assert_eq!(
                bits(rows),
                bits(&step.observations.values),
                "world {i} step {k}"
            );
            assert_eq!(&b.rewards[3 * i..3 * (i + 1)], &step.rewards[..]);
            assert_eq!(&b.terminated[3 * i..3 * (i + 1)], &step.terminated[..]);
            assert_eq!(&b.truncated[3 * i..3 * (i + 1)], &step.truncated[..]);
        }
    }
    // Different worlds: their seeds differ, so their starting positions do.
    let x0 = |i: usize| vec.env(i).map(|e| e.grant(0).map(|g| g.position));
    assert_ne!(x0(0), x0(1));
}

#[test]
fn a_world_that_ended_is_reset_at_the_next_step_with_its_next_episode_s_seed() {
    // 0.5 s: 10 steps. Step 10 truncates both worlds; step 11 resets them (episode 1),
    // ignoring the actions; step 12 steps them again.
    let s = small(2, 0.5);
    let mut vec = VecEnv::new(&s, Control::Velocity, 2, None).expect("vec");
    let actions = [0.1; 8];
    for k in 1..=10 {
        let b = vec.step(&actions).expect("steps");
        assert_eq!(b.truncated, vec![k == 10; 4], "step {k}");
        assert_eq!(b.autoreset, vec![false; 2]);
    }
    let b = vec.step(&actions).expect("resets").clone();
    assert_eq!(b.autoreset, vec![true; 2]);
    assert_eq!(b.rewards, vec![0.0; 4]);
    assert_eq!(b.truncated, vec![false; 4]);
    for i in 0..2 {
        assert_eq!(vec.episode(i), Some(1));
        let mut fresh = Env::new(&s, Control::Velocity).expect("env");
        let first = fresh
            .reset(Some(episode_seed(s.seed, i, 1)), None)
            .expect("reset");
        let per_world = 2 * OBSERVATION_DIM;
        assert_eq!(
            bits(&b.observations[per_world * i..per_world * (i + 1)]),
            bits(&first.values),
            "world {i}"
        );
        assert_eq!(first.of(0)[index::T_S], 0.0);
    }
    let b = vec.step(&actions).expect("steps");
    assert_eq!(b.autoreset, vec![false; 2]);
    assert_eq!(b.observations[index::T_S], 0.05);
    // An explicit reset goes back to episode 0 of its seed.
    vec.reset(Some(7)).expect("reset");
    assert_eq!(vec.episode(1), Some(0));
    assert_eq!(
        vec.env(1).map(Env::seed),
        Some(episode_seed(7, 1, 0)),
        "seeded from the base"
    );
}
