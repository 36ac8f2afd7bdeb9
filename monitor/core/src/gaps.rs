//! The spans of simulated time a restarted monitor did not see (`monitor_gaps` in
//! `summary.json`). A resume opens a gap at the last state the monitor had; the next state
//! closes it. It knows nothing of what was missed, only when.

use serde::{Deserialize, Serialize};

/// A span of simulated time the monitor did not see.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Gap {
    pub from_t_s: f64,
    pub to_t_s: f64,
}

#[derive(Debug, Default, Clone, Serialize, Deserialize)]
pub struct GapTracker {
    gaps: Vec<Gap>,
    /// Set by a resume: the gap ends at the next state.
    open_from_t_s: Option<f64>,
}

impl GapTracker {
    /// A restarted monitor whose last state was at `t_s`: what happens until the next
    /// state is a gap.
    pub fn open(&mut self, t_s: f64) {
        self.open_from_t_s = Some(t_s);
    }

    /// A state at `t_s` arrived: an open gap ends there.
    pub fn close(&mut self, t_s: f64) {
        if let Some(from_t_s) = self.open_from_t_s.take() {
            self.gaps.push(Gap {
                from_t_s,
                to_t_s: t_s,
            });
        }
    }

    pub fn gaps(&self) -> &[Gap] {
        &self.gaps
    }
}
