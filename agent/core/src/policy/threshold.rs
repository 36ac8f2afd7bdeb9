//! The threshold baseline: a robot working in its patch leaves it the tick its efficiency
//! q falls below q_min.

use super::committed::Switch;
use crate::common::Common;

#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct Threshold;

impl Switch for Threshold {
    fn switches(&self, c: &mut Common, working: bool, q: f64, _dt_s: f64) -> bool {
        working && q < c.params.q_min
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector2;
    use nodswarm_protocol::{Observation, PatchId, Policy};

    use crate::decision::testing::*;
    use crate::decision::AgentCore;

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
}
