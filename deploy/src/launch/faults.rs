//! The chaos plan as it unfolds in a run: which processes a due fault hits (by the run's
//! seed for "N agents" and "P% agents"; a fault on an agent hits the process hosting it,
//! so every agent there, and its restart starts that whole process again), the signals,
//! the restarts and continues when their time comes, and the reports the world logs as
//! fault events. The plan itself was parsed and checked before the run (`chaos/plan.rs`,
//! `config/`); nothing here reads flags.

use std::collections::{BTreeSet, VecDeque};
use std::ops::Range;
use std::time::Duration;

use anyhow::Result;
use nix::sys::signal::Signal;
use nodswarm_protocol::keys::Keys;
use nodswarm_protocol::{codec, FaultAck, FaultReport};
use rand::seq::IndexedRandom as _;
use rand::SeedableRng as _;
use tokio::time::Instant;
use tracing::{info, warn};

use super::children::{host_names, Children};
use super::proc::{host_index, Proc, Procs};
use crate::chaos::{self, Action, Fault, Process, Target};

/// What a fault does to one process when its `after` has passed (a choice of agents was
/// resolved into processes when the fault was injected).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Recovery {
    Restart(Process),
    Cont(Process),
}

/// The fault plan as it unfolds: faults not yet due, recoveries not yet due, and the
/// reports the world has not yet acknowledged (it logs each as an event).
pub(super) struct Chaos {
    faults: VecDeque<Fault>,
    recoveries: Vec<(Instant, Recovery)>,
    reports: VecDeque<FaultReport>,
    rng: rand_chacha::ChaCha8Rng,
    pub world_down: bool,
    pub monitor_down: bool,
    /// Agents the launcher itself killed or stopped (their exit is not news): every agent
    /// of each process it took down.
    pub agents_down: BTreeSet<u32>,
    /// The robots each agent process hosts (consecutive ranges in id order): a fault on an
    /// agent hits its process, so every agent there.
    hosts: Vec<Range<u32>>,
    /// Report ids: a random base (a restarted launcher would not collide), then +1.
    next_report_id: u64,
}

impl Chaos {
    /// The plan `faults` (in order of time) for a run of `seed` whose agent processes
    /// host `hosts`.
    pub fn new(faults: Vec<Fault>, seed: u64, hosts: Vec<Range<u32>>) -> Self {
        Self {
            faults: faults.into(),
            recoveries: Vec::new(),
            reports: VecDeque::new(),
            // Which agents "kill 20% agents" hits: the run's seed decides.
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x00c4_a05e),
            world_down: false,
            monitor_down: false,
            agents_down: BTreeSet::new(),
            hosts,
            next_report_id: nodswarm_protocol::wall::session_token() >> 16,
        }
    }

    /// Whether a fault is still to come (its time must then be hit closely) or a
    /// recovery (the end of the run must then be seen at once, see `run_over`).
    pub fn pending(&self) -> bool {
        !self.faults.is_empty() || !self.recoveries.is_empty()
    }

    /// The world has finished: an agent's restart or continue not yet due is not done
    /// (the run it would rejoin is over, and the world would log it after the end, where
    /// no `events.csv` has it). The world's and the monitor's recoveries stay: the run
    /// cannot end without them (a hung monitor has yet to take the final state).
    pub fn run_over(&mut self) {
        self.recoveries.retain(|(_, r)| {
            let keep = !matches!(
                r,
                Recovery::Restart(Process::Agent(_)) | Recovery::Cont(Process::Agent(_))
            );
            if !keep {
                info!(recovery = ?r, "the run ended before this recovery was due: not done");
            }
            keep
        });
    }

    /// Queues a report for the world; returns its id.
    fn report(&mut self, what: String, agents: Vec<u32>) -> u64 {
        info!(fault = what, ?agents, "chaos");
        self.next_report_id += 1;
        self.reports.push_back(FaultReport {
            id: self.next_report_id,
            what,
            agents,
            wall_ms: nodswarm_protocol::wall::now_ms(),
        });
        self.next_report_id
    }

    /// The agents that share agent `id`'s process (`id` itself among them).
    fn hosted_with(&self, id: u32) -> Range<u32> {
        host_index(&self.hosts, id).map_or(id..id.saturating_add(1), |h| self.hosts[h].clone())
    }

    /// The processes `target` hits: none if it is down already (killed or stopped, its
    /// recovery pending: one fault at a time per process), else the world, the monitor or
    /// agents' processes, each named by one agent it hosts. A choice of agents is drawn
    /// among those up; chosen agents that share a process hit it once, named by the
    /// lowest of them.
    fn hits(&mut self, target: Target) -> Vec<Process> {
        match target {
            Target::One(Process::World) if self.world_down => vec![],
            Target::One(Process::Monitor) if self.monitor_down => vec![],
            Target::One(Process::Agent(id)) if self.agents_down.contains(&id) => vec![],
            Target::One(process) => vec![process],
            Target::Agents(_) | Target::Percent(_) => {
                let agents = self.hosts.last().map_or(0, |h| h.end);
                let up: Vec<u32> = (0..agents)
                    .filter(|id| !self.agents_down.contains(id))
                    .collect();
                let k = chaos::count_of(target, agents as usize).min(up.len());
                let mut chosen: Vec<u32> = up.choose_multiple(&mut self.rng, k).copied().collect();
                chosen.sort_unstable();
                // Sorted ids of consecutive ranges: those of one process are neighbours.
                chosen.dedup_by_key(|id| host_index(&self.hosts, *id));
                chosen.into_iter().map(Process::Agent).collect()
            }
        }
    }

    /// Sends `signal` to `who` (for an agent, its process) and, if it reached a running
    /// process, marks `who` down (for an agent, every agent of its process); whether it
    /// did. A process that has exited already (and is reaped here) is not hit.
    fn take_down(&mut self, who: Process, signal: Signal, procs: &mut Procs) -> bool {
        let Some(proc) = Proc::of(procs, who) else {
            return false;
        };
        if proc.exited() || !proc.signal(signal) {
            return false;
        }
        match who {
            Process::World => self.world_down = true,
            Process::Monitor => self.monitor_down = true,
            Process::Agent(id) => {
                let hosted = self.hosted_with(id);
                self.agents_down.extend(hosted);
            }
        }
        true
    }

    /// Injects every fault due at simulated time `t_s`.
    pub fn inject_due(&mut self, t_s: f64, procs: &mut Procs) {
        while self.faults.front().is_some_and(|f| f.at_s <= t_s + 1e-9) {
            let Some(f) = self.faults.pop_front() else {
                break;
            };
            let chosen = self.hits(f.target);
            let signal = match f.action {
                Action::Kill => Signal::SIGKILL,
                Action::Stop => Signal::SIGSTOP,
            };
            let mut hit = Vec::new();
            let mut whos = Vec::new();
            // The processes of several agents it hit, as their ranges.
            let mut shared = Vec::new();
            for &who in &chosen {
                if !self.take_down(who, signal, procs) {
                    warn!(fault = f.text, %who, "the process is gone already: not hit");
                    continue;
                }
                whos.push(who);
                if let Process::Agent(id) = who {
                    let hosted = self.hosted_with(id);
                    if hosted.len() > 1 {
                        shared.push(format!("{}..{}", hosted.start, hosted.end));
                    }
                    hit.extend(hosted);
                }
                if let Some(after) = f.recover_after_s {
                    let at = Instant::now() + Duration::from_secs_f64(after);
                    self.recoveries.push((
                        at,
                        match f.action {
                            Action::Kill => Recovery::Restart(who),
                            Action::Stop => Recovery::Cont(who),
                        },
                    ));
                }
            }
            let what = match (&f.target, whos.as_slice()) {
                (_, []) if chosen.is_empty() => {
                    warn!(fault = f.text, "target already down: skipped");
                    format!("skipped (target already down): {}", f.text)
                }
                (_, []) => format!("skipped (target gone): {}", f.text),
                (Target::Agents(_) | Target::Percent(_), _) => format!("{} {}", f.action, f.target),
                (_, [who]) => format!("{} {who}", f.action),
                _ => f.text.clone(),
            };
            let what = match shared.len() {
                0 => what,
                1 => format!("{what} (its process, agents {})", shared[0]),
                _ => format!("{what} (their processes, agents {})", shared.join(", ")),
            };
            self.report(format!("{what} at t = {t_s:.2} s"), hit);
        }
    }

    /// Restarts or continues whatever is due.
    pub async fn recover_due(
        &mut self,
        children: &mut Children<'_>,
        procs: &mut Procs,
    ) -> Result<()> {
        let now = Instant::now();
        let due: Vec<Recovery> = self
            .recoveries
            .iter()
            .filter(|(at, _)| *at <= now)
            .map(|(_, r)| *r)
            .collect();
        self.recoveries.retain(|(at, _)| *at > now);
        for r in due {
            match r {
                Recovery::Cont(who) => self.cont(who, procs),
                Recovery::Restart(Process::World) => {
                    let _ = procs.world.child.wait().await;
                    // Reported first, and the resumed world logs `resumed` only once it
                    // has logged this report (and so the kill's, sent before it).
                    let report = self.report("restart world (resume)".into(), Vec::new());
                    procs.world = children.start_world(Some(report)).await?;
                    self.world_down = false;
                }
                Recovery::Restart(Process::Monitor) => {
                    let _ = procs.monitor.child.wait().await;
                    procs.monitor = children.monitor(true)?;
                    self.monitor_down = false;
                    self.report("restart monitor (resume)".into(), Vec::new());
                }
                Recovery::Restart(Process::Agent(id)) => {
                    // The whole process, with every agent it hosts.
                    let ids = self.hosted_with(id);
                    let Some(proc) = Proc::of(procs, Process::Agent(id)) else {
                        continue;
                    };
                    let _ = proc.child.wait().await;
                    *proc = children.agent(ids.clone(), true)?;
                    for i in ids.clone() {
                        self.agents_down.remove(&i);
                    }
                    let (name, _) = host_names(&ids);
                    self.report(format!("restart {name}"), ids.collect());
                }
            }
        }
        Ok(())
    }

    /// SIGCONT to a stopped process (for an agent, its process), which is up again.
    fn cont(&mut self, who: Process, procs: &mut Procs) {
        let Some(proc) = Proc::of(procs, who) else {
            return;
        };
        let _ = proc.signal(Signal::SIGCONT);
        let (name, agents) = match who {
            Process::World => {
                self.world_down = false;
                (who.to_string(), Vec::new())
            }
            Process::Monitor => {
                self.monitor_down = false;
                (who.to_string(), Vec::new())
            }
            Process::Agent(id) => {
                let ids = self.hosted_with(id);
                for i in ids.clone() {
                    self.agents_down.remove(&i);
                }
                (host_names(&ids).0, ids.collect())
            }
        };
        self.report(format!("cont {name}"), agents);
    }

    /// Hands the world the reports it has not acknowledged yet, in order.
    pub async fn deliver(&mut self, session: &zenoh::Session, keys: &Keys) {
        while let Some(report) = self.reports.front() {
            if self.world_down {
                return;
            }
            let Ok(bytes) = codec::encode(report) else {
                self.reports.pop_front();
                continue;
            };
            let Ok(replies) = session
                .get(keys.world_fault())
                .payload(bytes)
                .timeout(Duration::from_secs(1))
                .await
            else {
                return;
            };
            let acked = match replies.recv_async().await {
                Ok(reply) => reply
                    .result()
                    .ok()
                    .and_then(|s| codec::decode::<FaultAck>(&s.payload().to_bytes()).ok())
                    .is_some(),
                Err(_) => false,
            };
            if !acked {
                return;
            }
            self.reports.pop_front();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::split_ids;
    use crate::launch::proc::Kind;

    #[test]
    fn a_target_that_is_down_already_is_hit_no_more() {
        let mut c = Chaos::new(Vec::new(), 1, split_ids(4, 1));
        c.world_down = true;
        c.agents_down.insert(2);
        assert_eq!(c.hits(Target::One(Process::World)), vec![]);
        assert_eq!(c.hits(Target::One(Process::Agent(2))), vec![]);
        assert_eq!(
            c.hits(Target::One(Process::Monitor)),
            vec![Process::Monitor]
        );
        assert_eq!(
            c.hits(Target::One(Process::Agent(3))),
            vec![Process::Agent(3)]
        );
    }

    #[test]
    fn a_choice_of_agents_is_drawn_among_those_up_by_the_seed() {
        let draw = |seed| {
            let mut c = Chaos::new(Vec::new(), seed, split_ids(10, 1));
            c.agents_down.extend([0, 5]);
            c.hits(Target::Percent(50.0))
        };
        let chosen = draw(3);
        assert_eq!(chosen.len(), 5);
        assert!(chosen.windows(2).all(|w| match (w[0], w[1]) {
            (Process::Agent(a), Process::Agent(b)) => a < b,
            _ => false,
        }));
        assert!(!chosen.contains(&Process::Agent(0)) && !chosen.contains(&Process::Agent(5)));
        assert_eq!(draw(3), chosen, "the same seed draws the same agents");
        // More agents than are up: every agent that is up.
        let mut c = Chaos::new(Vec::new(), 1, split_ids(3, 1));
        c.agents_down.extend([0, 1]);
        assert_eq!(
            c.hits(Target::Agents(3)),
            vec![Process::Agent(2)],
            "only agent 2 is up"
        );
    }

    #[test]
    fn a_fault_on_an_agent_hits_its_process_once_and_every_agent_it_hosts() {
        let mut c = Chaos::new(Vec::new(), 3, split_ids(10, 4));
        assert_eq!(c.hosted_with(5), 4..8);
        assert_eq!(c.hosted_with(9), 8..10);
        // Every agent drawn: each process once, named by its lowest agent.
        assert_eq!(
            c.hits(Target::Percent(100.0)),
            vec![Process::Agent(0), Process::Agent(4), Process::Agent(8)]
        );
        // Agents of a process taken down are all down: none is hit again.
        c.agents_down.extend(c.hosted_with(1));
        assert_eq!(c.hits(Target::One(Process::Agent(3))), vec![]);
        assert_eq!(
            c.hits(Target::Agents(6)),
            vec![Process::Agent(4), Process::Agent(8)]
        );
    }

    #[test]
    fn at_the_end_of_the_run_only_the_agents_recoveries_are_dropped() {
        let mut c = Chaos::new(Vec::new(), 1, split_ids(4, 1));
        let at = Instant::now() + Duration::from_secs(60);
        c.recoveries = vec![
            (at, Recovery::Restart(Process::Agent(1))),
            (at, Recovery::Restart(Process::World)),
            (at, Recovery::Cont(Process::Agent(2))),
            (at, Recovery::Cont(Process::Monitor)),
        ];
        assert!(c.pending());
        c.run_over();
        let left: Vec<Recovery> = c.recoveries.iter().map(|(_, r)| *r).collect();
        assert_eq!(
            left,
            vec![
                Recovery::Restart(Process::World),
                Recovery::Cont(Process::Monitor)
            ]
        );
    }

    /// A child that runs `sh -c script`, logging into `dir`.
    fn child(dir: &std::path::Path, name: &str, script: &str) -> Proc {
        Proc::spawn(
            std::path::Path::new("/bin/sh"),
            name.to_owned(),
            &["-c".to_owned(), script.to_owned()],
            dir.join(format!("{name}.log")),
            Kind::Role,
            false,
        )
        .expect("spawns")
    }

    #[tokio::test]
    async fn a_fault_on_a_process_that_is_gone_is_reported_as_not_done_and_never_recovered() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut procs = Procs {
            world: child(dir.path(), "world", "sleep 30"),
            monitor: child(dir.path(), "monitor", "sleep 30"),
            agents: vec![
                child(dir.path(), "agent-0", "exit 0"),
                child(dir.path(), "agent-1", "sleep 30"),
            ],
            hosts: split_ids(2, 1),
        };
        // Agent 0 ends on its own (and is reaped) before the faults are due.
        let _ = procs.agents[0].child.wait().await;
        let plan = chaos::parse(
            "kill agent 0 at 1s, restart after 1s; kill agent 1 at 1s, restart after 1s",
        )
        .expect("plan");
        let mut c = Chaos::new(plan, 1, procs.hosts.clone());
        c.inject_due(1.0, &mut procs);
        let reports: Vec<_> = c.reports.iter().map(|r| r.what.clone()).collect();
        assert_eq!(reports.len(), 2, "{reports:?}");
        assert!(
            reports[0].starts_with("skipped (target gone): kill agent 0"),
            "{reports:?}"
        );
        assert!(reports[1].starts_with("kill agent 1"), "{reports:?}");
        assert!(c.reports[0].agents.is_empty(), "agent 0 was not hit");
        assert_eq!(c.reports[1].agents, vec![1]);
        // Only the agent really killed is down and will be restarted.
        assert_eq!(c.agents_down, BTreeSet::from([1]));
        assert_eq!(c.recoveries.len(), 1);
        assert_eq!(c.recoveries[0].1, Recovery::Restart(Process::Agent(1)));
        // Agent 1 did die of the SIGKILL.
        let status = procs.agents[1].child.wait().await.expect("waits");
        assert!(!status.success());
        procs.world.signal(Signal::SIGKILL);
        procs.monitor.signal(Signal::SIGKILL);
    }
}
