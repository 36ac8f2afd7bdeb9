//! One agent's decision state and its per-tick step: efficiency and bias from what the
//! robot sensed, waypoints from its own seeded RNG, and the policy's move over the tick
//! (`crate::policy`: NOD's opinion integrated with the measured position as x, or a
//! baseline's commitment changed by its rule), first over the ticks whose observation
//! never came, their last inputs held. It knows only its own robot's observation: no
//! other agent, no clock, no I/O (the shell saves this state and sends the command). What
//! comes from the bus is checked before it touches the state: a grant or an observation
//! outside the model's domain (NaN, an infinity, an empty range) is refused
//! (`Implausible`) and leaves the agent as it was.

use nalgebra::Vector2;
use nodswarm_protocol::{JoinGrant, Observation, PatchId, Policy, Telemetry};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::common::Common;
use crate::model;
use crate::policy::{Inputs, PolicyState};

/// The RNG stream of agent `id` in a run with `seed`: independent of every other agent's
/// stream and of the world's, and the same on every platform.
pub fn agent_rng(seed: u64, id: u32) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Stream 0 is the world's; agent streams start at 1.
    rng.set_stream(u64::from(id) + 1);
    rng
}

/// What the agent decided for one tick.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    pub velocity: Vector2<f64>,
    pub telemetry: Telemetry,
}

/// The decision state of one agent: what every policy keeps (`Common`) and what its
/// policy keeps of its own (`PolicyState`). It serializes whole (RNG included): an agent
/// with a state folder saves it after every step and resumes from it after a restart.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AgentCore {
    pub(crate) common: Common,
    policy: PolicyState,
}

/// Plausibility bounds on what the bus brings, far beyond any scenario (arenas are at
/// most 1 km, ticks at most 1 s, at most 1000 sub-steps): past them the model's
/// arithmetic is not meaningful. Model parameters need only be finite (and most of them
/// positive): the scenario's own ranges are the world's to check.
const MAX_POSITION_M: f64 = 1e4;
const MAX_DT_S: f64 = 60.0;
const MAX_PARAMETER: f64 = f64::MAX;
const MAX_SUBSTEPS: u32 = 1000;

/// The longest gap between two observations whose simulated time the opinion is carried
/// over, in seconds: a longer one counts as this long. Over a gap the agent holds its
/// inputs, so z follows one autonomous one-dimensional flow toward one equilibrium, which
/// it has reached long before (the opinion's own time scale is 1 / d, 1 s in every
/// shipped scenario); the bound keeps the work of one observation bounded (at most
/// `MAX_GAP_S / dt_s` ticks of `substeps` RK4 steps). The longest tick accepted is as long.
pub const MAX_GAP_S: f64 = MAX_DT_S;

/// A value from the bus the decision core refuses, with the field it came in.
#[derive(Debug, Clone, PartialEq)]
pub struct Implausible {
    pub field: &'static str,
    pub value: f64,
}

impl std::fmt::Display for Implausible {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "implausible {} = {}", self.field, self.value)
    }
}

impl std::error::Error for Implausible {}

/// `value` if it lies in `[min, max]` (NaN never does).
fn within(field: &'static str, value: f64, min: f64, max: f64) -> Result<(), Implausible> {
    if value >= min && value <= max {
        Ok(())
    } else {
        Err(Implausible { field, value })
    }
}

/// Strictly positive and at most `max`.
fn positive(field: &'static str, value: f64, max: f64) -> Result<(), Implausible> {
    within(field, value, f64::MIN_POSITIVE, max)
}

fn position(field: &'static str, p: Vector2<f64>) -> Result<(), Implausible> {
    within(field, p.x, -MAX_POSITION_M, MAX_POSITION_M)?;
    within(field, p.y, -MAX_POSITION_M, MAX_POSITION_M)
}

/// Whether a grant can drive the model: every value finite, the gains and widths
/// positive, the patch a non-empty range (a waypoint is drawn from it).
pub fn check_grant(grant: &JoinGrant) -> Result<(), Implausible> {
    positive("dt_s", grant.dt_s, MAX_DT_S)?;
    position("position", grant.position)?;
    let g = &grant.patches;
    within("patches.inner_x_m", g.inner_x_m, 0.0, MAX_POSITION_M)?;
    within(
        "patches.outer_x_m",
        g.outer_x_m,
        g.inner_x_m.max(0.0) + f64::EPSILON,
        MAX_POSITION_M,
    )?;
    positive("patches.half_height_m", g.half_height_m, MAX_POSITION_M)?;
    let m = &grant.model;
    for (field, value) in [
        ("model.d", m.d),
        ("model.u", m.u),
        ("model.k", m.k),
        ("model.sigma", m.sigma),
        ("model.kx", m.kx),
        ("model.ky", m.ky),
        ("model.kz", m.kz),
        ("model.q0", m.q0),
        ("model.eps", m.eps),
        ("model.arrive_radius_m", m.arrive_radius_m),
        ("model.stall_s", m.stall_s),
        ("model.response_theta", m.response_theta),
    ] {
        positive(field, value, MAX_PARAMETER)?;
    }
    for (field, value) in [
        ("model.response_rate_per_s", m.response_rate_per_s),
        ("model.random_rate_per_s", m.random_rate_per_s),
    ] {
        within(field, value, 0.0, MAX_PARAMETER)?;
    }
    within("model.q_min", m.q_min, -MAX_PARAMETER, MAX_PARAMETER)?;
    within("model.z0_abs", m.z0_abs, 0.0, MAX_PARAMETER)?;
    if m.substeps == 0 || m.substeps > MAX_SUBSTEPS {
        return Err(Implausible {
            field: "model.substeps",
            value: f64::from(m.substeps),
        });
    }
    Ok(())
}

/// Whether an observation can be stepped on: time, step and position finite and in
/// range, a signalled attention positive.
pub fn check_observation(obs: &Observation) -> Result<(), Implausible> {
    within("t_s", obs.t_s, 0.0, f64::MAX)?;
    positive("dt_s", obs.dt_s, MAX_DT_S)?;
    position("position", obs.position)?;
    if let Some(u) = obs.u_signal {
        positive("u_signal", u, MAX_PARAMETER)?;
    }
    Ok(())
}

impl AgentCore {
    /// A fresh agent at the pose the world granted, with sign(z(0)) = sign(x(0)); a grant
    /// the model cannot run on is refused. A baseline robot starting at x = 0 exactly has
    /// no side: it commits to a patch by a fair coin from its own stream.
    pub fn new(grant: &JoinGrant) -> Result<Self, Implausible> {
        check_grant(grant)?;
        let p = &grant.model;
        let mut rng = agent_rng(grant.seed, grant.agent);
        let x0 = grant.position.x;
        let side = if x0 > 0.0 {
            1.0
        } else if x0 < 0.0 {
            -1.0
        } else {
            0.0
        };
        let (policy, z) = PolicyState::start(p.policy, side, &mut rng, p.z0_abs);
        let mut common = Common::new(grant, rng, z);
        common.draw_waypoint();
        Ok(Self { common, policy })
    }

    pub fn z(&self) -> f64 {
        self.common.z
    }

    pub fn policy(&self) -> Policy {
        self.common.params.policy
    }

    /// Whether this saved state can drive the robot of `grant`: the same robot in the same
    /// run.
    pub fn fits(&self, grant: &JoinGrant) -> bool {
        let c = &self.common;
        c.id == grant.agent && c.run_id == grant.run_id && c.seed == grant.seed
    }

    /// Continues this state under a new session: the world counts pickups from zero for
    /// each session, so the pickups seen so far start over too. The opinion's clock starts
    /// again at the grant's tick, from the grant's position: the time the robot had no
    /// agent (the world stopped it; this state was not deciding) is not integrated, and
    /// the opinion continues from where it stood (docs/model.md).
    pub fn rebind(&mut self, grant: &JoinGrant) {
        let c = &mut self.common;
        c.picked_seen = 0;
        c.waypoint_best_t_s = grant.tick as f64 * grant.dt_s;
        c.z_tick = grant.tick;
        c.held_x_m = grant.position.x;
    }

    /// Commits the robot to `patch` from the tick at `t_s` on, as a baseline's rule
    /// switches it (z takes the patch's sign, a new waypoint is drawn in it; nothing
    /// happens if already committed to it): the patch choice of a learned policy, which
    /// the committed motion then carries out. Under `Policy::Fixed` nothing else ever
    /// switches the robot. NOD's opinion is its dynamics' alone: refused, with the policy.
    pub fn commit_to(&mut self, patch: PatchId, t_s: f64) -> Result<(), Policy> {
        if self.policy.commit_to(&mut self.common, patch.sign(), t_s) {
            Ok(())
        } else {
            Err(self.policy())
        }
    }

    /// The current waypoint in metres, (x_bar, y_bar): x_bar is the policy's
    /// (`Rule::waypoint_x`), y_bar the draw's.
    pub fn waypoint(&self) -> Vector2<f64> {
        let x = self.policy.rule().waypoint_x(&self.common);
        Vector2::new(x, self.common.y_bar_m)
    }

    /// Updates the agent from the observation of one tick and returns its command for
    /// that tick. The opinion is first carried over the ticks it did not observe since
    /// the one it stands at (`catch_up`), then advanced over this tick with x held at the
    /// measured x. An observation outside the model's domain, or one that would drive the
    /// opinion to a non-finite value, is refused and leaves the agent exactly as it was.
    pub fn step(&mut self, obs: &Observation) -> Result<Decision, Implausible> {
        check_observation(obs)?;
        let before = self.clone();
        let decision = self.advance(obs);
        if !self.common.z.is_finite() {
            let value = self.common.z;
            *self = before;
            return Err(Implausible { field: "z", value });
        }
        Ok(decision)
    }

    /// The tick of `obs`: the missed ticks carried over, what the robot sensed taken in,
    /// the waypoint kept or redrawn, then the policy's command and its move over the tick,
    /// which takes effect at the next tick (NOD's integrated opinion, a baseline's switch).
    fn advance(&mut self, obs: &Observation) -> Decision {
        self.catch_up(obs);
        let c = &mut self.common;
        // After this step z stands at the start of the next tick, and holds this x.
        c.z_tick = obs.tick + 1;
        c.held_x_m = obs.position.x;
        let (q, b) = c.sense(obs);
        let tracked = self.waypoint();
        // Unless a new waypoint was drawn, the waypoint is the one just computed.
        let waypoint = if self.common.track_waypoint(obs, tracked) {
            self.waypoint()
        } else {
            tracked
        };
        let rule = self.policy.rule_mut();
        let inputs = Inputs {
            x_m: obs.position.x,
            q,
            b,
        };
        let velocity = rule.velocity(&self.common, inputs, obs.position, waypoint);
        let telemetry = self.common.telemetry(obs, q, b, waypoint);
        rule.pass_tick(&mut self.common, inputs, obs.t_s, obs.dt_s);
        Decision {
            velocity,
            telemetry,
        }
    }

    /// Carries the agent from the tick its opinion stands at to the tick of `obs`, over
    /// the ticks in between, whose observations never came (lost on the link, or skipped
    /// by an agent slower than a realtime world): a zero-order hold of its last inputs,
    /// the measured x, q (so b), s and u, as they were after its last step. The policy
    /// moves over each of those ticks as over an observed one (`Rule::pass_tick`: NOD
    /// integrates z, a baseline evaluates its rule, one draw per tick for the Poisson
    /// rules), so that a robot that misses observations decides at the pace of simulated
    /// time. Nothing happens for the tick after the last one stepped, for that tick again
    /// (a resend, a world resumed from it) or an earlier one (a world gone back in time):
    /// never zero or negative time. At most `MAX_GAP_S` of a longer gap is carried over.
    fn catch_up(&mut self, obs: &Observation) {
        let c = &mut self.common;
        let missed = obs.tick.saturating_sub(c.z_tick);
        if missed == 0 {
            return;
        }
        // dt_s is at most MAX_DT_S = MAX_GAP_S (checked), so at least one tick.
        let most = ((MAX_GAP_S / obs.dt_s).floor() as u64).max(1);
        let ticks = missed.min(most);
        let q = c.efficiency();
        let held = Inputs {
            x_m: c.held_x_m,
            q,
            b: model::bias(q, c.s, c.params.q_min),
        };
        let rule = self.policy.rule_mut();
        for tick in obs.tick - ticks..obs.tick {
            rule.pass_tick(&mut self.common, held, tick as f64 * obs.dt_s, obs.dt_s);
        }
    }
}

#[cfg(test)]
pub(crate) mod testing {
    //! What the tests of every policy build on: a grant, a closed loop of one agent with an
    //! unobstructed robot, and ways to read its switches.

    use nalgebra::Vector2;
    use nodswarm_protocol::{
        JoinGrant, ModelParams, Observation, PatchGeometry, Policy, Telemetry,
    };
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::AgentCore;

    pub(crate) fn grant(x0: f64) -> JoinGrant {
        JoinGrant {
            agent: 0,
            session: 1,
            run_id: 9,
            seed: 42,
            dt_s: 0.05,
            tick: 0,
            position: Vector2::new(x0, 0.0),
            patches: PatchGeometry {
                inner_x_m: 0.5,
                outer_x_m: 1.0,
                half_height_m: 0.5,
            },
            model: ModelParams {
                d: 1.0,
                u: 1.3,
                k: 10.0,
                sigma: 0.1,
                kx: 0.11,
                ky: 0.15,
                kz: 2.0,
                q0: 1.0,
                eps: 0.01,
                q_min: 1.5,
                z0_abs: 1.0,
                arrive_radius_m: 0.05,
                substeps: 4,
                stall_s: 10.0,
                policy: Policy::Nod,
                response_theta: 0.1,
                response_rate_per_s: 0.2,
                random_rate_per_s: 0.01,
            },
            telemetry_every: 1,
        }
    }

    /// `g` in a world whose lengths are all `c` times as large: the start, the patches (so
    /// l) and the arrival radius. Times, rates and the dimensionless values stay.
    pub(crate) fn scaled(mut g: JoinGrant, c: f64) -> JoinGrant {
        g.position *= c;
        g.patches.inner_x_m *= c;
        g.patches.outer_x_m *= c;
        g.patches.half_height_m *= c;
        g.model.arrive_radius_m *= c;
        g
    }

    /// Closed loop of one agent with an unobstructed single-integrator robot and no trash:
    /// the agent only ever sees its measured position, as on the bus.
    pub(crate) fn closed_loop(
        dt_s: f64,
        duration_s: f64,
        speed_max_mps: f64,
    ) -> Vec<(f64, f64, f64)> {
        closed_loop_of(&grant(0.75), dt_s, duration_s, speed_max_mps)
    }

    /// The closed loop of `closed_loop` for the agent of grant `g`: (t, z, x) per tick.
    pub(crate) fn closed_loop_of(
        g: &JoinGrant,
        dt_s: f64,
        duration_s: f64,
        speed_max_mps: f64,
    ) -> Vec<(f64, f64, f64)> {
        let (rows, _) = lossy_loop_of(g, dt_s, duration_s, speed_max_mps, |_| true);
        rows.into_iter().map(|(_, t, z, x)| (t, z, x)).collect()
    }

    /// The closed loop of `closed_loop_of` over a link that delivers the observation of
    /// tick k only if `delivered(k)`; the robot moves on its last command over the others,
    /// as the world's links hold it. (tick, t, z, x) per delivered tick, and the agent.
    pub(crate) fn lossy_loop_of(
        g: &JoinGrant,
        dt_s: f64,
        duration_s: f64,
        speed_max_mps: f64,
        mut delivered: impl FnMut(u64) -> bool,
    ) -> (Vec<(u64, f64, f64, f64)>, AgentCore) {
        let mut agent = AgentCore::new(g).expect("plausible grant");
        let mut p = g.position;
        let ticks = (duration_s / dt_s).round() as u64;
        let mut out = Vec::new();
        let mut v = Vector2::zeros();
        for tick in 0..ticks {
            let obs = Observation {
                agent: 0,
                holder: 1,
                tick,
                t_s: tick as f64 * dt_s,
                dt_s,
                position: p,
                picked: 0,
                picked_total: 0,
                patch: g.patches.patch_at(p),
                u_signal: None,
                finished: false,
            };
            if delivered(tick) {
                let d = agent.step(&obs).expect("plausible observation");
                out.push((tick, obs.t_s, d.telemetry.z, p.x));
                v = if d.velocity.norm() > speed_max_mps {
                    d.velocity * (speed_max_mps / d.velocity.norm())
                } else {
                    d.velocity
                };
            }
            p += v * dt_s;
        }
        (out, agent)
    }

    /// Bernoulli loss of `loss` from a stream of its own (not the agent's).
    pub(crate) fn bernoulli(loss: f64, seed: u64) -> impl FnMut(u64) -> bool {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_1055);
        move |_| rng.random::<f64>() >= loss
    }

    /// The first time z changes sign.
    pub(crate) fn first_switch_s(traj: &[(f64, f64, f64)]) -> Option<f64> {
        traj.windows(2)
            .find(|w| w[0].1 * w[1].1 < 0.0)
            .map(|w| w[1].0)
    }

    /// `g` under `policy`.
    pub(crate) fn under(mut g: JoinGrant, policy: Policy) -> JoinGrant {
        g.model.policy = policy;
        g
    }

    /// The grant of `a_robot_that_cannot_move_never_switches`: q = 1.000001 whatever the
    /// robot does (q0 and eps huge, no trash), below q_min = 1.5 unless told otherwise.
    pub(crate) fn constant_q(policy: Policy, q_min: f64) -> JoinGrant {
        let mut g = under(grant(0.75), policy);
        g.model.q_min = q_min;
        g.model.q0 = 1.000001e9;
        g.model.eps = 1.0e9;
        g
    }

    /// The ticks at which z changed sign in a closed loop.
    pub(crate) fn switch_ticks(traj: &[(f64, f64, f64)]) -> Vec<usize> {
        traj.windows(2)
            .enumerate()
            .filter(|(_, w)| w[0].1 * w[1].1 < 0.0)
            .map(|(i, _)| i + 1)
            .collect()
    }

    /// The lossless closed loop's observations and the agent's telemetry, tick by tick.
    pub(crate) fn observed_loop(g: &JoinGrant, duration_s: f64) -> Vec<(Observation, Telemetry)> {
        let mut agent = AgentCore::new(g).expect("plausible grant");
        let mut p = g.position;
        let mut out = Vec::new();
        for tick in 0..(duration_s / 0.05).round() as u64 {
            let obs = Observation {
                patch: g.patches.patch_at(p),
                ..observation(tick, p)
            };
            let d = agent.step(&obs).expect("plausible");
            let v = d.velocity;
            p += if v.norm() > 0.2 {
                v * (0.2 / v.norm())
            } else {
                v
            } * 0.05;
            out.push((obs, d.telemetry));
        }
        out
    }

    pub(crate) fn observation(tick: u64, position: Vector2<f64>) -> Observation {
        Observation {
            agent: 0,
            holder: 1,
            tick,
            t_s: tick as f64 * 0.05,
            dt_s: 0.05,
            position,
            picked: 0,
            picked_total: 0,
            patch: None,
            u_signal: None,
            finished: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::Rng;

    use super::testing::*;
    use super::*;

    #[test]
    fn the_initial_opinion_has_the_sign_of_the_initial_position() {
        assert!(AgentCore::new(&grant(0.7)).expect("plausible grant").z() > 0.0);
        assert!(AgentCore::new(&grant(-0.7)).expect("plausible grant").z() < 0.0);
        assert_eq!(
            AgentCore::new(&grant(0.0)).expect("plausible grant").z(),
            0.0
        );
    }

    #[test]
    fn agent_streams_differ_by_id_and_repeat_by_seed() {
        let draw = |seed, id| agent_rng(seed, id).random::<u64>();
        assert_eq!(draw(1, 3), draw(1, 3));
        assert_ne!(draw(1, 3), draw(1, 4));
        assert_ne!(draw(1, 3), draw(2, 3));
    }

    #[test]
    fn an_implausible_observation_is_refused_and_changes_nothing() {
        let g = grant(0.75);
        let mut agent = AgentCore::new(&g).expect("plausible grant");
        let mut twin = agent.clone();
        let real = observation(0, g.position);
        let forged = [
            observation(0, Vector2::new(f64::NAN, 0.0)),
            observation(0, Vector2::new(0.75, f64::INFINITY)),
            observation(0, Vector2::new(1e300, 0.0)),
            Observation {
                dt_s: f64::NAN,
                ..real.clone()
            },
            Observation {
                dt_s: 0.0,
                ..real.clone()
            },
            Observation {
                t_s: f64::NAN,
                ..real.clone()
            },
            Observation {
                u_signal: Some(f64::NAN),
                ..real.clone()
            },
            Observation {
                u_signal: Some(-1.0),
                ..real.clone()
            },
        ];
        for obs in &forged {
            let refused = agent
                .step(obs)
                .expect_err("an implausible observation was stepped on");
            assert!(!refused.field.is_empty());
            assert_eq!(agent, twin, "{refused} changed the agent");
        }
        // The real observation then gives what it gives an agent that never saw the forgeries.
        assert_eq!(
            agent.step(&real).expect("plausible"),
            twin.step(&real).expect("plausible")
        );
        assert!(agent.z().is_finite());
    }

    #[test]
    fn a_grant_with_an_empty_or_nan_patch_or_a_nan_parameter_is_refused() {
        let bad = |edit: fn(&mut JoinGrant)| {
            let mut g = grant(0.75);
            edit(&mut g);
            AgentCore::new(&g).expect_err("an implausible grant was accepted")
        };
        assert_eq!(
            bad(|g| g.patches.outer_x_m = g.patches.inner_x_m).field,
            "patches.outer_x_m"
        );
        assert_eq!(
            bad(|g| g.patches.inner_x_m = f64::NAN).field,
            "patches.inner_x_m"
        );
        assert_eq!(
            bad(|g| g.patches.half_height_m = 0.0).field,
            "patches.half_height_m"
        );
        assert_eq!(
            bad(|g| g.patches.half_height_m = f64::NAN).field,
            "patches.half_height_m"
        );
        assert_eq!(bad(|g| g.model.sigma = f64::NAN).field, "model.sigma");
        assert_eq!(bad(|g| g.model.substeps = 0).field, "model.substeps");
        assert_eq!(bad(|g| g.dt_s = f64::INFINITY).field, "dt_s");
        assert_eq!(bad(|g| g.position.x = f64::NAN).field, "position");
        // The scenarios' own grants pass.
        assert!(AgentCore::new(&grant(-0.7)).is_ok());
    }
}
