//! `consequences-on-record`: what the plan's faults must have caused, and nothing else.
//! Here the world's and the monitor's part, and the summary's counts; what a fault on
//! agents' processes must cause, and when, is `deaths.rs`.

use std::collections::BTreeMap;

use nodswarm_monitor_core::gaps::GapKind;

use crate::chaos::{Action, Process, Target};

use super::deaths::Watch;
use super::faults::{Faults, Hit};
use super::{Expect, Record, Violations, CONSEQUENCES as C, TOLERANCE_MS};

impl Faults<'_> {
    /// `consequences-on-record`, in the order of the module's list.
    pub(super) fn consequences(&self, r: &Record, e: &Expect<'_>, v: &mut Violations) {
        self.world_restarts_resume(r, v);
        self.monitor_kills_lie_in_gaps(r, v);
        let watch = Watch::new(self, r, e.lease_ms);
        for d in &self.done {
            watch.fault(d, v);
        }
        self.explained(r, v);
        summary_counts_the_record(r, v);
    }

    /// How many recoveries on record have the text `what`.
    fn recoveries_of(&self, what: &str) -> usize {
        self.recoveries.iter().filter(|x| x.what == what).count()
    }

    /// Each world restart has its `resumed` event.
    fn world_restarts_resume(&self, r: &Record, v: &mut Violations) {
        let resumed = r.events.iter().filter(|x| x.event == "resumed").count();
        let world_restarts = self.recoveries_of("restart world (resume)");
        if resumed != world_restarts {
            v.push(
                C,
                format!("{world_restarts} world restarts, {resumed} resumed events"),
            );
        }
    }

    /// Each monitor kill lies in a monitor gap, and there is at most one gap per restart: a
    /// monitor killed again before its first snapshot resumes from the same old one, and
    /// its two restarts leave one gap.
    fn monitor_kills_lie_in_gaps(&self, r: &Record, v: &mut Violations) {
        let monitor_restarts = self.recoveries_of("restart monitor (resume)");
        // `lost` gaps are the rows' invariant's (`rows-complete`).
        let gaps: Vec<_> = r
            .summary
            .monitor_gaps
            .iter()
            .filter(|g| g.kind == GapKind::Down)
            .collect();
        if gaps.len() > monitor_restarts || (monitor_restarts > 0 && gaps.is_empty()) {
            v.push(
                C,
                format!(
                    "{monitor_restarts} monitor restarts, {} monitor gaps",
                    gaps.len()
                ),
            );
        }
        for d in &self.done {
            if d.fault.action != Action::Kill || d.fault.target != Target::One(Process::Monitor) {
                continue;
            }
            let t = d.t_s;
            if !gaps
                .iter()
                .any(|g| g.from_t_s <= t + 0.5 && g.to_t_s + 0.5 >= t)
            {
                v.push(C, format!("`{}`: no monitor gap around t = {t} s", d.fault));
            }
        }
    }

    /// Every death of an agent follows a fault on it, every rejoin a recovery of it: by
    /// any time, an agent has died at most as often as it was hit, and rejoined at most
    /// as often as it was restarted or continued.
    fn explained(&self, r: &Record, v: &mut Violations) {
        let causes = self.causes_by_agent();
        let mut seen: BTreeMap<(u32, bool), usize> = BTreeMap::new();
        for x in &r.events {
            let (Some(id), rejoin) = (x.agent, x.event == "rejoined") else {
                continue;
            };
            if !(rejoin || x.event == "died") {
                continue;
            }
            let n = seen.entry((id, rejoin)).or_default();
            *n += 1;
            let (hits, recoveries) = causes
                .get(&id)
                .map_or((&[][..], &[][..]), |(h, c)| (h.as_slice(), c.as_slice()));
            let before = if rejoin { recoveries } else { hits };
            let causes = before
                .iter()
                .filter(|&&t| t <= x.wall_ms + TOLERANCE_MS)
                .count();
            if *n > causes {
                let (what, cause) = if rejoin {
                    ("rejoined", "restart or continue")
                } else {
                    ("died", "fault")
                };
                v.push(
                    C,
                    format!(
                        "agent {id} {what} (seq {}) {} times, after {causes} {cause}s of it",
                        x.seq, *n
                    ),
                );
            }
        }
    }

    /// For each agent, the wall times of the faults that hit it and of its recoveries.
    fn causes_by_agent(&self) -> BTreeMap<u32, (Vec<u64>, Vec<u64>)> {
        let mut causes: BTreeMap<u32, (Vec<u64>, Vec<u64>)> = BTreeMap::new();
        for d in &self.done {
            for hit in &d.hits {
                if let Hit::Agents(ids) = hit {
                    for id in ids.clone() {
                        causes.entry(id).or_default().0.push(d.wall_ms);
                    }
                }
            }
        }
        for x in &self.recoveries {
            for &id in &x.agents {
                causes.entry(id).or_default().1.push(x.row.wall_ms);
            }
        }
        causes
    }
}

/// The summary counts the deaths and rejoins of `events.csv`.
fn summary_counts_the_record(r: &Record, v: &mut Violations) {
    let died = r.events.iter().filter(|x| x.event == "died").count();
    let rejoined = r.events.iter().filter(|x| x.event == "rejoined").count() as u64;
    if r.summary.deaths.len() != died || r.summary.rejoins != rejoined {
        v.push(
            C,
            format!(
                "summary.json has {} deaths and {} rejoins, events.csv {died} and {rejoined}",
                r.summary.deaths.len(),
                r.summary.rejoins
            ),
        );
    }
}
