//! Each agent's recent opinions by tick, for the samples of `timeseries.csv` whose state
//! came before the telemetry of the ticks before it: the states a monitor takes from the
//! world's ring after its stall or restart. A sample of tick k counts each agent's newest
//! opinion before tick k (an agent's telemetry of tick k - 1 is published before its
//! command for that tick, so before the world can publish the state of tick k): what a
//! live state finds, and what `sim` counts. What no such count can need any more is
//! forgotten (`forget_before`), so what is held stays bounded however long the run.

use std::collections::BTreeMap;

use nodswarm_protocol::Telemetry;
use serde::{Deserialize, Serialize};

#[derive(Debug, Default, Clone, PartialEq, Serialize, Deserialize)]
pub struct OpinionHistory {
    /// By agent, z by tick: every tick from the floor of the last `forget_before` on, and
    /// the newest before it.
    by_agent: BTreeMap<u32, BTreeMap<u64, f64>>,
}

impl OpinionHistory {
    /// Records the opinion of one (checked) telemetry.
    pub fn on_telemetry(&mut self, t: &Telemetry) {
        self.by_agent
            .entry(t.agent)
            .or_default()
            .insert(t.tick, t.z);
    }

    /// How many agents' newest opinion before `tick` is positive, and how many negative
    /// (zero is neither), as `Aggregator::allocation` counts the newest opinions.
    pub fn counts_before(&self, tick: u64) -> (u32, u32) {
        let (mut positive, mut negative) = (0, 0);
        for z in self
            .by_agent
            .values()
            .filter_map(|ticks| ticks.range(..tick).next_back().map(|(_, z)| *z))
        {
            if z > 0.0 {
                positive += 1;
            } else if z < 0.0 {
                negative += 1;
            }
        }
        (positive, negative)
    }

    /// Forgets what no count before a tick at or after `floor` needs: of each agent's
    /// opinions before `floor`, only the newest is kept.
    pub fn forget_before(&mut self, floor: u64) {
        for ticks in self.by_agent.values_mut() {
            let kept = ticks.split_off(&floor);
            let newest_before = ticks.pop_last();
            *ticks = kept;
            if let Some((tick, z)) = newest_before {
                ticks.insert(tick, z);
            }
        }
    }

    /// How many opinions are held.
    pub fn held(&self) -> usize {
        self.by_agent.values().map(BTreeMap::len).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    fn telemetry(agent: u32, tick: u64, z: f64) -> Telemetry {
        Telemetry {
            agent,
            tick,
            t_s: tick as f64 * 0.5,
            z,
            b: 0.1,
            u: 1.3,
            q: 0.5,
            s: -1.0,
            target: None,
            waypoint: Vector2::zeros(),
            position: Vector2::zeros(),
            opinion_switches: 0,
        }
    }

    #[test]
    fn a_count_before_a_tick_takes_each_agents_newest_opinion_before_it() {
        let mut h = OpinionHistory::default();
        for (agent, tick, z) in [(0, 0, 0.5), (0, 5, -0.5), (1, 0, -0.2), (1, 5, 0.0)] {
            h.on_telemetry(&telemetry(agent, tick, z));
        }
        assert_eq!(h.counts_before(0), (0, 0), "nothing before tick 0");
        assert_eq!(h.counts_before(5), (1, 1), "tick 5 is not before tick 5");
        assert_eq!(h.counts_before(6), (0, 1), "z = 0 counts as neither");
    }

    #[test]
    fn forgetting_keeps_every_count_at_or_after_the_floor() {
        let mut h = OpinionHistory::default();
        for tick in 0..100 {
            let z = if tick % 3 == 0 { 1.0 } else { -1.0 };
            h.on_telemetry(&telemetry(0, tick, z));
            h.on_telemetry(&telemetry(1, tick, -z));
        }
        let before: Vec<_> = (60..=101).map(|k| h.counts_before(k)).collect();
        h.forget_before(60);
        let after: Vec<_> = (60..=101).map(|k| h.counts_before(k)).collect();
        assert_eq!(before, after);
        assert_eq!(h.held(), 2 * (40 + 1));
    }
}
