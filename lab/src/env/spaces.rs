//! The observation and action vectors of `Env`, with their names and bounds: what a
//! binding turns into Gymnasium `Box`es.
//!
//! One robot's observation, `OBSERVATION_DIM` values in this order (`OBSERVATION_NAMES`),
//! each from the `Observation` message its agent process receives, but q:
//!
//! | name | value | bounds |
//! |---|---|---|
//! | `x_m`, `y_m` | the measured position, m | the arena, `[-half_width_m, half_width_m]` and `[-half_height_m, half_height_m]` |
//! | `patch` | the patch the robot is in: 0 none, 1 or 2 | `[0, 2]` |
//! | `picked` | pieces it picked up in the last step | `[0, pieces_total]` |
//! | `picked_total` | pieces it picked up since it joined | `[0, pieces_total]` |
//! | `u_signal` | the attention the environment signals it, 0 if none | `[0, the largest u of the scenario's signals]` (0 without signals) |
//! | `q` | its efficiency, as its agent core computes it from these messages: (pieces in the patch + q0) / (distance travelled in it / l + eps) | `[0, (pieces_total + q0) / eps]` |
//! | `t_s` | the tick's simulated time, s | `[0, ticks dt_s]` |
//!
//! `pieces_total` counts every piece the run places (initial and events). An action is
//! `[vx, vy]` in m/s within the robot's speed limit (a square the world clips to the
//! disc of that radius) under `Control::Velocity`, or one patch number, 1 or 2, under
//! `Control::Patch` (a discrete choice of two).

use nodswarm_protocol::Observation;
use nodswarm_world_core::Scenario;

use super::Control;

/// The length of one robot's observation.
pub const OBSERVATION_DIM: usize = 8;

/// The names of the observation's components, in order.
pub const OBSERVATION_NAMES: [&str; OBSERVATION_DIM] = [
    "x_m",
    "y_m",
    "patch",
    "picked",
    "picked_total",
    "u_signal",
    "q",
    "t_s",
];

/// Index of each component in the observation vector.
pub mod index {
    pub const X_M: usize = 0;
    pub const Y_M: usize = 1;
    pub const PATCH: usize = 2;
    pub const PICKED: usize = 3;
    pub const PICKED_TOTAL: usize = 4;
    pub const U_SIGNAL: usize = 5;
    pub const Q: usize = 6;
    pub const T_S: usize = 7;
}

/// The bounds of every robot's observation vector (a Gymnasium `Box(low, high)`).
#[derive(Debug, Clone, PartialEq)]
pub struct ObservationSpace {
    pub low: Vec<f64>,
    pub high: Vec<f64>,
    pub names: Vec<&'static str>,
}

impl ObservationSpace {
    /// The bounds in `scenario` (see the module's table).
    pub fn of(scenario: &Scenario) -> Self {
        let pieces = scenario.pieces_total() as f64;
        let m = &scenario.model;
        let u_high = scenario.signals.iter().map(|s| s.u).fold(0.0, f64::max);
        let t_high = scenario.ticks() as f64 * scenario.dt_s;
        let (w, h) = (scenario.arena.half_width_m, scenario.arena.half_height_m);
        ObservationSpace {
            low: vec![-w, -h, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            high: vec![
                w,
                h,
                2.0,
                pieces,
                pieces,
                u_high,
                (pieces + m.q0) / m.eps,
                t_high,
            ],
            names: OBSERVATION_NAMES.to_vec(),
        }
    }

    /// Whether `values` (one robot's vector) lies within the bounds.
    pub fn contains(&self, values: &[f64]) -> bool {
        values.len() == self.low.len()
            && values
                .iter()
                .zip(self.low.iter().zip(&self.high))
                .all(|(v, (lo, hi))| lo <= v && v <= hi)
    }
}

/// What one robot's action is.
#[derive(Debug, Clone, PartialEq)]
pub enum ActionKind {
    /// A `Box(low, high)` of these names.
    Continuous { names: Vec<&'static str> },
    /// One of `choices` values, given as these numbers.
    Discrete { choices: Vec<f64> },
}

/// The bounds of one robot's action.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionSpace {
    pub low: Vec<f64>,
    pub high: Vec<f64>,
    pub kind: ActionKind,
}

impl ActionSpace {
    /// Robot `id`'s action under `control` in `scenario`.
    pub fn of(scenario: &Scenario, control: Control, id: u32) -> Self {
        match control {
            Control::Velocity => {
                let v = scenario.speed_max_for(id);
                ActionSpace {
                    low: vec![-v, -v],
                    high: vec![v, v],
                    kind: ActionKind::Continuous {
                        names: vec!["vx_mps", "vy_mps"],
                    },
                }
            }
            Control::Patch => ActionSpace {
                low: vec![1.0],
                high: vec![2.0],
                kind: ActionKind::Discrete {
                    choices: vec![1.0, 2.0],
                },
            },
        }
    }
}

/// Writes the vector of `message` with efficiency `q` into `row`.
pub(crate) fn write_observation(message: &Observation, q: f64, row: &mut [f64]) {
    row[index::X_M] = message.position.x;
    row[index::Y_M] = message.position.y;
    row[index::PATCH] = message.patch.map_or(0.0, |p| f64::from(p.number()));
    row[index::PICKED] = f64::from(message.picked);
    row[index::PICKED_TOTAL] = message.picked_total as f64;
    row[index::U_SIGNAL] = message.u_signal.unwrap_or(0.0);
    row[index::Q] = q;
    row[index::T_S] = message.t_s;
}
