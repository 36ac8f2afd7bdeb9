//! The simulated-time series (`timeseries.csv`): one sample of the allocation and the
//! world's totals every `sample_every_s` of simulated time, and at the end. It owns only
//! the grid and the samples not yet handed out (`drain`: a sample is final when taken, and
//! is appended to the file); the allocation it records is computed by the aggregator. A
//! sample of a state taken before the telemetry of the ticks before it came (from the
//! world's ring, after a stall or a restart) waits, with every sample after it, until
//! that telemetry has settled, and its opinion counts are then taken from the agents'
//! opinions of those ticks (`opinions`).

use std::collections::BTreeSet;

use nodswarm_protocol::WorldState;
use serde::{Deserialize, Serialize};

use crate::opinions::OpinionHistory;

/// Agents per patch, by position and by sign of z.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Allocation {
    pub patch1: u32,
    pub patch2: u32,
    pub between: u32,
    pub z_positive: u32,
    pub z_negative: u32,
}

/// One row of `timeseries.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    pub t_s: f64,
    pub tick: u64,
    pub allocation: Allocation,
    pub collected: u64,
    pub remaining: u64,
    pub switches: u64,
    pub alive: u32,
}

/// Samples on a fixed simulated-time grid, so that the series does not depend on how
/// often states arrive.
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
pub struct TimeSeries {
    /// Samples taken and not yet handed out.
    samples: Vec<Sample>,
    /// The tick of the newest sample taken, handed out or not.
    #[serde(default)]
    last_tick: Option<u64>,
    sample_every_s: f64,
    next_sample_t_s: f64,
    /// The ticks of the samples held whose opinion counts wait for the telemetry of the
    /// ticks before them.
    #[serde(default)]
    unsettled: BTreeSet<u64>,
}

impl TimeSeries {
    pub fn new(sample_every_s: f64) -> Self {
        assert!(sample_every_s > 0.0, "sample interval must be positive");
        Self {
            sample_every_s,
            ..Self::default()
        }
    }

    /// Whether `state` falls on (or past) the next grid point, or ends the run.
    pub fn is_due(&self, state: &WorldState) -> bool {
        state.t_s + 1e-9 >= self.next_sample_t_s || state.finished
    }

    /// Continues after the sample of `tick` at `t_s`, handed out by an earlier monitor
    /// whose state is lost: no sample at or before it is taken again.
    pub fn resume_after(&mut self, tick: u64, t_s: f64) {
        self.last_tick = Some(tick);
        while self.next_sample_t_s <= t_s + 1e-9 {
            self.next_sample_t_s += self.sample_every_s;
        }
    }

    pub fn every_s(&self) -> f64 {
        self.sample_every_s
    }

    /// Whether a grid point lies at or before `t_s` that no sample covers yet.
    pub fn is_due_by(&self, t_s: f64) -> bool {
        t_s + 1e-9 >= self.next_sample_t_s
    }

    /// Records the sample of the newest state (once per tick) and moves the grid past it.
    pub fn record(&mut self, state: &WorldState, allocation: Allocation) {
        if self.last_tick.is_none_or(|last| state.tick > last) {
            self.last_tick = Some(state.tick);
            self.samples.push(Sample {
                t_s: state.t_s,
                tick: state.tick,
                allocation,
                collected: state.patches.iter().map(|p| p.collected).sum(),
                remaining: state.patches.iter().map(|p| p.remaining).sum(),
                switches: state.robots.iter().map(|r| r.switches).sum(),
                alive: state.robots.iter().filter(|r| r.alive).count() as u32,
            });
        }
        while self.next_sample_t_s <= state.t_s + 1e-9 {
            self.next_sample_t_s += self.sample_every_s;
        }
    }

    /// Records the sample of a state taken before the telemetry of the ticks before it
    /// came: its opinion counts are taken when it is handed out.
    pub fn record_unsettled(&mut self, state: &WorldState, allocation: Allocation) {
        let before = self.samples.len();
        self.record(state, allocation);
        if self.samples.len() > before {
            self.unsettled.insert(state.tick);
        }
    }

    /// The tick of the oldest sample whose opinion counts wait.
    pub fn oldest_unsettled(&self) -> Option<u64> {
        self.unsettled.first().copied()
    }

    /// Hands out the samples taken since the last call, up to the first one whose opinion
    /// counts still wait: a waiting sample of tick k is counted from `opinions` once the
    /// telemetry of the ticks before `settled_below` has come (k <= `settled_below`).
    pub fn drain(&mut self, settled_below: u64, opinions: &OpinionHistory) -> Vec<Sample> {
        self.settle(settled_below, opinions);
        let waiting = self.oldest_unsettled().map_or(self.samples.len(), |tick| {
            self.samples.partition_point(|s| s.tick < tick)
        });
        let kept = self.samples.split_off(waiting);
        std::mem::replace(&mut self.samples, kept)
    }

    /// Hands out every sample (the end of the run, or of this monitor), the waiting ones
    /// counted from the opinions that came.
    pub fn drain_all(&mut self, opinions: &OpinionHistory) -> Vec<Sample> {
        self.settle(u64::MAX, opinions);
        std::mem::take(&mut self.samples)
    }

    fn settle(&mut self, settled_below: u64, opinions: &OpinionHistory) {
        let waiting = self.unsettled.split_off(&settled_below.saturating_add(1));
        let settled = std::mem::replace(&mut self.unsettled, waiting);
        for s in &mut self.samples {
            if settled.contains(&s.tick) {
                let (positive, negative) = opinions.counts_before(s.tick);
                s.allocation.z_positive = positive;
                s.allocation.z_negative = negative;
            }
        }
    }

    /// How many samples are held, not yet handed out.
    pub fn held(&self) -> usize {
        self.samples.len()
    }
}
