//! What every policy of an agent keeps (`Common`): the robot and its run, what it sensed
//! (efficiency and bias from the pickups and the distance in the current patch), the
//! waypoint drawn from the agent's own stream and the progress toward it, and the opinion
//! z its telemetry reports. The step that drives it is `decision`'s; the rules that read
//! it are `policy`'s. No clock, no I/O.

use nalgebra::Vector2;
use nodswarm_protocol::{JoinGrant, ModelParams, Observation, PatchGeometry, PatchId, Telemetry};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::model::{self, Coupled};

/// What every policy keeps: the robot and its run, what it sensed, the waypoint, and the
/// opinion z its telemetry reports.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct Common {
    pub(crate) id: u32,
    pub(crate) run_id: u64,
    pub(crate) seed: u64,
    pub(crate) params: ModelParams,
    pub(crate) patches: PatchGeometry,
    pub(crate) rng: ChaCha8Rng,
    /// The opinion. Under a baseline policy it is `commitment * z0_abs`: no dynamics, only
    /// the sign the rule sets (so the telemetry, the tables and the monitor read every
    /// policy the same way).
    pub(crate) z: f64,
    pub(crate) u: f64,
    /// +1 after entering patch 1, -1 after entering patch 2, 0 before any patch.
    pub(crate) s: f64,
    /// The patch entered last; q and s reset when the robot enters the other one.
    pub(crate) last_patch: Option<PatchId>,
    pub(crate) collected_in_patch: u64,
    pub(crate) distance_in_patch_m: f64,
    /// Position and patch at the previous observation, for the distance travelled.
    pub(crate) previous: Option<(Vector2<f64>, Option<PatchId>)>,
    pub(crate) picked_seen: u64,
    /// The waypoint draw (rho = |r_x|, r_y).
    pub(crate) rho_m: f64,
    pub(crate) y_bar_m: f64,
    /// Progress toward the current waypoint: the closest distance so far and when it last
    /// improved by at least `PROGRESS` l.
    pub(crate) waypoint_best_m: f64,
    pub(crate) waypoint_best_t_s: f64,
    pub(crate) opinion_switches: u64,
    /// The tick at whose start the opinion stands: one past the tick stepped last (the
    /// grant's tick before the first step, and after a re-join). An observation of a later
    /// tick first carries the opinion, and a baseline's draws, over the ticks in between,
    /// whose observations never came: simulated time, not a count of messages.
    pub(crate) z_tick: u64,
    /// The x the opinion holds over those ticks, in metres: the last measured one (the
    /// grant's position before the first observation).
    pub(crate) held_x_m: f64,
    /// tanh(q_min), the bias's constant term, kept from step to step: derived from
    /// `params`, so neither saved nor compared (a restored state computes it again).
    #[serde(skip)]
    pub(crate) tanh_q_min: TanhOnce,
}

/// tanh of one argument, computed the first time it is asked for and kept while the
/// argument (compared bit for bit) stays the same: the very value `f64::tanh` gives.
#[derive(Clone, Copy, Default)]
pub(crate) struct TanhOnce(Option<(u64, f64)>);

impl TanhOnce {
    /// tanh(x).
    pub(crate) fn of(&mut self, x: f64) -> f64 {
        match self.0 {
            Some((bits, tanh)) if bits == x.to_bits() => tanh,
            _ => {
                let tanh = x.tanh();
                self.0 = Some((x.to_bits(), tanh));
                tanh
            }
        }
    }
}

/// A kept value is the one a new computation would give: two states are equal whether
/// they kept it or not.
impl PartialEq for TanhOnce {
    fn eq(&self, _other: &Self) -> bool {
        true
    }
}

/// Derived state: left out of an agent's debug output.
impl std::fmt::Debug for TanhOnce {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("TanhOnce")
    }
}

/// What counts as progress toward a waypoint, in units of l (1 cm at l = 1 m).
const PROGRESS: f64 = 0.01;

impl Common {
    /// The state of a fresh agent at the pose `grant` gives, with its stream `rng` and
    /// its first opinion `z`; the first waypoint is still to be drawn.
    pub(crate) fn new(grant: &JoinGrant, rng: ChaCha8Rng, z: f64) -> Self {
        let p = &grant.model;
        Self {
            id: grant.agent,
            run_id: grant.run_id,
            seed: grant.seed,
            params: *p,
            patches: grant.patches,
            rng,
            z,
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
            tanh_q_min: TanhOnce::default(),
        }
    }

    /// Takes in what the robot sensed this tick (the signalled u, the pickups, the patch
    /// entered and the distance travelled in it) and returns the efficiency q and the
    /// bias b it gives.
    pub(crate) fn sense(&mut self, obs: &Observation) -> (f64, f64) {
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
        let tanh_q_min = self.tanh_q_min.of(self.params.q_min);
        (q, model::bias_from_tanh(q, self.s, tanh_q_min))
    }

    /// Keeps the progress toward `waypoint`, and draws a new one once the robot has
    /// arrived or made no progress for `stall_s` (the way is blocked); returns whether it
    /// drew one (if not, the waypoint is still `waypoint`: only the progress changed).
    pub(crate) fn track_waypoint(&mut self, obs: &Observation, waypoint: Vector2<f64>) -> bool {
        let p = self.params;
        let to_waypoint = (obs.position - waypoint).norm();
        if to_waypoint < self.waypoint_best_m - PROGRESS * self.l() {
            self.waypoint_best_m = to_waypoint;
            self.waypoint_best_t_s = obs.t_s;
        }
        let redraw =
            to_waypoint < p.arrive_radius_m || obs.t_s - self.waypoint_best_t_s > p.stall_s;
        if redraw {
            self.draw_waypoint();
            self.waypoint_best_t_s = obs.t_s;
        }
        redraw
    }

    pub(crate) fn draw_waypoint(&mut self) {
        self.waypoint_best_m = f64::INFINITY;
        let g = &self.patches;
        self.rho_m = self.rng.random_range(g.inner_x_m..=g.outer_x_m);
        self.y_bar_m = self.rng.random_range(-g.half_height_m..=g.half_height_m);
    }

    /// l, the distance from x = 0 to a patch's outer edge: the model's unit of length.
    /// The agent keeps positions in metres and converts at the model's boundary: a
    /// position x in metres enters f and h as x / l, and what the model gives in units of
    /// l (the waypoint, dx/dt) leaves it multiplied by l.
    pub(crate) fn l(&self) -> f64 {
        self.patches.outer_x_m
    }

    /// q, with the distance travelled in the patch in units of l.
    pub(crate) fn efficiency(&self) -> f64 {
        model::efficiency(
            self.collected_in_patch,
            self.distance_in_patch_m / self.l(),
            self.params.q0,
            self.params.eps,
        )
    }

    /// The coupled model at this instant, with bias `b`.
    pub(crate) fn dynamics(&self, b: f64) -> Coupled {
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

    /// One draw from the robot's stream: true with probability 1 - exp(-rate dt), the
    /// chance that a Poisson process of this rate fires within dt.
    pub(crate) fn chance(&mut self, rate_per_s: f64, dt_s: f64) -> bool {
        let p = -(-rate_per_s * dt_s).exp_m1();
        self.rng.random::<f64>() < p
    }

    /// What the agent reports for the tick of `obs`, before its opinion moves on.
    pub(crate) fn telemetry(
        &self,
        obs: &Observation,
        q: f64,
        b: f64,
        waypoint: Vector2<f64>,
    ) -> Telemetry {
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
}

#[cfg(test)]
mod tests {
    use nodswarm_protocol::Observation;

    use super::TanhOnce;
    use crate::decision::testing::grant;
    use crate::decision::AgentCore;

    #[test]
    fn a_kept_tanh_is_the_tanh_of_the_argument_asked_for() {
        let mut once = TanhOnce::default();
        for x in [1.5, 1.5, -0.25, 1.5, 0.0, -0.0, 30.0] {
            assert_eq!(once.of(x).to_bits(), x.tanh().to_bits(), "tanh({x})");
        }
    }

    #[test]
    fn an_agent_that_keeps_tanh_q_min_decides_as_one_that_computes_it_at_every_step() {
        // A restored state has not kept it: it must decide exactly as the one that did,
        // through the pickups that move q, and so b, at every tick.
        let g = grant(0.75);
        let mut kept = AgentCore::new(&g).expect("plausible grant");
        let mut fresh = kept.clone();
        let mut p = g.position;
        for tick in 0..400 {
            let obs = Observation {
                agent: 0,
                holder: 1,
                tick,
                t_s: tick as f64 * g.dt_s,
                dt_s: g.dt_s,
                position: p,
                picked: u32::from(tick % 7 == 0),
                picked_total: tick / 7 + 1,
                patch: g.patches.patch_at(p),
                u_signal: None,
                finished: false,
            };
            fresh.common.tanh_q_min = TanhOnce::default();
            let a = kept.step(&obs).expect("plausible observation");
            let b = fresh.step(&obs).expect("plausible observation");
            // Debug prints every f64 to the bit (the shortest form that reads back).
            assert_eq!(format!("{a:?}"), format!("{b:?}"), "tick {tick}");
            p += a.velocity.cap_magnitude(0.2) * g.dt_s;
        }
    }
}
