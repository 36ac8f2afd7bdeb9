//! The kinds of bad input a role drops, and the counter every shell keeps of them: each
//! kind is logged the first time it is seen and counted always.

use std::collections::BTreeMap;

/// One kind of dropped input. The world's kinds are counted in `WorldCounters` and reach
/// `summary.json`'s `dropped` under `summary_key`, and so are the monitor's (counted by
/// its aggregate); the others stay in their role's log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum DropKind {
    /// A command that does not decode.
    Malformed,
    /// A command with a NaN or infinite velocity.
    NonFinite,
    /// A command or a join for a robot the scenario does not have.
    UnknownAgent,
    /// A command without the session token of the agent's current join.
    WrongSession,
    /// A command for a tick that is over (or not yet begun).
    StaleTick,
    /// A command or join whose agent field names another robot than its key.
    WrongKey,
    /// A join for a robot another live agent process holds.
    JoinHeld,
    /// An input the world's inbox had no room for (a flood).
    Shed,
    /// An observation that does not decode (agent).
    MalformedObservation,
    /// An observation for another robot or session (agent).
    ForeignObservation,
    /// A well-formed observation the model cannot step on: NaN, infinite or out of range
    /// (agent).
    ImplausibleObservation,
    /// A join grant the model cannot run on: an empty patch, a NaN parameter (agent).
    ImplausibleGrant,
    /// A world state that does not decode (monitor).
    MalformedState,
    /// A world event that does not decode (monitor).
    MalformedEvent,
    /// Telemetry that does not decode (monitor).
    MalformedTelemetry,
    /// A world state older than the newest one the monitor took (monitor).
    StaleState,
    /// A world state no real world sends: another run, broken invariants, totals the
    /// world's event log contradicts, an end the log does not confirm (monitor).
    InconsistentState,
    /// An event that contradicts the world's event log, or lies far beyond it (monitor).
    ForgedEvent,
    /// Telemetry for a robot the run does not have, or with a NaN or infinite value
    /// (monitor).
    ImplausibleTelemetry,
    /// A world state older than the newest taken, of a tick the monitor had already taken
    /// from the world's ring of recent states: the bus's own copy, arriving late after the
    /// monitor's stall. Not hostile input (monitor).
    LateStateAfterStall,
}

impl DropKind {
    /// The kinds the world counts, in the order of `summary.json`'s `dropped`.
    pub const WORLD: [DropKind; 8] = [
        DropKind::Malformed,
        DropKind::NonFinite,
        DropKind::UnknownAgent,
        DropKind::WrongSession,
        DropKind::StaleTick,
        DropKind::WrongKey,
        DropKind::JoinHeld,
        DropKind::Shed,
    ];

    /// The name in `summary.json`'s `dropped`.
    pub fn summary_key(self) -> &'static str {
        match self {
            DropKind::Malformed => "malformed",
            DropKind::NonFinite => "non_finite",
            DropKind::UnknownAgent => "unknown_agent",
            DropKind::WrongSession => "wrong_session",
            DropKind::StaleTick => "stale_tick",
            DropKind::WrongKey => "wrong_key",
            DropKind::JoinHeld => "join_held",
            DropKind::Shed => "shed",
            DropKind::MalformedObservation => "malformed_observation",
            DropKind::ForeignObservation => "foreign_observation",
            DropKind::ImplausibleObservation => "implausible_observation",
            DropKind::ImplausibleGrant => "implausible_grant",
            DropKind::MalformedState => "malformed_state",
            DropKind::MalformedEvent => "malformed_event",
            DropKind::MalformedTelemetry => "malformed_telemetry",
            DropKind::StaleState => "stale_state",
            DropKind::InconsistentState => "inconsistent_state",
            DropKind::ForgedEvent => "forged_event",
            DropKind::ImplausibleTelemetry => "implausible_telemetry",
            DropKind::LateStateAfterStall => "late_state_after_stall",
        }
    }

    /// The name in the roles' logs.
    pub fn log_name(self) -> &'static str {
        match self {
            DropKind::Malformed => "malformed",
            DropKind::NonFinite => "non-finite",
            DropKind::UnknownAgent => "unknown-agent",
            DropKind::WrongSession => "wrong-session",
            DropKind::StaleTick => "stale-tick",
            DropKind::WrongKey => "wrong-key",
            DropKind::JoinHeld => "join-held",
            DropKind::Shed => "shed",
            DropKind::MalformedObservation => "malformed-observation",
            DropKind::ForeignObservation => "foreign-observation",
            DropKind::ImplausibleObservation => "implausible-observation",
            DropKind::ImplausibleGrant => "implausible-grant",
            DropKind::MalformedState => "malformed-state",
            DropKind::MalformedEvent => "malformed-event",
            DropKind::MalformedTelemetry => "malformed-telemetry",
            DropKind::StaleState => "stale-state",
            DropKind::InconsistentState => "inconsistent-state",
            DropKind::ForgedEvent => "forged-event",
            DropKind::ImplausibleTelemetry => "implausible-telemetry",
            DropKind::LateStateAfterStall => "late-state-after-stall",
        }
    }
}

/// Counts dropped inputs by kind and says when a kind is seen for the first time, so that
/// shells log each kind of bad input once and count every occurrence.
#[derive(Debug, Default, Clone)]
pub struct DropCounter {
    counts: BTreeMap<DropKind, u64>,
}

impl DropCounter {
    /// Records one drop of `kind`; true the first time this kind is seen.
    pub fn record(&mut self, kind: DropKind) -> bool {
        let n = self.counts.entry(kind).or_insert(0);
        *n += 1;
        *n == 1
    }

    /// Every kind seen so far with its count, as `kind=count` words in kind order (empty
    /// when nothing was dropped): the line a role logs when it ends.
    pub fn tally(&self) -> String {
        self.counts
            .iter()
            .map(|(kind, n)| format!("{}={n}", kind.summary_key()))
            .collect::<Vec<_>>()
            .join(" ")
    }
}
