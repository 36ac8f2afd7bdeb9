//! The response-threshold baseline (the fixed response-threshold model): a robot working
//! in its patch leaves it at `response_rate_per_s` times the response T(s) to its
//! stimulus s, how far its efficiency has fallen below q_min (`response_stimulus`).

use super::committed::Switch;
use crate::common::Common;

#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct ResponseThreshold;

impl Switch for ResponseThreshold {
    fn switches(&self, c: &mut Common, working: bool, q: f64, dt_s: f64) -> bool {
        let p = c.params;
        let stimulus = if working {
            response_stimulus(q, p.q_min)
        } else {
            0.0
        };
        let rate = p.response_rate_per_s * response(stimulus, p.response_theta);
        rate > 0.0 && c.chance(rate, dt_s)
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
    use nodswarm_protocol::{JoinGrant, Policy};

    use super::*;
    use crate::decision::testing::*;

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
}
