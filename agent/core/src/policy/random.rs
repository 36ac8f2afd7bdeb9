//! The random baseline: a robot switches patch at `random_rate_per_s`, a Poisson process
//! on its own stream, whatever it senses.

use super::committed::Switch;
use crate::common::Common;

#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct Random;

impl Switch for Random {
    fn switches(&self, c: &mut Common, _working: bool, _q: f64, dt_s: f64) -> bool {
        let rate = c.params.random_rate_per_s;
        rate > 0.0 && c.chance(rate, dt_s)
    }
}

#[cfg(test)]
mod tests {
    use nodswarm_protocol::Policy;

    use crate::decision::testing::*;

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
}
