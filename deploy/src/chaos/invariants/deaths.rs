//! `consequences-on-record` for the agents: a killed agent dies or rejoins, an agent hung
//! past its lease dies, a restarted one rejoins, all the agents of one process alike. While
//! neither the world nor the monitor was hit nearby, a killed agent dies within half its
//! lease (its token goes with the connection), one hung past its lease dies no sooner than
//! half the lease and before it is continued, one hung for less than half its lease does
//! not die, and the agents of one process die within half a lease of each other.

use std::ops::Range;

use nodswarm_monitor_core::tables::EventRow;

use crate::chaos::{Action, Fault, Process, Target};

use super::faults::{agent_of, Done, Faults, Hit};
use super::{Record, Violations, CONSEQUENCES as C, END_SLACK_MS, TOLERANCE_MS};

/// The record as the checks of agents' deaths and rejoins look at it.
pub(super) struct Watch<'a, 'f> {
    faults: &'a Faults<'f>,
    r: &'a Record,
    lease_ms: u64,
    /// Half the lease parts a kill's deaths (the token goes with the connection at once)
    /// from a hang's (the token goes when the lease runs out).
    half_lease_ms: u64,
    /// Spans in which the world was down or waiting for the monitor.
    outages: Vec<(u64, u64)>,
}

/// What decides which consequences a fault owes.
struct Circumstances {
    /// Neither the world nor the monitor was hit around this fault: the deaths of its
    /// agents are its own, and come when its kind of fault makes them come.
    quiet: bool,
    /// A hang past the lease (and a second), or one never continued.
    long: bool,
    /// A hang shorter than half the lease.
    short: bool,
    /// Until when the fault's consequences are watched for.
    watched_until: u64,
}

/// One agent of a process a fault hit.
struct Agent<'a> {
    fault: &'a Fault,
    /// When the fault was done.
    at_ms: u64,
    id: u32,
    /// The agent in messages.
    who: String,
    /// Its first death from the fault on.
    death: Option<&'a EventRow>,
    /// When its process was restarted or continued, if it was.
    recovered: Option<u64>,
}

impl<'a, 'f> Watch<'a, 'f> {
    pub(super) fn new(faults: &'a Faults<'f>, r: &'a Record, lease_ms: u64) -> Self {
        let outages = faults
            .done
            .iter()
            .filter(|d| {
                matches!(
                    d.fault.target,
                    Target::One(Process::World | Process::Monitor)
                )
            })
            .map(|d| {
                let until = d.recovered_ms[0].map_or(u64::MAX, |t| t + END_SLACK_MS);
                (d.wall_ms.saturating_sub(END_SLACK_MS), until)
            })
            .collect();
        Self {
            faults,
            r,
            lease_ms,
            half_lease_ms: lease_ms / 2,
            outages,
        }
    }

    /// The consequences fault `d` owes on every agent process it hit.
    pub(super) fn fault(&self, d: &Done<'_>, v: &mut Violations) {
        let watched_until = d.wall_ms + self.lease_ms + 2000;
        let hang_ms = d.fault.recover_after_s.map(|s| s * 1000.0);
        let c = Circumstances {
            quiet: self
                .outages
                .iter()
                .all(|&(a, b)| b < d.wall_ms || a > watched_until),
            long: hang_ms.is_none_or(|ms| ms >= (self.lease_ms + 1000) as f64),
            short: hang_ms.is_some_and(|ms| ms < self.half_lease_ms as f64),
            watched_until,
        };
        for (hit, recovered) in d.hits.iter().zip(&d.recovered_ms) {
            if let Hit::Agents(ids) = hit {
                self.process(d, ids, *recovered, &c, v);
            }
        }
    }

    /// Each agent of the process hosting `ids` that `d` hit, then the process as a whole.
    fn process(
        &self,
        d: &Done<'_>,
        ids: &Range<u32>,
        recovered: Option<u64>,
        c: &Circumstances,
        v: &mut Violations,
    ) {
        // The deaths of this process's agents of this fault, to see them together.
        let mut deaths_ms = Vec::new();
        for id in ids.clone() {
            let a = Agent {
                fault: d.fault,
                at_ms: d.wall_ms,
                id,
                who: agent_of(id, ids),
                death: self.of_agent(id, &["died"], d.wall_ms),
                recovered,
            };
            deaths_ms.extend(self.killed_agent_dies(&a, c, v));
            deaths_ms.extend(self.agent_hung_past_its_lease_dies(&a, c, v));
            self.agent_hung_briefly_does_not_die(&a, c, v);
            self.recovered_agent_rejoins(&a, v);
        }
        self.agents_of_a_process_die_together(d.fault, ids, &deaths_ms, v);
    }

    /// A killed agent dies, within half its lease while the run was quiet; otherwise it
    /// dies or rejoins. Its death's wall time, if it counts for its process.
    fn killed_agent_dies(
        &self,
        a: &Agent<'_>,
        c: &Circumstances,
        v: &mut Violations,
    ) -> Option<u64> {
        let (f, who, half_lease_ms) = (a.fault, &a.who, self.half_lease_ms);
        if f.action != Action::Kill || !self.ran_on(a.at_ms) || self.unjoined_at(a.id, a.at_ms) {
            return None;
        }
        match a.death {
            Some(x) if c.quiet => {
                if x.wall_ms > a.at_ms + half_lease_ms {
                    v.push(
                        C,
                        format!(
                            "`{f}`: {who} died {} ms after the kill, later than half its lease \
                             ({half_lease_ms} ms)",
                            x.wall_ms - a.at_ms
                        ),
                    );
                }
                return Some(x.wall_ms);
            }
            Some(_) => {}
            None if c.quiet => v.push(C, format!("`{f}`: {who} did not die")),
            None => {
                if self
                    .of_agent(a.id, &["rejoined", "joined"], a.at_ms)
                    .is_none()
                {
                    v.push(C, format!("`{f}`: {who} neither died nor rejoined"));
                }
            }
        }
        None
    }

    /// An agent hung past its lease in a quiet run is declared dead, no sooner than half
    /// its lease and before it is continued. Its death's wall time, if it died.
    fn agent_hung_past_its_lease_dies(
        &self,
        a: &Agent<'_>,
        c: &Circumstances,
        v: &mut Violations,
    ) -> Option<u64> {
        let (f, who, half_lease_ms) = (a.fault, &a.who, self.half_lease_ms);
        if !(f.action == Action::Stop && c.long && c.quiet && self.ran_on(c.watched_until)) {
            return None;
        }
        let Some(x) = a.death else {
            v.push(
                C,
                format!(
                    "`{f}`: {who} hung past its lease ({} ms) was not declared dead",
                    self.lease_ms
                ),
            );
            return None;
        };
        if x.wall_ms + TOLERANCE_MS < a.at_ms + half_lease_ms {
            v.push(
                C,
                format!(
                    "`{f}`: {who} died {} ms after the stop, sooner than half its lease \
                     ({half_lease_ms} ms)",
                    x.wall_ms.saturating_sub(a.at_ms)
                ),
            );
        } else if a.recovered.is_some_and(|at| x.wall_ms > at + TOLERANCE_MS) {
            v.push(
                C,
                format!(
                    "`{f}`: {who} was declared dead only after its cont (seq {})",
                    x.seq
                ),
            );
        }
        Some(x.wall_ms)
    }

    /// An agent hung for less than half its lease in a quiet run does not die of it (up
    /// to its cont only: a fault right after it may kill the process).
    fn agent_hung_briefly_does_not_die(
        &self,
        a: &Agent<'_>,
        c: &Circumstances,
        v: &mut Violations,
    ) {
        let (Action::Stop, true, true, Some(at)) = (a.fault.action, c.short, c.quiet, a.recovered)
        else {
            return;
        };
        let died = self.r.events.iter().find(|x| {
            x.event == "died"
                && x.agent == Some(a.id)
                && x.wall_ms + TOLERANCE_MS >= a.at_ms
                && x.wall_ms < at
        });
        if let Some(x) = died {
            v.push(
                C,
                format!(
                    "`{}`: {} died (seq {}) of a hang shorter than half its lease ({} ms)",
                    a.fault, a.who, x.seq, self.half_lease_ms
                ),
            );
        }
    }

    /// A restarted agent, or a continued one that died of its hang, rejoins after its
    /// recovery, unless the run ended first or a later kill ended it before it joined.
    fn recovered_agent_rejoins(&self, a: &Agent<'_>, v: &mut Violations) {
        let Some(at) = a.recovered else {
            return;
        };
        let died = self.r.events.iter().any(|x| {
            x.event == "died"
                && x.agent == Some(a.id)
                && x.wall_ms + TOLERANCE_MS >= a.at_ms
                && x.wall_ms <= at + TOLERANCE_MS
        });
        let must_rejoin = a.fault.action == Action::Kill || died;
        if must_rejoin
            && self.ran_on(at)
            && !self.killed_before_joining(a.id, at)
            && self.of_agent(a.id, &["rejoined", "joined"], at).is_none()
        {
            v.push(
                C,
                format!("`{}`: {} did not rejoin after its recovery", a.fault, a.who),
            );
        }
    }

    /// One process, one connection: its agents' tokens go together, within half a lease.
    fn agents_of_a_process_die_together(
        &self,
        f: &Fault,
        ids: &Range<u32>,
        deaths_ms: &[u64],
        v: &mut Violations,
    ) {
        let (Some(first), Some(last)) = (deaths_ms.iter().min(), deaths_ms.iter().max()) else {
            return;
        };
        if last - first > self.half_lease_ms {
            v.push(
                C,
                format!(
                    "`{f}`: the agents of its process (agents {}..{}) died {} ms apart, more \
                     than half their lease ({} ms)",
                    ids.start,
                    ids.end,
                    last - first,
                    self.half_lease_ms
                ),
            );
        }
    }

    /// The first event of agent `id` among `events` from `from_ms` on.
    fn of_agent(&self, id: u32, events: &[&str], from_ms: u64) -> Option<&'a EventRow> {
        self.r.events.iter().find(|x| {
            x.agent == Some(id) && events.contains(&x.event) && x.wall_ms + TOLERANCE_MS >= from_ms
        })
    }

    /// Whether the run went on long enough after `from_ms` for a consequence to be due.
    fn ran_on(&self, from_ms: u64) -> bool {
        from_ms.saturating_add(END_SLACK_MS) < self.faults.finished_ms
    }

    fn joined_between(&self, id: u32, from_ms: u64, to_ms: u64) -> bool {
        self.r.events.iter().any(|x| {
            x.agent == Some(id)
                && (x.event == "joined" || x.event == "rejoined")
                && x.wall_ms + TOLERANCE_MS >= from_ms
                && x.wall_ms <= to_ms + TOLERANCE_MS
        })
    }

    /// The kills of agent `id`'s process, at their wall times, with when it restarted.
    fn kills_of(&self, id: u32) -> impl Iterator<Item = (u64, Option<u64>)> + '_ {
        self.faults
            .done
            .iter()
            .filter(|d| d.fault.action == Action::Kill)
            .flat_map(move |d| {
                d.hits
                    .iter()
                    .zip(&d.recovered_ms)
                    .filter_map(move |(hit, rec)| match hit {
                        Hit::Agents(ids) if ids.contains(&id) => Some((d.wall_ms, *rec)),
                        _ => None,
                    })
            })
    }

    /// Whether a kill at `at_ms` finds agent `id` restarted but not joined yet: a loaded
    /// machine may start the new process more slowly than a fast lockstep run reaches its
    /// next fault. Its process had no session, so it can neither die nor have rejoined.
    fn unjoined_at(&self, id: u32, at_ms: u64) -> bool {
        self.kills_of(id).any(|(_, restarted)| {
            restarted.is_some_and(|r| r < at_ms && !self.joined_between(id, r, at_ms))
        })
    }

    /// Whether a later kill ended the process restarted at `restarted_ms` before it
    /// joined: no rejoin is due.
    fn killed_before_joining(&self, id: u32, restarted_ms: u64) -> bool {
        self.kills_of(id).any(|(kill_ms, _)| {
            kill_ms > restarted_ms && !self.joined_between(id, restarted_ms, kill_ms)
        })
    }
}
