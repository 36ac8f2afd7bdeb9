//! Imperfect links between the world and its agents (`[links]` of the scenario), applied by
//! the world in lockstep so that a run with lossy links is as reproducible as one without:
//! the fate of every message comes from a stream of the run's seed that nothing else
//! draws from, one draw after another in robot-id order at the start of every tick,
//! whatever the bus did. A lost observation is not sent, so its agent does not step that
//! tick; a lost command is dropped; in both cases the robot keeps the command it was
//! moving on (its last command in effect), as a robot's controller holds its last set
//! point. With a delay of d ticks the command an agent sends at tick k takes effect at
//! tick k + d, the robot keeping its last command until then. A command that is simply
//! missing (the agent missed the deadline, or is dead) stops the robot, as without links.

use std::collections::VecDeque;

use nalgebra::Vector2;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The loss model of one direction (observations or commands), the same for every agent.
/// In the scenario it is a table with `model` and that model's probabilities (and only
/// those); it is stored through the same plain table, so that it also travels in binary
/// formats that have no tags (the world's checkpoint).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(try_from = "LossFields", into = "LossFields")]
pub enum Loss {
    /// Nothing is lost.
    #[default]
    None,
    /// Each message is lost with probability `loss`, independently.
    Bernoulli { loss: f64 },
    /// A two-state Markov channel per agent: it moves from good to bad with probability
    /// `p_good_to_bad` and back with `p_bad_to_good` at every message, then loses the
    /// message with probability `loss_good` or `loss_bad` of its state: losses in bursts.
    /// Its mean loss rate is pi_bad loss_bad + (1 - pi_bad) loss_good, with pi_bad =
    /// p_good_to_bad / (p_good_to_bad + p_bad_to_good).
    GilbertElliott {
        p_good_to_bad: f64,
        p_bad_to_good: f64,
        loss_good: f64,
        loss_bad: f64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
enum LossModel {
    None,
    Bernoulli,
    GilbertElliott,
}

/// `Loss` as the scenario spells it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct LossFields {
    model: LossModel,
    #[serde(default)]
    loss: Option<f64>,
    #[serde(default)]
    p_good_to_bad: Option<f64>,
    #[serde(default)]
    p_bad_to_good: Option<f64>,
    #[serde(default)]
    loss_good: Option<f64>,
    #[serde(default)]
    loss_bad: Option<f64>,
}

impl TryFrom<LossFields> for Loss {
    type Error = String;

    fn try_from(f: LossFields) -> Result<Self, String> {
        let given = [
            ("loss", f.loss),
            ("p_good_to_bad", f.p_good_to_bad),
            ("p_bad_to_good", f.p_bad_to_good),
            ("loss_good", f.loss_good),
            ("loss_bad", f.loss_bad),
        ];
        let (name, wanted): (&str, &[&str]) = match f.model {
            LossModel::None => ("none", &[]),
            LossModel::Bernoulli => ("bernoulli", &["loss"]),
            LossModel::GilbertElliott => (
                "gilbert-elliott",
                &["p_good_to_bad", "p_bad_to_good", "loss_good", "loss_bad"],
            ),
        };
        if let Some((field, _)) = given
            .iter()
            .find(|(f, v)| v.is_some() && !wanted.contains(f))
        {
            return Err(format!("{field} is not a value of model {name}"));
        }
        if let Some((field, _)) = given
            .iter()
            .find(|(f, v)| v.is_none() && wanted.contains(f))
        {
            return Err(format!("model {name} needs {field}"));
        }
        let v = |x: Option<f64>| x.unwrap_or_default();
        Ok(match f.model {
            LossModel::None => Loss::None,
            LossModel::Bernoulli => Loss::Bernoulli { loss: v(f.loss) },
            LossModel::GilbertElliott => Loss::GilbertElliott {
                p_good_to_bad: v(f.p_good_to_bad),
                p_bad_to_good: v(f.p_bad_to_good),
                loss_good: v(f.loss_good),
                loss_bad: v(f.loss_bad),
            },
        })
    }
}

impl From<Loss> for LossFields {
    fn from(l: Loss) -> Self {
        let none = LossFields {
            model: LossModel::None,
            loss: None,
            p_good_to_bad: None,
            p_bad_to_good: None,
            loss_good: None,
            loss_bad: None,
        };
        match l {
            Loss::None => none,
            Loss::Bernoulli { loss } => LossFields {
                model: LossModel::Bernoulli,
                loss: Some(loss),
                ..none
            },
            Loss::GilbertElliott {
                p_good_to_bad,
                p_bad_to_good,
                loss_good,
                loss_bad,
            } => LossFields {
                model: LossModel::GilbertElliott,
                p_good_to_bad: Some(p_good_to_bad),
                p_bad_to_good: Some(p_bad_to_good),
                loss_good: Some(loss_good),
                loss_bad: Some(loss_bad),
                ..none
            },
        }
    }
}

impl Loss {
    /// The probabilities this model is made of, named as in the scenario.
    pub fn probabilities(&self) -> Vec<(&'static str, f64)> {
        match *self {
            Loss::None => Vec::new(),
            Loss::Bernoulli { loss } => vec![("loss", loss)],
            Loss::GilbertElliott {
                p_good_to_bad,
                p_bad_to_good,
                loss_good,
                loss_bad,
            } => vec![
                ("p_good_to_bad", p_good_to_bad),
                ("p_bad_to_good", p_bad_to_good),
                ("loss_good", loss_good),
                ("loss_bad", loss_bad),
            ],
        }
    }

    /// The long-run share of messages lost.
    pub fn mean_loss(&self) -> f64 {
        match *self {
            Loss::None => 0.0,
            Loss::Bernoulli { loss } => loss,
            Loss::GilbertElliott {
                p_good_to_bad,
                p_bad_to_good,
                loss_good,
                loss_bad,
            } => {
                let moves = p_good_to_bad + p_bad_to_good;
                let bad = if moves > 0.0 {
                    p_good_to_bad / moves
                } else {
                    0.0
                };
                bad * loss_bad + (1.0 - bad) * loss_good
            }
        }
    }

    /// Whether the next message on a channel in state `bad` is lost; moves the state on.
    /// Draws nothing without a loss model.
    fn lost(&self, bad: &mut bool, rng: &mut ChaCha8Rng) -> bool {
        match *self {
            Loss::None => false,
            Loss::Bernoulli { loss } => rng.random::<f64>() < loss,
            Loss::GilbertElliott {
                p_good_to_bad,
                p_bad_to_good,
                loss_good,
                loss_bad,
            } => {
                let flip = rng.random::<f64>();
                *bad = if *bad {
                    flip >= p_bad_to_good
                } else {
                    flip < p_good_to_bad
                };
                rng.random::<f64>() < if *bad { loss_bad } else { loss_good }
            }
        }
    }
}

/// The scenario's `[links]`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Links {
    #[serde(default)]
    pub observations: Loss,
    #[serde(default)]
    pub commands: Loss,
    /// Ticks between the tick a command is sent for and the tick it takes effect.
    #[serde(default)]
    pub delay_ticks: u32,
}

impl Links {
    /// The longest delay a scenario may ask for.
    pub const MAX_DELAY_TICKS: u32 = 1000;

    /// Whether the links change anything (else the world takes the commands as they are).
    pub fn active(&self) -> bool {
        self.observations != Loss::None || self.commands != Loss::None || self.delay_ticks > 0
    }
}

/// A command on its way, or what stands in its place.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
enum Slot {
    Command(Vector2<f64>),
    /// Lost on the link (or never sent, its observation lost): the robot holds.
    Lost,
    /// Not sent by a live agent in time, or no live agent: the robot stops.
    Missing,
}

/// One robot's link: the channels' states, this tick's fates, the commands in flight and
/// the counts of what was lost.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub(crate) struct RobotLink {
    observation_bad: bool,
    command_bad: bool,
    pub(crate) observation_lost: bool,
    command_lost: bool,
    in_flight: VecDeque<Slot>,
    /// The command in effect, which a lost or delayed one leaves in place.
    holding: Option<Vector2<f64>>,
    pub(crate) observations_lost: u64,
    pub(crate) commands_lost: u64,
}

impl RobotLink {
    /// Draws this tick's fates of the robot's observation and command (in that order).
    pub(crate) fn draw(&mut self, links: &Links, rng: &mut ChaCha8Rng) {
        self.observation_lost = links.observations.lost(&mut self.observation_bad, rng);
        self.command_lost = links.commands.lost(&mut self.command_bad, rng);
    }

    /// Forgets the commands of an agent that is gone (a new one starts from rest).
    pub(crate) fn reset(&mut self) {
        self.in_flight.clear();
        self.holding = None;
    }

    /// The command that takes effect this tick for a robot whose agent is `alive` and sent
    /// `command` (none: it sent nothing in time), counting what was lost.
    pub(crate) fn deliver(
        &mut self,
        links: &Links,
        alive: bool,
        command: Option<Vector2<f64>>,
    ) -> Option<Vector2<f64>> {
        let slot = if !alive {
            Slot::Missing
        } else if self.observation_lost {
            self.observations_lost += 1;
            Slot::Lost
        } else {
            match command {
                Some(_) if self.command_lost => {
                    self.commands_lost += 1;
                    Slot::Lost
                }
                Some(v) => Slot::Command(v),
                None => Slot::Missing,
            }
        };
        self.in_flight.push_back(slot);
        let due = if self.in_flight.len() > links.delay_ticks as usize {
            self.in_flight.pop_front()
        } else {
            None
        };
        match due {
            Some(Slot::Command(v)) => {
                self.holding = Some(v);
                Some(v)
            }
            Some(Slot::Lost) | None => self.holding,
            Some(Slot::Missing) => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn rng() -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(7)
    }

    #[test]
    fn losses_come_at_the_models_mean_rate_and_gilbert_elliott_in_bursts() {
        let n = 200_000;
        let mut r = rng();
        let bernoulli = Loss::Bernoulli { loss: 0.2 };
        let mut bad = false;
        let lost: Vec<bool> = (0..n).map(|_| bernoulli.lost(&mut bad, &mut r)).collect();
        let rate = lost.iter().filter(|l| **l).count() as f64 / n as f64;
        // Standard error of a rate of 0.2 over 200 000: 0.0009.
        assert!((rate - 0.2).abs() < 0.005, "{rate}");
        let ge = Loss::GilbertElliott {
            p_good_to_bad: 0.02,
            p_bad_to_good: 0.2,
            loss_good: 0.0,
            loss_bad: 1.0,
        };
        assert!((ge.mean_loss() - 0.02 / 0.22).abs() < 1e-12);
        let mut bad = false;
        let lost: Vec<bool> = (0..n).map(|_| ge.lost(&mut bad, &mut r)).collect();
        let losses = lost.iter().filter(|l| **l).count() as f64;
        assert!((losses / n as f64 - ge.mean_loss()).abs() < 0.01);
        // Bursts: the bad state lasts 1 / 0.2 = 5 messages on average, and loses all.
        let bursts = lost.windows(2).filter(|w| w[1] && !w[0]).count() as f64;
        let mean_burst = losses / bursts;
        assert!((mean_burst - 5.0).abs() < 0.5, "mean burst {mean_burst}");
        // No model: nothing lost, nothing drawn.
        let before = r.clone();
        assert!(!Loss::None.lost(&mut bad, &mut r));
        assert_eq!(r, before);
    }

    #[test]
    fn a_lost_command_holds_the_last_one_a_missing_one_stops_and_a_delay_shifts_them() {
        let v = |x: f64| Vector2::new(x, 0.0);
        let links = Links::default();
        let mut l = RobotLink::default();
        assert_eq!(l.deliver(&links, true, Some(v(1.0))), Some(v(1.0)));
        l.command_lost = true;
        assert_eq!(l.deliver(&links, true, Some(v(2.0))), Some(v(1.0)));
        l.command_lost = false;
        l.observation_lost = true;
        assert_eq!(l.deliver(&links, true, None), Some(v(1.0)));
        l.observation_lost = false;
        assert_eq!(
            l.deliver(&links, true, None),
            None,
            "a missed deadline stops it"
        );
        assert_eq!((l.observations_lost, l.commands_lost), (1, 1));
        // Two ticks of delay: nothing in effect yet, then each command two ticks late.
        let delayed = Links {
            delay_ticks: 2,
            ..Links::default()
        };
        let mut l = RobotLink::default();
        let applied: Vec<_> = [1.0, 2.0, 3.0, 4.0]
            .iter()
            .map(|x| l.deliver(&delayed, true, Some(v(*x))))
            .collect();
        assert_eq!(applied, [None, None, Some(v(1.0)), Some(v(2.0))]);
    }
}
