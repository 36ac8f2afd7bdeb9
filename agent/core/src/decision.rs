//! One agent's decision state and its per-tick step: efficiency and bias from what the
//! robot sensed, waypoints from its own seeded RNG, the opinion integrated over the tick
//! with the measured position as x (and first over the ticks whose observation never
//! came, its last inputs held), and the velocity command of the coupled model; or,
//! under a baseline policy (`Policy`), the patch the robot is committed to, changed by that
//! policy's rule, and the waypoint navigation NOD does once committed. It
//! knows only its own robot's observation: no other agent, no clock, no I/O (the shell
//! saves this state and sends the command). What comes from the bus is checked before it
//! touches the state: a grant or an observation outside the model's domain (NaN, an
//! infinity, an empty range) is refused (`Implausible`) and leaves the agent as it was.

use nalgebra::Vector2;
use nodswarm_protocol::{
    JoinGrant, ModelParams, Observation, PatchGeometry, PatchId, Policy, Telemetry,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::model::{self, Coupled};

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

/// The decision state of one agent. It serializes whole (RNG included): an agent with a
/// state folder saves it after every step and resumes from it after a restart.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AgentCore {
    id: u32,
    run_id: u64,
    seed: u64,
    params: ModelParams,
    patches: PatchGeometry,
    rng: ChaCha8Rng,
    /// The opinion. Under a baseline policy it is `commitment * z0_abs`: no dynamics, only
    /// the sign the rule sets (so the telemetry, the tables and the monitor read every
    /// policy the same way).
    z: f64,
    /// Under a baseline policy, the patch the robot works in or heads for: +1 for patch 1,
    /// -1 for patch 2. Unused by NOD, whose commitment is the sign of z.
    commitment: f64,
    u: f64,
    /// +1 after entering patch 1, -1 after entering patch 2, 0 before any patch.
    s: f64,
    /// The patch entered last; q and s reset when the robot enters the other one.
    last_patch: Option<PatchId>,
    collected_in_patch: u64,
    distance_in_patch_m: f64,
    /// Position and patch at the previous observation, for the distance travelled.
    previous: Option<(Vector2<f64>, Option<PatchId>)>,
    picked_seen: u64,
    /// The waypoint draw (rho = |r_x|, r_y).
    rho_m: f64,
    y_bar_m: f64,
    /// Progress toward the current waypoint: the closest distance so far and when it last
    /// improved by at least `PROGRESS` l.
    waypoint_best_m: f64,
    waypoint_best_t_s: f64,
    opinion_switches: u64,
    /// The tick at whose start the opinion stands: one past the tick stepped last (the
    /// grant's tick before the first step, and after a re-join). An observation of a later
    /// tick first carries the opinion, and a baseline's draws, over the ticks in between,
    /// whose observations never came: simulated time, not a count of messages.
    z_tick: u64,
    /// The x the opinion holds over those ticks, in metres: the last measured one (the
    /// grant's position before the first observation).
    held_x_m: f64,
}

/// What counts as progress toward a waypoint, in units of l (1 cm at l = 1 m).
const PROGRESS: f64 = 0.01;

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
        let (z, commitment) = match p.policy {
            Policy::Nod => (side * p.z0_abs, side),
            _ => {
                let c = if side != 0.0 {
                    side
                } else if rng.random::<bool>() {
                    1.0
                } else {
                    -1.0
                };
                (c * p.z0_abs, c)
            }
        };
        let mut core = Self {
            id: grant.agent,
            run_id: grant.run_id,
            seed: grant.seed,
            params: *p,
            patches: grant.patches,
            rng,
            z,
            commitment,
            u: p.u,
            s: 0.0,
            last_patch: None,
            collected_in_patch: 0,
            distance_in_patch_m: 0.0,
            previous: None,
            picked_seen: 0,
            rho_m: 0.0,
            y_bar_m: 0.0,
            waypoint_best_m: f64::INFINITY,
            waypoint_best_t_s: grant.tick as f64 * grant.dt_s,
            opinion_switches: 0,
            z_tick: grant.tick,
            held_x_m: grant.position.x,
        };
        core.draw_waypoint();
        Ok(core)
    }

    pub fn z(&self) -> f64 {
        self.z
    }

    pub fn policy(&self) -> Policy {
        self.params.policy
    }

    /// Whether this saved state can drive the robot of `grant`: the same robot in the same
    /// run.
    pub fn fits(&self, grant: &JoinGrant) -> bool {
        self.id == grant.agent && self.run_id == grant.run_id && self.seed == grant.seed
    }

    /// Continues this state under a new session: the world counts pickups from zero for
    /// each session, so the pickups seen so far start over too. The opinion's clock starts
    /// again at the grant's tick, from the grant's position: the time the robot had no
    /// agent (the world stopped it; this state was not deciding) is not integrated, and
    /// the opinion continues from where it stood (docs/model.md).
    pub fn rebind(&mut self, grant: &JoinGrant) {
        self.picked_seen = 0;
        self.waypoint_best_t_s = grant.tick as f64 * grant.dt_s;
        self.z_tick = grant.tick;
        self.held_x_m = grant.position.x;
    }

    fn draw_waypoint(&mut self) {
        self.waypoint_best_m = f64::INFINITY;
        let g = &self.patches;
        self.rho_m = self.rng.random_range(g.inner_x_m..=g.outer_x_m);
        self.y_bar_m = self.rng.random_range(-g.half_height_m..=g.half_height_m);
    }

    /// l, the distance from x = 0 to a patch's outer edge: the model's unit of length.
    /// The agent keeps positions in metres and converts at the model's boundary: a
    /// position x in metres enters f and h as x / l, and what the model gives in units of
    /// l (the waypoint, dx/dt) leaves it multiplied by l.
    fn l(&self) -> f64 {
        self.patches.outer_x_m
    }

    /// q, with the distance travelled in the patch in units of l.
    fn efficiency(&self) -> f64 {
        model::efficiency(
            self.collected_in_patch,
            self.distance_in_patch_m / self.l(),
            self.params.q0,
            self.params.eps,
        )
    }

    /// The current waypoint (x_bar(z), y_bar) in metres: l times the model's
    /// (rho / l) tanh(k z), that is rho tanh(k z), which lies between x = 0 and the draw
    /// rho in the patch that z favours. A baseline robot heads for the draw itself in the
    /// patch it is committed to, (commitment rho, y_bar): where NOD's waypoint lies once
    /// committed (tanh(k z) = +-1).
    pub fn waypoint(&self) -> Vector2<f64> {
        let x = match self.params.policy {
            Policy::Nod => {
                let l = self.l();
                l * model::waypoint_x(self.z, self.rho_m / l, self.params.k)
            }
            _ => self.commitment * self.rho_m,
        };
        Vector2::new(x, self.y_bar_m)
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
        if !self.z.is_finite() {
            let value = self.z;
            *self = before;
            return Err(Implausible { field: "z", value });
        }
        Ok(decision)
    }

    fn advance(&mut self, obs: &Observation) -> Decision {
        self.catch_up(obs);
        // After this step z stands at the start of the next tick, and holds this x.
        self.z_tick = obs.tick + 1;
        self.held_x_m = obs.position.x;
        let p = self.params;
        if let Some(u) = obs.u_signal {
            self.u = u;
        }
        let picked = obs.picked_total.saturating_sub(self.picked_seen);
        self.picked_seen = self.picked_seen.max(obs.picked_total);
        let position = obs.position;

        if let Some(patch) = obs.patch {
            if self.last_patch != Some(patch) {
                // Entering a patch after a switch (or for the first time): a new task.
                self.last_patch = Some(patch);
                self.s = patch.sign();
                self.collected_in_patch = 0;
                self.distance_in_patch_m = 0.0;
            } else if let Some((prev, Some(prev_patch))) = self.previous {
                if prev_patch == patch {
                    self.distance_in_patch_m += (position - prev).norm();
                }
            }
            self.collected_in_patch += picked;
        }
        self.previous = Some((position, obs.patch));

        let q = self.efficiency();
        let b = model::bias(q, self.s, p.q_min);

        let l = self.l();
        let to_waypoint = (position - self.waypoint()).norm();
        if to_waypoint < self.waypoint_best_m - PROGRESS * l {
            self.waypoint_best_m = to_waypoint;
            self.waypoint_best_t_s = obs.t_s;
        }
        // Arrived, or no progress for stall_s (the way is blocked): a new waypoint.
        if to_waypoint < p.arrive_radius_m || obs.t_s - self.waypoint_best_t_s > p.stall_s {
            self.draw_waypoint();
            self.waypoint_best_t_s = obs.t_s;
        }
        let waypoint = self.waypoint();
        if self.params.policy != Policy::Nod {
            return self.advance_baseline(obs, q, b, waypoint);
        }
        let dynamics = self.dynamics(b);
        // The model runs in units of l: x enters as x / l, dx/dt leaves times l. y is not
        // coupled to z, and K_y (y_bar - y) is the same in any unit.
        let x = position.x / l;
        let velocity = Vector2::new(
            l * dynamics.h(self.z, x),
            p.ky * (self.y_bar_m - position.y),
        );
        let telemetry = self.telemetry(obs, q, b, waypoint);

        let z_next = dynamics.integrate_z(self.z, x, obs.dt_s, p.substeps);
        if z_next * self.z < 0.0 {
            self.opinion_switches += 1;
        }
        self.z = z_next;
        Decision {
            velocity,
            telemetry,
        }
    }

    /// The coupled model at this instant, with bias `b`.
    fn dynamics(&self, b: f64) -> Coupled {
        let p = self.params;
        Coupled {
            d: p.d,
            u: self.u,
            b,
            kz: p.kz,
            kx: p.kx,
            k: p.k,
            sigma: p.sigma,
            rho_over_l: self.rho_m / self.l(),
        }
    }

    /// Carries the agent from the tick its opinion stands at to the tick of `obs`, over
    /// the ticks in between, whose observations never came (lost on the link, or skipped
    /// by an agent slower than a realtime world): a zero-order hold of its last inputs,
    /// the measured x, q (so b), s and u, as they were after its last step. NOD integrates
    /// z over each of those ticks as over an observed one (`substeps` RK4 steps of
    /// dt / `substeps`), counting a change of sign as a switch; a baseline evaluates its
    /// rule at each (one draw per tick for the Poisson rules), so that a robot that misses
    /// observations decides at the pace of simulated time. Nothing happens for the tick
    /// after the last one stepped, for that tick again (a resend, a world resumed from it)
    /// or an earlier one (a world gone back in time): never zero or negative time. At most
    /// `MAX_GAP_S` of a longer gap is carried over.
    fn catch_up(&mut self, obs: &Observation) {
        let missed = obs.tick.saturating_sub(self.z_tick);
        if missed == 0 {
            return;
        }
        // dt_s is at most MAX_DT_S = MAX_GAP_S (checked), so at least one tick.
        let most = ((MAX_GAP_S / obs.dt_s).floor() as u64).max(1);
        let ticks = missed.min(most);
        let p = self.params;
        let q = self.efficiency();
        let b = model::bias(q, self.s, p.q_min);
        match p.policy {
            Policy::Nod => {
                let dynamics = self.dynamics(b);
                let x = self.held_x_m / self.l();
                for _ in 0..ticks {
                    let z_next = dynamics.integrate_z(self.z, x, obs.dt_s, p.substeps);
                    if z_next * self.z < 0.0 {
                        self.opinion_switches += 1;
                    }
                    self.z = z_next;
                }
            }
            _ => {
                for tick in obs.tick - ticks..obs.tick {
                    if self.switches(q, obs.dt_s) {
                        self.switch_patch(tick as f64 * obs.dt_s);
                    }
                }
            }
        }
    }

    /// What the agent reports for the tick of `obs`, before its opinion moves on.
    fn telemetry(&self, obs: &Observation, q: f64, b: f64, waypoint: Vector2<f64>) -> Telemetry {
        Telemetry {
            agent: self.id,
            tick: obs.tick,
            t_s: obs.t_s,
            z: self.z,
            b,
            u: self.u,
            q,
            s: self.s,
            target: PatchId::favoured_by(self.z),
            waypoint,
            position: obs.position,
            opinion_switches: self.opinion_switches,
        }
    }

    /// The tick of a baseline policy, from the efficiency q, the NOD bias b (reported for
    /// comparison, used by none of them) and the waypoint: the command is NOD's committed
    /// motion, (K_x (x_bar - x), K_y (y_bar - y)) with the waypoint in the committed patch
    /// (eta = 0: no pull toward the middle); then the policy's rule may change the patch,
    /// which takes effect at the next tick, as NOD's integrated opinion does.
    fn advance_baseline(
        &mut self,
        obs: &Observation,
        q: f64,
        b: f64,
        waypoint: Vector2<f64>,
    ) -> Decision {
        let p = self.params;
        let position = obs.position;
        let velocity = Vector2::new(
            p.kx * (waypoint.x - position.x),
            p.ky * (waypoint.y - position.y),
        );
        let telemetry = self.telemetry(obs, q, b, waypoint);
        if self.switches(q, obs.dt_s) {
            self.switch_patch(obs.t_s);
        }
        Decision {
            velocity,
            telemetry,
        }
    }

    /// A baseline robot's switch, decided in the tick at `t_s`: committed to the other
    /// patch from the next tick on.
    fn switch_patch(&mut self, t_s: f64) {
        self.commitment = -self.commitment;
        self.z = self.commitment * self.params.z0_abs;
        self.opinion_switches += 1;
        // The new patch's waypoint, drawn now so that the robot heads there at once.
        self.draw_waypoint();
        self.waypoint_best_t_s = t_s;
    }

    /// Whether the baseline rule moves the robot to the other patch at the end of this
    /// tick of `dt_s`. The robot "works" in its patch once it has entered the patch it is
    /// committed to (s, the sign of the patch entered last, equals the commitment); q is
    /// that patch's efficiency, reset on entering. The rates are per second, turned into
    /// the chance of a switch within the tick, 1 - exp(-rate dt), from the robot's stream.
    fn switches(&mut self, q: f64, dt_s: f64) -> bool {
        let p = self.params;
        let working = self.s != 0.0 && self.s == self.commitment;
        match p.policy {
            Policy::Nod | Policy::Fixed => false,
            Policy::Threshold => working && q < p.q_min,
            Policy::ResponseThreshold => {
                let stimulus = if working {
                    response_stimulus(q, p.q_min)
                } else {
                    0.0
                };
                let rate = p.response_rate_per_s * response(stimulus, p.response_theta);
                rate > 0.0 && self.chance(rate, dt_s)
            }
            Policy::Random => p.random_rate_per_s > 0.0 && self.chance(p.random_rate_per_s, dt_s),
        }
    }

    /// One draw from the robot's stream: true with probability 1 - exp(-rate dt), the
    /// chance that a Poisson process of this rate fires within dt.
    fn chance(&mut self, rate_per_s: f64, dt_s: f64) -> bool {
        let p = -(-rate_per_s * dt_s).exp_m1();
        self.rng.random::<f64>() < p
    }
}

/// The response-threshold stimulus of a robot working at efficiency q: how far tanh(q)
/// has fallen below tanh(q_min), the NOD bias b = s (tanh q - tanh q_min) of a robot in
/// its patch with the sign turned toward leaving; 0 while q is at or above q_min.
pub fn response_stimulus(q: f64, q_min: f64) -> f64 {
    (q_min.tanh() - q.tanh()).max(0.0)
}

/// The response function T(s) = s^2 / (s^2 + theta^2) of the fixed response-threshold
/// model: 0 without stimulus, 1/2 at s = theta, toward 1 as s grows.
pub fn response(stimulus: f64, theta: f64) -> f64 {
    let s2 = stimulus * stimulus;
    s2 / (s2 + theta * theta)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grant(x0: f64) -> JoinGrant {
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
    fn scaled(mut g: JoinGrant, c: f64) -> JoinGrant {
        g.position *= c;
        g.patches.inner_x_m *= c;
        g.patches.outer_x_m *= c;
        g.patches.half_height_m *= c;
        g.model.arrive_radius_m *= c;
        g
    }

    /// Closed loop of one agent with an unobstructed single-integrator robot and no trash:
    /// the agent only ever sees its measured position, as on the bus.
    fn closed_loop(dt_s: f64, duration_s: f64, speed_max_mps: f64) -> Vec<(f64, f64, f64)> {
        closed_loop_of(&grant(0.75), dt_s, duration_s, speed_max_mps)
    }

    /// The closed loop of `closed_loop` for the agent of grant `g`: (t, z, x) per tick.
    fn closed_loop_of(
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
    fn lossy_loop_of(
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
    fn bernoulli(loss: f64, seed: u64) -> impl FnMut(u64) -> bool {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_1055);
        move |_| rng.random::<f64>() >= loss
    }

    /// The first time z changes sign.
    fn first_switch_s(traj: &[(f64, f64, f64)]) -> Option<f64> {
        traj.windows(2)
            .find(|w| w[0].1 * w[1].1 < 0.0)
            .map(|w| w[1].0)
    }

    #[test]
    fn an_agent_with_no_trash_loses_efficiency_and_switches_patch() {
        let traj = closed_loop(0.05, 120.0, 0.2);
        let t = first_switch_s(&traj).expect("no switch in 120 s without any trash");
        assert!(t > 5.0, "switched at {t} s, before q could fall");
        // After the switch the robot really travels to patch 2 and works there.
        let after: Vec<_> = traj.iter().filter(|s| s.0 > t).collect();
        let in_patch_2 = after.iter().filter(|s| s.2 < -0.5).count();
        assert!(
            in_patch_2 > 100,
            "only {in_patch_2} ticks in patch 2 after the switch"
        );
    }

    #[test]
    fn halving_dt_changes_the_trajectory_by_less_than_the_stated_tolerance() {
        // Tolerance: 0.05 in z and 0.05 m in x at every common time of a 60 s run that
        // includes the first switch, and the switch time within 2 coarse ticks.
        // Measured: |dz| <= 0.020, |dx| <= 0.004 m, switch at 48.35 s vs 48.275 s.
        let coarse = closed_loop(0.05, 60.0, 0.2);
        let fine = closed_loop(0.025, 60.0, 0.2);
        let t_c = first_switch_s(&coarse).expect("coarse switches");
        let t_f = first_switch_s(&fine).expect("fine switches");
        assert!((t_c - t_f).abs() <= 0.1, "switch at {t_c} vs {t_f}");
        let mut worst = (0.0f64, 0.0f64);
        for (i, &(t, z, x)) in coarse.iter().enumerate() {
            let (tf, zf, xf) = fine[2 * i];
            assert!((t - tf).abs() < 1e-9);
            worst = (worst.0.max((z - zf).abs()), worst.1.max((x - xf).abs()));
        }
        eprintln!("dt 0.05 vs 0.025: switch at {t_c} s vs {t_f} s, worst |dz|, |dx| = {worst:?}");
        assert!(
            worst.0 < 0.05 && worst.1 < 0.05,
            "worst |dz|, |dx| = {worst:?}"
        );
    }

    #[test]
    fn a_robot_that_cannot_move_never_switches() {
        // The bias favours patch 2 from the first tick and stays there: no trash, and q0
        // and eps so large that q = (0 + q0) / (distance / l + eps) = 1.000001 however far
        // the robot travels, so b = tanh(1.000001) - tanh(3) = -0.234 at any speed.
        let mut g = grant(0.75);
        g.model.q_min = 3.0;
        g.model.q0 = 1.000001e9;
        g.model.eps = 1.0e9;
        // A robot that can move follows its opinion toward x = 0 and switches: the bias
        // alone is enough.
        let free = closed_loop_of(&g, 0.05, 120.0, 0.2);
        assert!(
            first_switch_s(&free).is_some(),
            "a free robot with b = -0.234 never switched"
        );
        // Speed limit zero: x stays at 0.75 in patch 1, and the coupling K_z eta (z - x)
        // holds z on the patch-1 side (at z = 0, dz/dt = b + K_z x = 1.27 > 0). This is the
        // paper's point: physical constraints enter the decision through x.
        let stuck = closed_loop_of(&g, 0.05, 120.0, 0.0);
        assert!(stuck.iter().all(|&(_, _, x)| x == 0.75));
        assert_eq!(first_switch_s(&stuck), None);
    }

    #[test]
    fn at_l_2_m_the_waypoint_lies_toward_the_patch_that_z_favours_for_every_z() {
        // Patches from 1 m to 2 m out: l = 2 m.
        let mut g = grant(1.5);
        g.patches = PatchGeometry {
            inner_x_m: 1.0,
            outer_x_m: 2.0,
            half_height_m: 1.0,
        };
        let (inner, outer) = (g.patches.inner_x_m, g.patches.outer_x_m);
        let mut agent = AgentCore::new(&g).expect("plausible grant");
        let k = agent.params.k;
        // z over [-4, 4] in steps of 0.001 (tanh(k z) covers (-1, 1) and saturates at
        // both ends), and far beyond.
        let zs: Vec<f64> = (-4000..=4000)
            .map(|i| f64::from(i) * 1e-3)
            .chain([-1e6, -50.0, 50.0, 1e6])
            .collect();
        for _ in 0..200 {
            agent.draw_waypoint();
            for &z in &zs {
                agent.z = z;
                let w = agent.waypoint();
                // Never past the outer edge, and on the side of z (x = 0 at z = 0).
                assert!(w.x.abs() <= outer, "z = {z}: waypoint x = {} m", w.x);
                assert!(
                    w.x * z > 0.0 || (z == 0.0 && w.x == 0.0),
                    "z = {z}: x = {}",
                    w.x
                );
                if z != 0.0 {
                    // On the line from x = 0 to a point of the patch: x_bar = rho tanh(k z)
                    // with rho in [inner, outer], so it slides inward only as |z| shrinks.
                    let rho = w.x / (k * z).tanh();
                    assert!(
                        rho >= inner * (1.0 - 1e-12) && rho <= outer * (1.0 + 1e-12),
                        "z = {z}: x_bar = {} m is {rho} m times tanh(k z)",
                        w.x
                    );
                }
                // Committed (|z| at least |z(0)| = 1, where tanh(k z) is 1 to 4e-9): the
                // waypoint is inside the favoured patch.
                if z.abs() >= 1.0 {
                    assert_eq!(
                        g.patches.patch_at(w),
                        PatchId::favoured_by(z),
                        "z = {z}: waypoint {w:?} outside the patch"
                    );
                }
            }
        }
    }

    #[test]
    fn an_agent_at_l_2_m_does_what_it_does_at_l_1_m_scaled() {
        // The model works in units of l, so in a world twice as large (patches, start,
        // arrival radius and speed limit) the same agent decides exactly the same: the
        // same opinion at every tick, at twice the position. Exactly, bit for bit: scaling
        // by a power of two commutes with floating-point rounding. The run includes the
        // loss of efficiency (distance in units of l) and the switch to patch 2; and, for
        // a robot limited to 0.8 mm/s, which comes 1 cm (1 % of l) closer to its waypoint
        // only every 12.5 s, the stall rule's redraws after stall_s = 10 s.
        let g = grant(0.75);
        for speed_max_mps in [0.2, 0.0008] {
            let small = closed_loop_of(&g, 0.05, 120.0, speed_max_mps);
            let large = closed_loop_of(&scaled(g.clone(), 2.0), 0.05, 120.0, 2.0 * speed_max_mps);
            if speed_max_mps == 0.2 {
                assert!(first_switch_s(&small).is_some(), "no switch to compare");
            }
            for (&(t, z, x), &(t2, z2, x2)) in small.iter().zip(&large) {
                assert_eq!(t, t2);
                assert_eq!(z, z2, "{speed_max_mps} m/s: z at {t} s");
                assert_eq!(2.0 * x, x2, "{speed_max_mps} m/s: x at {t} s");
            }
        }
    }

    /// `g` under `policy`.
    fn under(mut g: JoinGrant, policy: Policy) -> JoinGrant {
        g.model.policy = policy;
        g
    }

    /// The grant of `a_robot_that_cannot_move_never_switches`: q = 1.000001 whatever the
    /// robot does (q0 and eps huge, no trash), below q_min = 1.5 unless told otherwise.
    fn constant_q(policy: Policy, q_min: f64) -> JoinGrant {
        let mut g = under(grant(0.75), policy);
        g.model.q_min = q_min;
        g.model.q0 = 1.000001e9;
        g.model.eps = 1.0e9;
        g
    }

    /// The ticks at which z changed sign in a closed loop.
    fn switch_ticks(traj: &[(f64, f64, f64)]) -> Vec<usize> {
        traj.windows(2)
            .enumerate()
            .filter(|(_, w)| w[0].1 * w[1].1 < 0.0)
            .map(|(i, _)| i + 1)
            .collect()
    }

    #[test]
    fn the_threshold_rule_switches_the_tick_after_q_falls_below_q_min_and_only_then() {
        // q = 1.000001 < q_min from the first tick, in the patch the robot starts in: the
        // rule fires at tick 0, z has the other sign from tick 1 on, and a robot that
        // cannot move never enters the other patch, so it never works there and never
        // switches back.
        let stuck = closed_loop_of(&constant_q(Policy::Threshold, 1.5), 0.05, 30.0, 0.0);
        assert_eq!(switch_ticks(&stuck), vec![1]);
        assert!(stuck[0].1 > 0.0 && stuck[1].1 < 0.0);
        // q above q_min: never.
        let content = closed_loop_of(&constant_q(Policy::Threshold, 0.9), 0.05, 30.0, 0.2);
        assert!(switch_ticks(&content).is_empty());
        // A free robot with no trash: q = (0 + q0) / (d / l + eps) falls below q_min once
        // it has travelled d = l (q0 / q_min - eps) in the patch; the rule fires on the
        // first tick it does, the robot drives to the other patch, works there, and
        // leaves it the same way.
        let g = under(grant(0.75), Policy::Threshold);
        let m = g.model;
        let crossing_m = g.patches.outer_x_m * (m.q0 / m.q_min - m.eps);
        let mut agent = AgentCore::new(&g).expect("plausible grant");
        let mut p = g.position;
        // The distance travelled in the patch entered last, as the agent counts it.
        let mut entered: Option<PatchId> = None;
        let mut previous: Option<(Vector2<f64>, Option<PatchId>)> = None;
        let mut travelled = 0.0;
        let mut q_before = f64::INFINITY;
        let mut switched_at = Vec::new();
        for tick in 0..(240.0 / 0.05) as u64 {
            let patch = g.patches.patch_at(p);
            if let Some(now) = patch {
                if entered != Some(now) {
                    (entered, travelled) = (Some(now), 0.0);
                } else if let Some((before, Some(was))) = previous {
                    if was == now {
                        travelled += (p - before).norm();
                    }
                }
            }
            previous = Some((p, patch));
            let d = agent
                .step(&Observation {
                    patch,
                    ..observation(tick, p)
                })
                .expect("plausible");
            if d.telemetry.z * agent.z() < 0.0 {
                assert!(
                    d.telemetry.q < m.q_min && q_before >= m.q_min,
                    "switched at q = {} after q = {q_before}",
                    d.telemetry.q
                );
                assert!(
                    travelled >= crossing_m && travelled < crossing_m + 0.2 * 0.05,
                    "switched after {travelled} m in the patch, q crosses q_min at {crossing_m} m"
                );
                switched_at.push(patch);
            }
            q_before = d.telemetry.q;
            let v = d.velocity;
            p += if v.norm() > 0.2 {
                v * (0.2 / v.norm())
            } else {
                v
            } * 0.05;
        }
        assert!(switched_at.len() >= 3, "only {switched_at:?}");
        assert_eq!(
            switched_at[..3],
            [Some(PatchId::One), Some(PatchId::Two), Some(PatchId::One)]
        );
    }

    #[test]
    fn a_fixed_robot_never_switches_and_stays_in_its_patch() {
        for x0 in [0.75, -0.75] {
            let traj = closed_loop_of(&under(grant(x0), Policy::Fixed), 0.05, 300.0, 0.2);
            assert!(switch_ticks(&traj).is_empty());
            // It reaches its waypoints in its own patch and never crosses x = 0.
            assert!(traj.iter().all(|&(_, z, x)| z * x0 > 0.0 && x * x0 > 0.0));
        }
    }

    /// Seconds to the first switch of the constant-q robot under `g`, over `seeds` seeds.
    fn mean_first_switch_s(g: &JoinGrant, seeds: u64, duration_s: f64) -> f64 {
        let mut total = 0.0;
        for seed in 0..seeds {
            let g = JoinGrant { seed, ..g.clone() };
            let traj = closed_loop_of(&g, 0.05, duration_s, 0.0);
            let first = switch_ticks(&traj).first().copied().expect("switched") as f64;
            total += first * 0.05;
        }
        total / seeds as f64
    }

    #[test]
    fn the_response_threshold_rule_switches_at_the_rate_its_stimulus_sets() {
        // q = 1.000001 held: stimulus s = tanh(1.5) - tanh(1.000001) = 0.1435. With theta =
        // s the response is 1/2, so the rate is r / 2 and the first switch comes after an
        // exponential time of mean 2 / r (1 - exp(-rate dt) per tick: the mean number of
        // ticks is 1 / (1 - exp(-rate dt)), within 1 % of 1 / (rate dt) here).
        let s = response_stimulus(1.000001, 1.5);
        assert!((s - 0.1435).abs() < 1e-3, "{s}");
        assert!((response(s, s) - 0.5).abs() < 1e-12);
        let mut g = constant_q(Policy::ResponseThreshold, 1.5);
        g.model.response_theta = s;
        g.model.response_rate_per_s = 1.0;
        // 400 seeds: the mean of 400 exponentials of mean 2 s has a standard error of
        // 0.1 s; 4 of them either way.
        let mean = mean_first_switch_s(&g, 400, 200.0);
        assert!(
            (mean - 2.0).abs() < 0.4,
            "mean first switch {mean} s, expected 2 s"
        );
        // theta three times the stimulus: T = 1 / 10, mean 10 s.
        g.model.response_theta = 3.0 * s;
        let mean = mean_first_switch_s(&g, 400, 400.0);
        assert!(
            (mean - 10.0).abs() < 2.0,
            "mean first switch {mean} s, expected 10 s"
        );
        // No stimulus (q above q_min): never.
        let content = closed_loop_of(
            &constant_q(Policy::ResponseThreshold, 0.9),
            0.05,
            300.0,
            0.0,
        );
        assert!(switch_ticks(&content).is_empty());
    }

    #[test]
    fn a_random_robot_switches_at_its_rate_whatever_it_senses() {
        // 0.5 switches per second over 2 000 s: Poisson with mean 1 000 (1 - exp(-rate dt)
        // per tick: 0.9875 of that), standard deviation 32; 4 of them either way. A robot
        // with plenty of efficiency switches as often as one with none.
        let mut g = under(grant(0.75), Policy::Random);
        g.model.random_rate_per_s = 0.5;
        let expected = 2000.0 / 0.05 * -(-0.5f64 * 0.05).exp_m1();
        for q_min in [0.9, 1.5] {
            let mut g = constant_q(Policy::Random, q_min);
            g.model.random_rate_per_s = 0.5;
            let n = switch_ticks(&closed_loop_of(&g, 0.05, 2000.0, 0.0)).len() as f64;
            assert!(
                (n - expected).abs() < 4.0 * expected.sqrt(),
                "{n} switches, expected {expected}"
            );
        }
        g.model.random_rate_per_s = 0.0;
        assert!(switch_ticks(&closed_loop_of(&g, 0.05, 300.0, 0.2)).is_empty());
    }

    /// The lossless closed loop's observations and the agent's telemetry, tick by tick.
    fn observed_loop(g: &JoinGrant, duration_s: f64) -> Vec<(Observation, Telemetry)> {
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

    #[test]
    fn a_robot_that_misses_every_other_observation_has_the_lossless_opinion_within_the_hold_error()
    {
        // The lossless robot over 60 s, through its first switch; a second agent gets the
        // same observations at even ticks only, every other one lost. The positions are
        // the lossless robot's, so what differs is the agent's handling of the gap alone.
        let g = grant(0.75);
        let lossless = observed_loop(&g, 60.0);
        let mut lossy = AgentCore::new(&g).expect("plausible grant");
        let m = g.model;
        let (dt, l) = (0.05, g.patches.outer_x_m);
        // The tolerance. Over a lost tick the lossy agent holds x and b of the tick before,
        // so its field f(z) = -d z + u tanh z + b - K_z eta(z) (z - x / l) differs from the
        // lossless agent's by at most delta_k = |b_held - b_k| + K_z eta(z) |x_held - x_k| / l
        // (u is the same; b also differs at a delivered tick by what the chords between
        // delivered positions miss of the path, counted the same way). Where |z| >= Z, the
        // flow's rate of spreading is at most
        //   df/dz = -d + u sech^2 z - K_z eta(z) (1 - z (z - x / l) / sigma^2) <= L(Z)
        //   L(Z) = -d + u sech^2 Z + K_z eta(Z) (1 + Z (Z + 2) / sigma^2)
        // (|x| / l <= 2; for Z > sigma both terms only fall as |z| grows), negative while
        // the robot is committed (-0.27 /s at Z = 0.8), positive as z nears 0. Over tick k
        // both opinions lie where |z| >= Z_k = min(|z_k|, |z_{k+1}|) - E (the lossless z
        // moves monotonically within a tick, a 1-D flow, and the lossy one is within E of
        // it), so (Groenwall over each tick)
        //   E_{k+1} = exp(L(Z_k) dt) E_k + dt delta_k,  E_0 = 0,
        // plus 1e-9 for RK4's error and rounding (RK4 at h = dt / 4 follows the flow's
        // spreading to 1e-11 per tick). Checked while Z_k >= 0.4 (past it, near the
        // switch, L grows to several per second and the bound says nothing).
        let spread = |z: f64| {
            -m.d + m.u / z.cosh().powi(2)
                + m.kz * model::eta(z, m.sigma) * (1.0 + z * (z + 2.0) / (m.sigma * m.sigma))
        };
        assert!(spread(0.8) < -0.2, "L(0.8) = {}", spread(0.8));
        let mut bound = 0.0f64;
        let mut held = (0.0, 0.0);
        let (mut checked_to, mut committed) = (0, true);
        let mut worst = 0.0f64;
        let mut lossy_first_switch = None;
        for (k, (obs, tel)) in lossless.iter().enumerate() {
            if obs.tick % 2 == 0 {
                let d = lossy.step(obs).expect("plausible");
                held = (d.telemetry.b, obs.position.x);
                let z = d.telemetry.z;
                if z * g.position.x < 0.0 && lossy_first_switch.is_none() {
                    lossy_first_switch = Some(obs.tick);
                }
                if committed {
                    let error = (z - tel.z).abs();
                    worst = worst.max(error / (bound + 1e-9));
                    assert!(
                        error <= bound + 1e-9,
                        "tick {}: z {z} against the lossless {}, {error} over the bound {bound}",
                        obs.tick,
                        tel.z
                    );
                    checked_to = obs.tick;
                }
            }
            let Some((_, next)) = lossless.get(k + 1) else {
                break;
            };
            let z_low = tel.z.abs().min(next.z.abs()) - bound * 1.01 - dt * 1e-3;
            committed = committed && z_low >= 0.4 && tel.z * next.z > 0.0;
            let delta = (held.0 - tel.b).abs()
                + m.kz * model::eta(z_low.max(0.4), m.sigma) * (held.1 - obs.position.x).abs() / l;
            bound = (spread(z_low.max(0.4)) * dt).exp() * bound + dt * delta;
        }
        let lossless_switch = lossless
            .windows(2)
            .find(|w| w[0].1.z * w[1].1.z < 0.0)
            .map(|w| w[1].0.tick)
            .expect("the lossless robot switches");
        eprintln!(
            "checked to tick {checked_to}, bound then {bound}, worst error/bound {worst}, \
             switch at tick {lossless_switch} lossless, {lossy_first_switch:?} lossy"
        );
        // The check covers the run until z has fallen to 0.4 (at 38.6 s; the switch comes
        // at 48 s, after the slow passage past the fold), and the bound is small beside the
        // lag of a robot that runs its opinion at half speed (z rises from 1 toward 1.2 in
        // the first seconds, then falls).
        assert!(
            checked_to as f64 * dt > 35.0,
            "checked only to tick {checked_to}"
        );
        assert!(bound < 0.02, "the bound grew to {bound}");
        // And it switches at the first delivered tick after the lossless robot does, or
        // one before: the hold's difference, small at the switch, moves it by a tick.
        let lossy_switch = lossy_first_switch.expect("the lossy robot switches");
        assert!(
            lossy_switch + 2 >= lossless_switch && lossy_switch <= lossless_switch + 2,
            "switch at tick {lossy_switch} against {lossless_switch}"
        );
    }

    #[test]
    fn an_agent_that_skips_ticks_keeps_pace_with_simulated_time() {
        // A robot that cannot move, with q fixed (`constant_q`): its inputs never change,
        // so holding them over a gap is exact, and an agent that skips ticks (as a slow
        // agent of a realtime world does, taking the newest observation) must have, at
        // every tick it sees, the very opinion of one that saw every tick.
        let g = constant_q(Policy::Nod, 3.0);
        let p = g.position;
        let mut every = AgentCore::new(&g).expect("plausible grant");
        let z_at: Vec<f64> = (0..3000u64)
            .map(|tick| {
                let obs = Observation {
                    patch: g.patches.patch_at(p),
                    ..observation(tick, p)
                };
                every.step(&obs).expect("plausible").telemetry.z
            })
            .collect();
        // z moves from 1 toward its equilibrium over the first tens of seconds.
        assert!(
            (z_at[0] - z_at[600]).abs() > 0.05,
            "{} {}",
            z_at[0],
            z_at[600]
        );
        let mut skipping = AgentCore::new(&g).expect("plausible grant");
        let mut gaps = ChaCha8Rng::seed_from_u64(3);
        let (mut tick, mut last) = (0u64, 0u64);
        let mut seen = 0;
        while tick < 1000 {
            let obs = Observation {
                patch: g.patches.patch_at(p),
                ..observation(tick, p)
            };
            let z = skipping.step(&obs).expect("plausible").telemetry.z;
            assert_eq!(z.to_bits(), z_at[tick as usize].to_bits(), "tick {tick}");
            seen += 1;
            last = tick;
            // Gaps of 1 to 9 ticks, and one of 3 s.
            tick += if tick == 100 {
                60
            } else {
                gaps.random_range(1..=9)
            };
        }
        assert!(seen < 300, "skipped too little: {seen} of 1000 seen");
        // A gap longer than MAX_GAP_S counts as MAX_GAP_S long: observed again 100 s after
        // tick 1000 (2 000 ticks), the opinion stands where 60 s (1 200 ticks) put it.
        let later = last + 2000;
        let z = skipping
            .step(&Observation {
                patch: g.patches.patch_at(p),
                ..observation(later, p)
            })
            .expect("plausible")
            .telemetry
            .z;
        let gap_ticks = (MAX_GAP_S / 0.05) as usize;
        assert_eq!(z.to_bits(), z_at[last as usize + 1 + gap_ticks].to_bits());
        // The same tick again, or an earlier one (a world gone back in time), carries
        // nothing over: z is where the step before left it.
        let stood = skipping.z();
        let again = skipping
            .step(&Observation {
                patch: g.patches.patch_at(p),
                ..observation(later, p)
            })
            .expect("plausible");
        assert_eq!(again.telemetry.z.to_bits(), stood.to_bits());
        let stood = skipping.z();
        let earlier = skipping
            .step(&Observation {
                patch: g.patches.patch_at(p),
                ..observation(later - 50, p)
            })
            .expect("plausible");
        assert_eq!(earlier.telemetry.z.to_bits(), stood.to_bits());
        // A re-join (after a death, or a restart from the state folder) restarts the clock
        // at the grant: the time without an agent is not integrated.
        let stood = skipping.z();
        skipping.rebind(&JoinGrant {
            tick: later + 400,
            ..g.clone()
        });
        let rejoined = skipping
            .step(&Observation {
                patch: g.patches.patch_at(p),
                ..observation(later + 400, p)
            })
            .expect("plausible");
        assert_eq!(rejoined.telemetry.z.to_bits(), stood.to_bits());
    }

    #[test]
    fn the_poisson_policies_switch_at_their_rates_per_simulated_second_when_half_the_observations_are_lost(
    ) {
        // `random` at 0.5 switches per second over 2 000 s: the same expectation as in
        // `a_random_robot_switches_at_its_rate_whatever_it_senses`, whatever is lost,
        // since it draws once for every tick that passed (counted by the agent; a robot
        // that drew only on delivered ticks would make half as many).
        let mut g = constant_q(Policy::Random, 1.5);
        g.model.random_rate_per_s = 0.5;
        let expected = 2000.0 / 0.05 * -(-0.5f64 * 0.05).exp_m1();
        let (rows, agent) = lossy_loop_of(&g, 0.05, 2000.0, 0.0, bernoulli(0.5, 1));
        let n = agent.opinion_switches as f64;
        assert!(
            (n - expected).abs() < 4.0 * expected.sqrt(),
            "{n} switches, expected {expected}"
        );
        // What the telemetry of the delivered ticks shows: a sign change wherever a gap
        // held an odd number of switches, nearly all of them at this rate.
        assert!(rows.len() < 24_000, "{} delivered", rows.len());
        let seen = rows.windows(2).filter(|w| w[0].2 * w[1].2 < 0.0).count() as f64;
        assert!(seen <= n && seen > 0.9 * n, "{seen} seen of {n}");
        // `response-threshold` at a held stimulus: the mean first switch after 2 s of
        // simulated time, as without loss (`the_response_threshold_rule_...`).
        let s = response_stimulus(1.000001, 1.5);
        let mut g = constant_q(Policy::ResponseThreshold, 1.5);
        g.model.response_theta = s;
        g.model.response_rate_per_s = 1.0;
        let mut total = 0.0;
        for seed in 0..400 {
            let g = JoinGrant { seed, ..g.clone() };
            let (rows, _) = lossy_loop_of(&g, 0.05, 200.0, 0.0, bernoulli(0.5, seed));
            let first = rows
                .windows(2)
                .find(|w| w[0].2 * w[1].2 < 0.0)
                .map(|w| w[1].1)
                .expect("switched");
            total += first;
        }
        let mean = total / 400.0;
        // 0.1 s standard error, plus the wait for the next delivered tick (0.05 s on
        // average at this loss).
        assert!(
            (mean - 2.0).abs() < 0.45,
            "mean first switch {mean} s, expected 2 s"
        );
    }

    #[test]
    fn a_baseline_robot_at_x_0_commits_by_its_own_coin() {
        let sides: Vec<f64> = (0..64)
            .map(|seed| {
                let g = JoinGrant {
                    seed,
                    ..under(grant(0.0), Policy::Fixed)
                };
                AgentCore::new(&g).expect("plausible").z()
            })
            .collect();
        assert!(sides.iter().all(|z| z.abs() == 1.0));
        let ones = sides.iter().filter(|z| **z > 0.0).count();
        assert!((16..=48).contains(&ones), "{ones} of 64 to patch 1");
    }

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

    fn observation(tick: u64, position: Vector2<f64>) -> Observation {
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
