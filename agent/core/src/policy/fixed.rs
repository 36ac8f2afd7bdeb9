//! The fixed baseline: a robot stays in the patch it started on, whatever it senses.

use super::committed::Switch;
use crate::common::Common;

#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct Fixed;

impl Switch for Fixed {
    fn switches(&self, _c: &mut Common, _working: bool, _q: f64, _dt_s: f64) -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    use nodswarm_protocol::Policy;

    use crate::decision::testing::*;

    #[test]
    fn a_fixed_robot_never_switches_and_stays_in_its_patch() {
        for x0 in [0.75, -0.75] {
            let traj = closed_loop_of(&under(grant(x0), Policy::Fixed), 0.05, 300.0, 0.2);
            assert!(switch_ticks(&traj).is_empty());
            // It reaches its waypoints in its own patch and never crosses x = 0.
            assert!(traj.iter().all(|&(_, z, x)| z * x0 > 0.0 && x * x0 > 0.0));
        }
    }
}
