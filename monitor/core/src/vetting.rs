//! What the monitor takes: the checks every world state and telemetry passes before it
//! reaches the aggregate, so that a client on an unsecured bus cannot end the run or
//! change its totals with a forged message. Each check is something every real message
//! satisfies, so a real run loses nothing to them:
//!
//! - a state belongs to the run the monitor follows (`RunFacts`: run id, robot count,
//!   length and time step, fixed by the first state taken);
//! - a state is consistent in itself (ticks within the run, `finished` exactly at its
//!   end, the time its tick's, robots in id order, trash conserved per patch, the robots'
//!   pickups the patches');
//! - a state is not older than the newest taken (a restarted world repeats its last tick,
//!   which is not older) and its cumulative counters did not go back;
//! - a state fits what the world's confirmed log says (`tally::Bounds`);
//! - telemetry names a robot of the run, a tick within it, and finite numbers.
//!
//! A state that says the run is over is taken only once the log confirms the end (the
//! aggregate holds it meanwhile, `aggregate`); it is then checked against the complete
//! log, and not against the states before it, which forged ones may have preceded.

use nodswarm_protocol::{DropKind, PatchId, Telemetry, WorldState};
use serde::{Deserialize, Serialize};

use crate::tally::Bounds;

/// What stays the same over a run: from the first state taken.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RunFacts {
    pub run_id: u64,
    pub robots: u32,
    pub ticks_total: u64,
    pub dt_s: f64,
}

impl RunFacts {
    pub fn of(s: &WorldState) -> Self {
        Self {
            run_id: s.run_id,
            robots: robot_count(s),
            ticks_total: s.ticks_total,
            dt_s: s.dt_s,
        }
    }

    /// Whether `s` is of this run.
    pub fn fit(&self, s: &WorldState) -> bool {
        s.run_id == self.run_id
            && robot_count(s) == self.robots
            && s.ticks_total == self.ticks_total
            && s.dt_s.to_bits() == self.dt_s.to_bits()
    }
}

fn robot_count(s: &WorldState) -> u32 {
    u32::try_from(s.robots.len()).unwrap_or(u32::MAX)
}

/// Checks a state that does not claim the end, against the run, itself, the newest state
/// taken and the log.
pub fn check_state(
    s: &WorldState,
    facts: Option<&RunFacts>,
    newest: Option<&WorldState>,
    log: &Bounds,
) -> Result<(), DropKind> {
    if newest.is_some_and(|n| s.tick < n.tick) {
        return Err(DropKind::StaleState);
    }
    check_final(s, facts, log)?;
    match newest {
        Some(n) if !follows(n, s) => Err(DropKind::InconsistentState),
        _ => Ok(()),
    }
}

/// Checks a state against the run, itself and the log only: the checks of the end, whose
/// log is complete.
pub fn check_final(s: &WorldState, facts: Option<&RunFacts>, log: &Bounds) -> Result<(), DropKind> {
    let fits = facts.is_none_or(|f| f.fit(s)) && consistent(s) && fits_log(s, log);
    if fits {
        Ok(())
    } else {
        Err(DropKind::InconsistentState)
    }
}

/// What every state a world publishes satisfies, whatever came before it.
fn consistent(s: &WorldState) -> bool {
    let trash_balances = s
        .patches
        .iter()
        .all(|p| p.initial.checked_add(p.added) == p.collected.checked_add(p.remaining));
    let by_patch = s
        .patches
        .iter()
        .try_fold(0u64, |sum, p| sum.checked_add(p.collected));
    let by_robot = s
        .robots
        .iter()
        .try_fold(0u64, |sum, r| sum.checked_add(r.collected));
    s.tick <= s.ticks_total
        && s.finished == (s.tick == s.ticks_total)
        && s.dt_s.is_finite()
        && s.dt_s > 0.0
        && s.t_s.to_bits() == (s.tick as f64 * s.dt_s).to_bits()
        && s.robots
            .iter()
            .enumerate()
            .all(|(i, r)| u32::try_from(i) == Ok(r.id) && r.position.iter().all(|v| v.is_finite()))
        && trash_balances
        && by_patch.is_some()
        && by_patch == by_robot
}

/// Whether `s` can come after `newest` in the same run: every cumulative counter is at
/// least what it was (equal ticks included: a restarted world publishes its last tick
/// again, possibly with the placements of the tick it was starting).
fn follows(newest: &WorldState, s: &WorldState) -> bool {
    let patches =
        newest.patches.iter().zip(&s.patches).all(|(a, b)| {
            b.initial == a.initial && b.added >= a.added && b.collected >= a.collected
        });
    let robots = newest
        .robots
        .iter()
        .zip(&s.robots)
        .all(|(a, b)| b.collected >= a.collected && b.switches >= a.switches);
    let (a, b) = (newest.counters, s.counters);
    let counters = [
        (a.missed_commands, b.missed_commands),
        (a.malformed, b.malformed),
        (a.non_finite, b.non_finite),
        (a.unknown_agent, b.unknown_agent),
        (a.wrong_session, b.wrong_session),
        (a.stale_tick, b.stale_tick),
        (a.rejoins, b.rejoins),
        (newest.safety.violation_ticks, s.safety.violation_ticks),
        (newest.safety.infeasible_solves, s.safety.infeasible_solves),
    ]
    .iter()
    .all(|(before, now)| now >= before);
    patches && robots && counters && s.deaths.len() >= newest.deaths.len()
}

/// Whether `s`'s trash and robots fit what the confirmed log says.
fn fits_log(s: &WorldState, log: &Bounds) -> bool {
    robot_count(s) >= log.robots_min
        && PatchId::ALL.iter().all(|&p| {
            let t = s.patches[p.index()];
            log.admit(p, t.initial, t.added, t.collected)
        })
}

/// Checks telemetry against the run (unknown before the first state taken).
pub fn check_telemetry(t: &Telemetry, facts: Option<&RunFacts>) -> Result<(), DropKind> {
    let finite = [t.t_s, t.z, t.b, t.u, t.q, t.s]
        .iter()
        .chain(t.waypoint.iter())
        .chain(t.position.iter())
        .all(|v| v.is_finite());
    let of_run = facts.is_some_and(|f| t.agent < f.robots && t.tick <= f.ticks_total);
    if finite && of_run {
        Ok(())
    } else {
        Err(DropKind::ImplausibleTelemetry)
    }
}
