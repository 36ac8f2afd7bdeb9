//! Random fault plans, drawn from a seed in the spirit of simulation testing: kills, hangs
//! and restarts of the world, the monitor and agents, at random times, some overlapping.
//! The same seed and bounds always draw the same plan (ChaCha8), so a plan that breaks
//! an invariant is replayed with `run --chaos random:SEED` or its printed text.
//!
//! Every plan is one the launcher can carry out and recover from: the world and the
//! monitor always come back (kill-restart or stop-cont), times lie in the first half of
//! the run (a fault hits a running world, and recoveries, which are wall time, have room
//! before the end), delays are short (0.05 to 4 s). About one plan in four only kills and
//! restarts the world: such a run must end exactly as the run without faults. With
//! several agents per process, a fault on one agent names an agent of a process drawn
//! uniformly among the processes (a fault on an agent hits its whole process); with one
//! agent per process the draw is the same as it always was. Pure: it reads no clock and
//! no OS randomness.

use rand::{Rng as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

use super::{Action, Fault, Process, Target};

/// What a plan must fit: the run's agents, how many share a process, its simulated
/// length and the agents' lease, which sets how long a hang lasts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    pub agents: u32,
    /// Agents hosted by each agent process (`run --agents-per-process`), at least 1.
    pub agents_per_process: u32,
    pub duration_s: f64,
    /// The agents' lease (`--lease-ms`).
    pub lease_ms: u64,
}

/// The faults a plan is drawn from, each with its weight (out of 100).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    KillAgentRestart,
    KillAgent,
    StopAgentShort,
    StopAgentLong,
    KillSomeAgents,
    KillWorld,
    StopWorld,
    KillMonitor,
    StopMonitor,
}

const KINDS: [(Kind, u32); 9] = [
    (Kind::KillAgentRestart, 22),
    (Kind::KillAgent, 5),
    (Kind::StopAgentShort, 8),
    (Kind::StopAgentLong, 8),
    (Kind::KillSomeAgents, 10),
    (Kind::KillWorld, 20),
    (Kind::StopWorld, 8),
    (Kind::KillMonitor, 12),
    (Kind::StopMonitor, 7),
];

/// Percentages a `P% agents` fault takes.
const PERCENTS: [f64; 4] = [10.0, 20.0, 25.0, 50.0];

/// Faults fall in this part of the run (fractions of its duration).
const WINDOW: (f64, f64) = (0.05, 0.5);

/// Hangs of an agent, in leases: a short one lasts at most a fifth of the lease (no death
/// is due: the checker wants under half), a long one 1.5 to 2 leases (the world must
/// declare the agent dead: the checker wants the lease and a second, so leases of 2 s and
/// more). In leases rather than seconds so that a longer lease, which a loaded machine
/// needs, keeps every plan's meaning; at the campaign's 2 s lease these are 0.05 to 0.4 s
/// and 3 to 4 s, exactly the ranges of the plans drawn before hangs followed the lease.
const STOP_SHORT_LEASES: (f64, f64) = (0.025, 0.2);
const STOP_LONG_LEASES: (f64, f64) = (1.5, 2.0);

/// `leases` in seconds for a lease of `lease_ms`.
fn in_leases((lo, hi): (f64, f64), lease_ms: u64) -> (f64, f64) {
    let lease_s = lease_ms as f64 / 1000.0;
    (lo * lease_s, hi * lease_s)
}

/// Rounded down to 0.01: short to print, and never past the bound it was drawn under.
fn hundredths(x: f64) -> f64 {
    (x * 100.0).floor() / 100.0
}

fn uniform(rng: &mut ChaCha8Rng, (lo, hi): (f64, f64)) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// A recovery delay in `range`, at least 0.01 s.
fn delay(rng: &mut ChaCha8Rng, range: (f64, f64)) -> Option<f64> {
    Some(hundredths(uniform(rng, range)).max(0.01))
}

fn pick_kind(rng: &mut ChaCha8Rng) -> Kind {
    let total: u32 = KINDS.iter().map(|(_, w)| w).sum();
    let mut x = rng.random_range(0..total);
    for (kind, w) in KINDS {
        if x < w {
            return kind;
        }
        x -= w;
    }
    Kind::KillWorld
}

/// An agent of a process drawn uniformly among the run's agent processes: consecutive
/// ranges of `per` ids, the last one shorter if `per` does not divide `agents` (as the
/// launcher splits them). With one agent per process this is one draw of an agent.
fn agent(rng: &mut ChaCha8Rng, agents: u32, per: u32) -> u32 {
    let agents = agents.max(1);
    let per = per.clamp(1, agents);
    let process = rng.random_range(0..agents.div_ceil(per));
    if per == 1 {
        return process;
    }
    let start = process * per;
    rng.random_range(start..(start + per).min(agents))
}

/// One fault of `kind` at `at_s`.
fn fault(rng: &mut ChaCha8Rng, kind: Kind, at_s: f64, bounds: Bounds) -> Fault {
    let agents = bounds.agents;
    let agent = Target::One(Process::Agent(agent(
        rng,
        agents,
        bounds.agents_per_process,
    )));
    let (action, target, recover) = match kind {
        Kind::KillAgentRestart => (Action::Kill, agent, delay(rng, (0.05, 0.6))),
        Kind::KillAgent => (Action::Kill, agent, None),
        Kind::StopAgentShort => (
            Action::Stop,
            agent,
            delay(rng, in_leases(STOP_SHORT_LEASES, bounds.lease_ms)),
        ),
        Kind::StopAgentLong => (
            Action::Stop,
            agent,
            delay(rng, in_leases(STOP_LONG_LEASES, bounds.lease_ms)),
        ),
        Kind::KillSomeAgents => {
            let target = if rng.random_bool(0.5) {
                Target::Agents(rng.random_range(1..=(agents / 2).max(1)))
            } else {
                Target::Percent(PERCENTS[rng.random_range(0..PERCENTS.len())])
            };
            let recover = if rng.random_bool(0.7) {
                delay(rng, (0.05, 0.6))
            } else {
                None
            };
            (Action::Kill, target, recover)
        }
        Kind::KillWorld => (
            Action::Kill,
            Target::One(Process::World),
            delay(rng, (0.1, 1.5)),
        ),
        Kind::StopWorld => (
            Action::Stop,
            Target::One(Process::World),
            delay(rng, (0.05, 1.0)),
        ),
        Kind::KillMonitor => (
            Action::Kill,
            Target::One(Process::Monitor),
            delay(rng, (0.1, 1.0)),
        ),
        Kind::StopMonitor => (
            Action::Stop,
            Target::One(Process::Monitor),
            delay(rng, (0.05, 1.0)),
        ),
    };
    Fault::new(action, target, at_s, recover)
}

/// The plan of `seed` for a run within `bounds`, in order of time.
pub fn draw(seed: u64, bounds: Bounds) -> Vec<Fault> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let d = bounds.duration_s.max(0.0);
    let window = (WINDOW.0 * d, WINDOW.1 * d);
    let world_only = rng.random_bool(0.25);
    let n = if world_only {
        rng.random_range(1..=3)
    } else {
        rng.random_range(2..=6)
    };
    let mut faults: Vec<Fault> = Vec::with_capacity(n);
    for _ in 0..n {
        // A third of the faults come right after the previous one (within a simulated
        // second): with wall-time recoveries, those overlap for sure.
        let at = match faults.last() {
            Some(prev) if rng.random_bool(0.35) => {
                (prev.at_s + uniform(&mut rng, (0.0, 1.0))).min(window.1)
            }
            _ => uniform(&mut rng, window),
        };
        let kind = if world_only {
            Kind::KillWorld
        } else {
            pick_kind(&mut rng)
        };
        faults.push(fault(&mut rng, kind, hundredths(at), bounds));
    }
    faults.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    faults
}

/// Whether `faults` only kill and restart the world: such a lockstep run must end with
/// the summary of the run without faults.
pub fn world_kills_only(faults: &[Fault]) -> bool {
    faults.iter().all(|f| {
        f.action == Action::Kill
            && f.target == Target::One(Process::World)
            && f.recover_after_s.is_some()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chaos::{check, inline, parse, render};

    const BOUNDS: Bounds = Bounds {
        agents: 5,
        agents_per_process: 1,
        duration_s: 200.0,
        lease_ms: 2000,
    };

    #[test]
    fn a_seed_draws_the_same_plan_every_time_and_seeds_differ() {
        for seed in 0..50 {
            assert_eq!(draw(seed, BOUNDS), draw(seed, BOUNDS), "seed {seed}");
        }
        let distinct: std::collections::BTreeSet<String> =
            (0..50).map(|s| inline(&draw(s, BOUNDS))).collect();
        assert!(distinct.len() > 45, "{} distinct plans", distinct.len());
    }

    #[test]
    fn every_plan_is_valid_within_its_bounds_and_recoverable() {
        for bounds in [
            BOUNDS,
            Bounds {
                agents: 1,
                agents_per_process: 1,
                duration_s: 5.0,
                lease_ms: 2000,
            },
            Bounds {
                agents: 40,
                agents_per_process: 1,
                duration_s: 1000.0,
                lease_ms: 2000,
            },
            Bounds {
                agents: 10,
                agents_per_process: 3,
                duration_s: 200.0,
                lease_ms: 2000,
            },
            Bounds {
                agents: 3,
                agents_per_process: 8,
                duration_s: 50.0,
                lease_ms: 2000,
            },
        ] {
            for seed in 0..500 {
                let plan = draw(seed, bounds);
                assert!((1..=6).contains(&plan.len()), "seed {seed}: {plan:?}");
                check(&plan, bounds.agents, bounds.duration_s)
                    .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
                assert!(plan.windows(2).all(|w| w[0].at_s <= w[1].at_s));
                for f in &plan {
                    assert!(
                        f.at_s >= 0.0 && f.at_s <= WINDOW.1 * bounds.duration_s,
                        "seed {seed}: {f}"
                    );
                    if let Some(d) = f.recover_after_s {
                        let longest = in_leases(STOP_LONG_LEASES, bounds.lease_ms).1;
                        assert!(d > 0.0 && d <= longest, "seed {seed}: {f}");
                    }
                    if matches!(f.target, Target::One(Process::World | Process::Monitor)) {
                        assert!(f.recover_after_s.is_some(), "seed {seed}: {f}");
                    }
                    if let Target::Agents(k) = f.target {
                        assert!(k >= 1 && k <= bounds.agents, "seed {seed}: {f}");
                    }
                }
            }
        }
    }

    #[test]
    fn with_one_agent_per_process_a_seed_draws_the_plan_it_always_drew() {
        // Seed 1 of the campaign's default bounds, as drawn before processes could host
        // several agents: campaigns and replays of old seeds are unchanged.
        assert_eq!(
            inline(&draw(1, BOUNDS)),
            "stop world at 11.23 s, cont after 0.22 s; kill agent 1 at 21.99 s, restart \
             after 0.31 s; kill world at 28.99 s, restart after 1.26 s; kill agent 4 at \
             35.22 s, restart after 0.55 s; kill 2 agents at 54.64 s; kill monitor at 61.94 \
             s, restart after 0.33 s"
        );
    }

    #[test]
    fn with_several_agents_per_process_each_process_is_named_as_often() {
        // Five agents, four per process: processes 0..4 and 4..5. Drawn by agent, agent 4
        // would be named one time in five; drawn by process, one time in two.
        let bounds = Bounds {
            agents_per_process: 4,
            ..BOUNDS
        };
        let named: Vec<u32> = (0..400)
            .flat_map(|s| draw(s, bounds))
            .filter_map(|f| match f.target {
                Target::One(Process::Agent(id)) => Some(id),
                _ => None,
            })
            .collect();
        assert!(named.iter().all(|&id| id < 5), "{named:?}");
        let last = named.iter().filter(|&&id| id == 4).count() as f64;
        let share = last / named.len() as f64;
        assert!(
            (0.4..=0.6).contains(&share),
            "agent 4 named in {share} of {}",
            named.len()
        );
        // Every agent of the first process is named now and then.
        for id in 0..4 {
            assert!(named.contains(&id), "agent {id} never named");
        }
    }

    #[test]
    fn an_agent_s_hang_is_short_of_half_its_lease_or_past_it_by_a_second_whatever_the_lease() {
        // What the run's checker requires of a hang's consequence (no death under half
        // the lease, a death past the lease and a second), at the campaign's lease and at
        // the longer one a loaded machine needs.
        for lease_ms in [2000u64, 6000] {
            let bounds = Bounds { lease_ms, ..BOUNDS };
            let hangs: Vec<f64> = (0..300)
                .flat_map(|s| draw(s, bounds))
                .filter(|f| {
                    f.action == Action::Stop && matches!(f.target, Target::One(Process::Agent(_)))
                })
                .filter_map(|f| f.recover_after_s)
                .collect();
            let lease_s = lease_ms as f64 / 1000.0;
            let short = hangs.iter().filter(|&&d| d < lease_s / 2.0).count();
            let long = hangs.iter().filter(|&&d| d >= lease_s + 1.0).count();
            assert_eq!(short + long, hangs.len(), "lease {lease_ms} ms: {hangs:?}");
            assert!(
                short > 10 && long > 10,
                "lease {lease_ms} ms: {short} short, {long} long"
            );
        }
    }

    #[test]
    fn a_printed_plan_parses_back_to_the_same_plan() {
        for seed in 0..500 {
            let plan = draw(seed, BOUNDS);
            assert_eq!(parse(&render(&plan)), Ok(plan.clone()), "seed {seed}");
            assert_eq!(parse(&inline(&plan)), Ok(plan), "seed {seed}");
        }
    }

    #[test]
    fn the_seeds_cover_every_kind_of_fault_overlaps_and_world_only_plans() {
        let plans: Vec<Vec<Fault>> = (0..200).map(|s| draw(s, BOUNDS)).collect();
        let all: Vec<&Fault> = plans.iter().flatten().collect();
        let has = |p: &dyn Fn(&Fault) -> bool| all.iter().any(|f| p(f));
        assert!(has(
            &|f| f.action == Action::Stop && matches!(f.target, Target::One(Process::Agent(_)))
        ));
        assert!(has(&|f| f.action == Action::Kill
            && matches!(f.target, Target::One(Process::Agent(_)))
            && f.recover_after_s.is_none()));
        assert!(has(&|f| matches!(f.target, Target::Percent(_))));
        assert!(has(&|f| matches!(f.target, Target::Agents(_))));
        assert!(has(
            &|f| f.target == Target::One(Process::Monitor) && f.action == Action::Stop
        ));
        assert!(has(
            &|f| f.target == Target::One(Process::World) && f.action == Action::Stop
        ));
        let world_only = plans.iter().filter(|p| world_kills_only(p)).count();
        assert!(
            (30..=80).contains(&world_only),
            "{world_only} world-only plans"
        );
        let close = plans
            .iter()
            .filter(|p| p.windows(2).any(|w| w[1].at_s - w[0].at_s <= 1.0))
            .count();
        assert!(close >= 40, "{close} plans with faults within a second");
    }
}
