//! The spans of simulated time the monitor did not see as they happened (`monitor_gaps`
//! in `summary.json`) and the spans whose states it took late from the world's ring of
//! recent states (`monitor_recovered`). A resume opens a `down` gap at the last state the
//! monitor had, and the next state that comes live closes it; a jump over ticks whose rows
//! no state brought (the ring no longer had them, the world that had them was killed) is
//! a `lost` gap. It knows nothing of what was missed, only when.

use serde::{Deserialize, Serialize};

/// What a gap cost.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GapKind {
    /// The monitor was down (killed, restarted with `--resume`): the agents' telemetry of
    /// the span is missing; its rows came from the world's ring unless a `lost` gap says
    /// otherwise.
    #[default]
    Down,
    /// No state of the span reached the monitor, live or from the world's ring: the rows
    /// of its ticks are missing from `timeseries.csv` and `trajectories.csv`.
    Lost,
}

/// A span of simulated time the monitor did not see: the ticks strictly between
/// `from_t_s` and `to_t_s` (for a `down` gap, up to and including `to_t_s`' tick).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Gap {
    pub from_t_s: f64,
    pub to_t_s: f64,
    #[serde(default)]
    pub kind: GapKind,
}

/// A span of ticks `from..=to` whose states came from the world's ring, not live.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Recovered {
    pub from_tick: u64,
    pub to_tick: u64,
}

#[derive(Debug, Default, Clone, Serialize, Deserialize)]
pub struct GapTracker {
    gaps: Vec<Gap>,
    /// Set by a resume: the gap ends at the next state.
    open_from_t_s: Option<f64>,
    #[serde(default)]
    recovered: Vec<Recovered>,
}

impl GapTracker {
    /// A restarted monitor whose last state was at `t_s`: what happens until the next
    /// live state is a gap.
    pub fn open(&mut self, t_s: f64) {
        self.open_from_t_s = Some(t_s);
    }

    /// A live state at `t_s` arrived: an open gap ends there.
    pub fn close(&mut self, t_s: f64) {
        if let Some(from_t_s) = self.open_from_t_s.take() {
            self.gaps.push(Gap {
                from_t_s,
                to_t_s: t_s,
                kind: GapKind::Down,
            });
        }
    }

    /// The rows of the ticks strictly between `from_t_s` and `to_t_s` are lost.
    pub fn lost(&mut self, from_t_s: f64, to_t_s: f64) {
        self.gaps.push(Gap {
            from_t_s,
            to_t_s,
            kind: GapKind::Lost,
        });
    }

    /// The state of `tick` came from the world's ring: it extends the span ending just
    /// before it, or starts one.
    pub fn recovered(&mut self, tick: u64) {
        match self.recovered.last_mut() {
            Some(r) if r.to_tick.checked_add(1) == Some(tick) => r.to_tick = tick,
            Some(r) if (r.from_tick..=r.to_tick).contains(&tick) => {}
            _ => self.recovered.push(Recovered {
                from_tick: tick,
                to_tick: tick,
            }),
        }
    }

    /// Whether the state of `tick` was taken from the world's ring: the same state coming
    /// later on the bus is a late copy, not hostile.
    pub fn was_recovered(&self, tick: u64) -> bool {
        self.recovered
            .iter()
            .any(|r| (r.from_tick..=r.to_tick).contains(&tick))
    }

    pub fn gaps(&self) -> &[Gap] {
        &self.gaps
    }

    pub fn recovered_spans(&self) -> &[Recovered] {
        &self.recovered
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn consecutive_recovered_ticks_make_one_span() {
        let mut g = GapTracker::default();
        for tick in [5, 6, 7, 7, 20, 21] {
            g.recovered(tick);
        }
        assert_eq!(
            g.recovered_spans(),
            [
                Recovered {
                    from_tick: 5,
                    to_tick: 7
                },
                Recovered {
                    from_tick: 20,
                    to_tick: 21
                }
            ]
        );
        assert!(g.was_recovered(6) && !g.was_recovered(8));
    }
}
