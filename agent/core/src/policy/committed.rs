//! What the four baselines share: a robot committed to one patch, c = +1 (patch 1) or -1
//! (patch 2), with z = c |z(0)| (no dynamics, only the sign its rule sets, so that the
//! telemetry, the tables and the monitor read every policy alike), driving to the draw in
//! that patch with NOD's committed command; the rule (`Switch`) only says when to move to
//! the other patch.

use nalgebra::Vector2;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::{Inputs, Rule};
use crate::common::Common;

/// When a baseline moves its robot to the other patch.
pub(crate) trait Switch {
    /// Whether the rule switches at the end of this tick of `dt_s`, for a robot that
    /// `works` in the patch it is committed to (it has entered it: s equals the
    /// commitment) at efficiency `q`, that patch's, reset on entering. The rates are per
    /// second, turned into the chance of a switch within the tick (`Common::chance`).
    fn switches(&self, common: &mut Common, working: bool, q: f64, dt_s: f64) -> bool;
}

/// A baseline's state: the patch the robot works in or heads for, and its rule.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct Committed<S> {
    /// +1 for patch 1, -1 for patch 2.
    commitment: f64,
    rule: S,
}

impl<S: Default> Committed<S> {
    /// Committed to the robot's side of x = 0, or, exactly on it, by a fair coin from its
    /// own stream; the policy's state built by `wrap`, and z(0).
    pub(crate) fn start<P>(
        side: f64,
        rng: &mut ChaCha8Rng,
        z0_abs: f64,
        wrap: impl FnOnce(Self) -> P,
    ) -> (P, f64) {
        let commitment = if side != 0.0 {
            side
        } else if rng.random::<bool>() {
            1.0
        } else {
            -1.0
        };
        let state = Self {
            commitment,
            rule: S::default(),
        };
        (wrap(state), commitment * z0_abs)
    }
}

impl<S: Switch> Rule for Committed<S> {
    /// The draw itself in the patch the robot is committed to, c rho: where NOD's
    /// waypoint lies once committed (tanh(k z) = +-1).
    fn waypoint_x(&self, c: &Common) -> f64 {
        self.commitment * c.rho_m
    }

    /// NOD's committed motion, (K_x (x_bar - x), K_y (y_bar - y)) with the waypoint in
    /// the committed patch (eta = 0: no pull toward the middle).
    fn velocity(
        &self,
        c: &Common,
        _inputs: Inputs,
        position: Vector2<f64>,
        waypoint: Vector2<f64>,
    ) -> Vector2<f64> {
        let p = c.params;
        Vector2::new(
            p.kx * (waypoint.x - position.x),
            p.ky * (waypoint.y - position.y),
        )
    }

    /// The rule, evaluated once per tick; a switch decided in the tick at `t_s` commits
    /// the robot to the other patch from the next tick on.
    fn pass_tick(&mut self, c: &mut Common, inputs: Inputs, t_s: f64, dt_s: f64) {
        let working = c.s != 0.0 && c.s == self.commitment;
        if self.rule.switches(c, working, inputs.q, dt_s) {
            self.commit_to(c, -self.commitment, t_s);
        }
    }
}

impl<S> Committed<S> {
    /// Commits the robot to `commitment` (+1 patch 1, -1 patch 2) at `t_s`; a change is a
    /// switch, as when the rule decides one: z takes the new sign and the new patch's
    /// waypoint is drawn now, so that the robot heads there at once. No change, no draw.
    pub(crate) fn commit_to(&mut self, c: &mut Common, commitment: f64, t_s: f64) {
        if commitment == self.commitment {
            return;
        }
        self.commitment = commitment;
        c.z = self.commitment * c.params.z0_abs;
        c.opinion_switches += 1;
        c.draw_waypoint();
        c.waypoint_best_t_s = t_s;
    }
}

#[cfg(test)]
mod tests {
    use nodswarm_protocol::{JoinGrant, Policy};

    use crate::decision::testing::*;
    use crate::decision::AgentCore;
    use crate::policy::response_threshold::response_stimulus;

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
        let n = agent.common.opinion_switches as f64;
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
}
