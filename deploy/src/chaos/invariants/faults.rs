//! `faults-on-record` and `recoveries-on-record`: the plan's faults matched to the fault
//! events the launcher reported, and each recovery the plan asks for to one on record.
//! What the match finds (`Faults`) is what `consequences.rs` and `deaths.rs` check the
//! rest of the record against.

use std::ops::Range;

use nodswarm_monitor_core::tables::EventRow;

use crate::chaos::{self, Action, Fault, Process, Target};

use super::{Expect, Record, Violations, END_SLACK_MS, TOLERANCE_MS};

/// A fault event as the launcher reported it: an injection (`kill agent 3 at t = 8.05
/// s`, `skipped (...): ...`) or a recovery (`restart agent 3`, `cont world`).
#[derive(Debug, Clone)]
pub(super) struct Reported<'a> {
    pub row: &'a EventRow,
    /// The report without its time and agent list.
    pub what: &'a str,
    /// The simulated time the injection was done at (recoveries have none).
    pub t_s: Option<f64>,
    pub agents: Vec<u32>,
}

impl<'a> Reported<'a> {
    fn of(row: &'a EventRow) -> Option<Self> {
        if row.event != "fault" {
            return None;
        }
        let (body, listed) = match row.detail.find(" (agents [") {
            Some(i) => (
                &row.detail[..i],
                row.detail[i + " (agents [".len()..]
                    .trim_end_matches("])")
                    .split_whitespace()
                    .filter_map(|a| a.parse().ok())
                    .collect(),
            ),
            None => (row.detail.as_str(), Vec::new()),
        };
        let agents = row.agent.map_or(listed, |a| vec![a]);
        let (what, t_s) = match body.rfind(" at t = ") {
            Some(i) => (
                &body[..i],
                Some(
                    body[i + " at t = ".len()..]
                        .trim_end_matches(" s")
                        .parse()
                        .unwrap_or(f64::NAN),
                ),
            ),
            None => (body, None),
        };
        Some(Self {
            row,
            what,
            t_s,
            agents,
        })
    }
}

/// What a fault took down: the world, the monitor, or one agent process with the agents
/// it hosts (one agent, with one agent per process).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) enum Hit {
    World,
    Monitor,
    Agents(Range<u32>),
}

/// The name the launcher gives the process hosting `ids` (`agent 3`, `agents 0..4`).
fn process_name(ids: &Range<u32>) -> String {
    if ids.len() == 1 {
        format!("agent {}", ids.start)
    } else {
        format!("agents {}..{}", ids.start, ids.end)
    }
}

/// Agent `id` in messages: with the process it shares, if it shares one.
pub(super) fn agent_of(id: u32, ids: &Range<u32>) -> String {
    if ids.len() == 1 {
        format!("agent {id}")
    } else {
        format!(
            "agent {id} of its process (agents {}..{})",
            ids.start, ids.end
        )
    }
}

/// The process of `hosts` that hosts agent `id` (agent `id` alone if none does).
fn host_of(hosts: &[Range<u32>], id: u32) -> Range<u32> {
    hosts
        .iter()
        .find(|h| h.contains(&id))
        .cloned()
        .unwrap_or(id..id.saturating_add(1))
}

/// `agents` as the whole processes of `hosts` they make up, in order, each once; `None`
/// if they are not: an agent missing from its process, a repeat, or out of order.
pub(super) fn whole_processes(hosts: &[Range<u32>], agents: &[u32]) -> Option<Vec<Range<u32>>> {
    let mut processes = Vec::new();
    let mut rest = agents;
    while let Some(&first) = rest.first() {
        let host = hosts.iter().find(|h| h.start == first)?.clone();
        let n = host.len();
        if rest.len() < n || !rest[..n].iter().copied().eq(host.clone()) {
            return None;
        }
        if processes
            .last()
            .is_some_and(|p: &Range<u32>| p.start >= host.start)
        {
            return None;
        }
        processes.push(host);
        rest = &rest[n..];
    }
    Some(processes)
}

/// What the launcher adds to a fault's report when it hit processes of several agents:
/// ` (its process, agents 0..4)`, ` (their processes, agents 0..4, 4..8)`, with `;` for
/// `,` as `events.csv` writes them.
fn shared_suffix(hits: &[Hit]) -> String {
    let shared: Vec<String> = hits
        .iter()
        .filter_map(|h| match h {
            Hit::Agents(ids) if ids.len() > 1 => Some(format!("{}..{}", ids.start, ids.end)),
            _ => None,
        })
        .collect();
    match shared.len() {
        0 => String::new(),
        1 => format!(" (its process; agents {})", shared[0]),
        _ => format!(" (their processes; agents {})", shared.join("; ")),
    }
}

/// A fault of the plan that was done, the processes it hit and their recoveries.
#[derive(Debug, Clone)]
pub(super) struct Done<'a> {
    pub fault: &'a Fault,
    pub wall_ms: u64,
    /// The simulated time it was done at.
    pub t_s: f64,
    pub hits: Vec<Hit>,
    /// For each hit, the wall time of its recovery on record.
    pub recovered_ms: Vec<Option<u64>>,
}

/// The plan's faults as the record shows them.
#[derive(Debug, Default)]
pub(super) struct Faults<'a> {
    pub done: Vec<Done<'a>>,
    /// Every recovery on record: what, and when.
    pub recoveries: Vec<Reported<'a>>,
    /// When the world logged the end (never, as far as a due check goes, without one).
    pub finished_ms: u64,
}

/// The recovery the launcher reports for a fault `action` on `hit`.
fn recovery_text(action: Action, hit: &Hit) -> String {
    match (action, hit) {
        (Action::Kill, Hit::World) => "restart world (resume)".into(),
        (Action::Kill, Hit::Monitor) => "restart monitor (resume)".into(),
        (Action::Kill, Hit::Agents(ids)) => format!("restart {}", process_name(ids)),
        (Action::Stop, Hit::World) => "cont world".into(),
        (Action::Stop, Hit::Monitor) => "cont monitor".into(),
        (Action::Stop, Hit::Agents(ids)) => format!("cont {}", process_name(ids)),
    }
}

impl<'a> Faults<'a> {
    /// Matches the plan to the fault events: `faults-on-record` and
    /// `recoveries-on-record`.
    pub(super) fn of(r: &'a Record, e: &Expect<'a>, v: &mut Violations) -> Self {
        let reported: Vec<Reported<'a>> = r.events.iter().filter_map(Reported::of).collect();
        let (injections, recoveries): (Vec<_>, Vec<_>) =
            reported.into_iter().partition(|x| x.t_s.is_some());
        let finished_ms = r
            .events
            .iter()
            .find(|x| x.event == "finished")
            .map_or(u64::MAX, |x| x.wall_ms);
        if injections.len() != e.faults.len() {
            v.push(
                "faults-on-record",
                format!(
                    "the plan has {} faults, events.csv {} fault events with a time",
                    e.faults.len(),
                    injections.len()
                ),
            );
        }
        let agents = r.world.robots.len();
        let hosts = crate::config::split_ids(agents as u32, e.agents_per_process);
        let done = e
            .faults
            .iter()
            .zip(&injections)
            .filter_map(|(f, inj)| done_as_planned(f, inj, &hosts, agents, v))
            .collect();
        let mut faults = Self {
            done,
            recoveries,
            finished_ms,
        };
        faults.match_recoveries(v);
        faults
    }

    /// `recoveries-on-record`: each restart or continue the plan asks for, in order of
    /// when it is due, is the first one on record with its text no earlier than that.
    fn match_recoveries(&mut self, v: &mut Violations) {
        let mut wanted: Vec<(u64, usize, usize)> = Vec::new();
        for (i, d) in self.done.iter().enumerate() {
            if let Some(after) = d.fault.recover_after_s {
                let due = d.wall_ms + (after * 1000.0).round() as u64;
                wanted.extend((0..d.hits.len()).map(|k| (due, i, k)));
            }
        }
        wanted.sort_unstable();
        let mut used = vec![false; self.recoveries.len()];
        for (due, i, k) in wanted {
            let d = &self.done[i];
            let who = &d.hits[k];
            let text = recovery_text(d.fault.action, who);
            // A recovery names every agent of the process it brings back.
            let agents: Vec<u32> = match who {
                Hit::Agents(ids) => ids.clone().collect(),
                Hit::World | Hit::Monitor => Vec::new(),
            };
            let found = self.recoveries.iter().enumerate().position(|(j, x)| {
                !used[j]
                    && x.what == text
                    && x.agents == agents
                    && x.row.wall_ms + TOLERANCE_MS >= due
            });
            match found {
                Some(j) => {
                    used[j] = true;
                    self.done[i].recovered_ms[k] = Some(self.recoveries[j].row.wall_ms);
                }
                None => {
                    let overtaken = matches!(who, Hit::Agents(_))
                        && due.saturating_add(END_SLACK_MS) >= self.finished_ms;
                    if !overtaken {
                        v.push(
                            "recoveries-on-record",
                            format!(
                                "`{}`: no `{text}` in events.csv from {} ms after it on",
                                d.fault,
                                due - d.wall_ms
                            ),
                        );
                    }
                }
            }
        }
        for (x, used) in self.recoveries.iter().zip(used) {
            if !used {
                v.push(
                    "recoveries-on-record",
                    format!(
                        "`{}` (seq {}) answers no fault of the plan, or came early",
                        x.what, x.row.seq
                    ),
                );
            }
        }
    }
}

/// Fault `f` as the injection `inj` on record reports it, if it was done: it is done no
/// earlier than its time, and the report names the processes it should have hit (all
/// of `hosts` that the agents it names make up).
fn done_as_planned<'a>(
    f: &'a Fault,
    inj: &Reported<'_>,
    hosts: &[Range<u32>],
    agents: usize,
    v: &mut Violations,
) -> Option<Done<'a>> {
    let t = inj.t_s.unwrap_or(f64::NAN);
    if t.is_nan() || t < f.at_s - 0.006 {
        v.push(
            "faults-on-record",
            format!("`{f}` was done at t = {t} s (seq {})", inj.row.seq),
        );
    }
    if inj.what.starts_with("skipped (") {
        if !inj.what.ends_with(&f.text.replace(',', ";")) {
            v.push(
                "faults-on-record",
                format!("`{f}`: seq {} reports `{}`", inj.row.seq, inj.what),
            );
        }
        return None;
    }
    let (hits, right_agents) = hits_of(f.target, &inj.agents, hosts, agents);
    let want = format!("{} {}{}", f.action, f.target, shared_suffix(&hits));
    if inj.what != want {
        v.push(
            "faults-on-record",
            format!("`{f}`: seq {} reports `{}`", inj.row.seq, inj.what),
        );
        return None;
    }
    if !right_agents {
        v.push(
            "faults-on-record",
            format!("`{f}` hit agents {:?} (seq {})", inj.agents, inj.row.seq),
        );
    }
    Some(Done {
        fault: f,
        wall_ms: inj.row.wall_ms,
        t_s: t,
        recovered_ms: vec![None; hits.len()],
        hits,
    })
}

/// What a fault on `target` that reported hitting `hit` (agent ids) took down, and
/// whether those are the agents it should have hit. A fault on an agent hits its whole
/// process; a choice of agents hits each chosen agent's process once, so at most as many
/// processes as it names.
fn hits_of(target: Target, hit: &[u32], hosts: &[Range<u32>], agents: usize) -> (Vec<Hit>, bool) {
    match target {
        Target::One(Process::Agent(id)) => {
            let host = host_of(hosts, id);
            let right = hit.iter().copied().eq(host.clone());
            (vec![Hit::Agents(host)], right)
        }
        Target::One(Process::World) => (vec![Hit::World], hit.is_empty()),
        Target::One(Process::Monitor) => (vec![Hit::Monitor], hit.is_empty()),
        Target::Agents(_) | Target::Percent(_) => match whole_processes(hosts, hit) {
            Some(processes) => (
                processes.iter().cloned().map(Hit::Agents).collect(),
                (1..=chaos::count_of(target, agents)).contains(&processes.len()),
            ),
            None => (
                hit.iter()
                    .map(|&a| Hit::Agents(a..a.saturating_add(1)))
                    .collect(),
                false,
            ),
        },
    }
}
