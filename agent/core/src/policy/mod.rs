//! The decision rules, one file each: NOD's opinion dynamics (`nod`) and the four
//! baselines, which share the mechanics of a robot committed to one patch (`committed`)
//! and differ only in when they switch (`threshold`, `response_threshold`, `fixed`,
//! `random`). Each implements `Rule`; `PolicyState` holds the rule's own state and is the
//! one place that picks the rule. A rule sees the agent's common state (`Common`) and
//! nothing else: no clock, no I/O, only the robot's own seeded stream.

pub(crate) mod committed;
pub(crate) mod fixed;
pub(crate) mod nod;
pub(crate) mod random;
pub mod response_threshold;
pub(crate) mod threshold;

use nalgebra::Vector2;
use nodswarm_protocol::Policy;
use rand_chacha::ChaCha8Rng;

use self::committed::Committed;
use self::fixed::Fixed;
use self::nod::Nod;
use self::random::Random;
use self::response_threshold::ResponseThreshold;
use self::threshold::Threshold;
use crate::common::Common;

/// What a policy moves on over one tick: the measured x in metres, the efficiency q and
/// the NOD bias b; over a tick whose observation never came, the last ones, held.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Inputs {
    pub(crate) x_m: f64,
    pub(crate) q: f64,
    pub(crate) b: f64,
}

/// A decision rule: where the robot heads, its command, and how its opinion moves over a
/// tick.
pub(crate) trait Rule {
    /// The x of the current waypoint, in metres (its y is the draw's, for every rule).
    fn waypoint_x(&self, common: &Common) -> f64;

    /// The velocity command at `position` for the tick, toward `waypoint`.
    fn velocity(
        &self,
        common: &Common,
        inputs: Inputs,
        position: Vector2<f64>,
        waypoint: Vector2<f64>,
    ) -> Vector2<f64>;

    /// Moves the opinion over the tick at `t_s`, of `dt_s`, on `inputs`: after the
    /// command of an observed tick, and for each tick whose observation never came.
    fn pass_tick(&mut self, common: &mut Common, inputs: Inputs, t_s: f64, dt_s: f64);
}

/// The policy of one agent with the state it keeps of its own (a baseline's commitment).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) enum PolicyState {
    Nod(Nod),
    Threshold(Committed<Threshold>),
    ResponseThreshold(Committed<ResponseThreshold>),
    Fixed(Committed<Fixed>),
    Random(Committed<Random>),
}

impl PolicyState {
    /// The policy's state at the start and the opinion z(0), for a robot on `side` of
    /// x = 0 (+1, -1, or 0 exactly on it), with |z(0)| = `z0_abs`.
    pub(crate) fn start(
        policy: Policy,
        side: f64,
        rng: &mut ChaCha8Rng,
        z0_abs: f64,
    ) -> (Self, f64) {
        match policy {
            Policy::Nod => (Self::Nod(Nod), side * z0_abs),
            Policy::Threshold => Committed::start(side, rng, z0_abs, Self::Threshold),
            Policy::ResponseThreshold => {
                Committed::start(side, rng, z0_abs, Self::ResponseThreshold)
            }
            Policy::Fixed => Committed::start(side, rng, z0_abs, Self::Fixed),
            Policy::Random => Committed::start(side, rng, z0_abs, Self::Random),
        }
    }

    /// Commits a baseline's robot to `commitment` (+1 or -1) at `t_s`, as its own rule
    /// would switch it; false for NOD, whose opinion no one but its dynamics sets.
    pub(crate) fn commit_to(&mut self, c: &mut Common, commitment: f64, t_s: f64) -> bool {
        match self {
            Self::Nod(_) => return false,
            Self::Threshold(r) => r.commit_to(c, commitment, t_s),
            Self::ResponseThreshold(r) => r.commit_to(c, commitment, t_s),
            Self::Fixed(r) => r.commit_to(c, commitment, t_s),
            Self::Random(r) => r.commit_to(c, commitment, t_s),
        }
        true
    }

    pub(crate) fn rule(&self) -> &dyn Rule {
        match self {
            Self::Nod(r) => r,
            Self::Threshold(r) => r,
            Self::ResponseThreshold(r) => r,
            Self::Fixed(r) => r,
            Self::Random(r) => r,
        }
    }

    pub(crate) fn rule_mut(&mut self) -> &mut dyn Rule {
        match self {
            Self::Nod(r) => r,
            Self::Threshold(r) => r,
            Self::ResponseThreshold(r) => r,
            Self::Fixed(r) => r,
            Self::Random(r) => r,
        }
    }
}
