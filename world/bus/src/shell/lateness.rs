//! How late the realtime clock's ticks were (`TickLateness`). A realtime tick is scheduled
//! to end `dt_s` after the one before it (the first `dt_s` after the start); it ends when
//! the world takes each robot's latest command for it. Its lateness is how long after its
//! scheduled end that was: about the timer's wake-up when the world keeps up, and more
//! when the world fell behind (the tick before it ended past this one's schedule, which
//! the clock keeps rather than shifts, so that every later tick is late too until the
//! world has caught up). A tick is on time when its lateness is at most
//! `ON_TIME_FRACTION` of `dt_s`. Measured by the world's own clock; nothing of it enters
//! the world's state, its events or its trajectories, and the lockstep clock measures
//! none.

use std::time::Duration;

use hdrhistogram::Histogram;

/// A realtime tick is on time when the world took its commands at most this fraction of
/// `dt_s` after the tick's scheduled end (25 ms at 10 Hz, 8.3 ms at 30 Hz): a command
/// applied that late still acts within the period it was meant for, and the margin is
/// well above the timer's own wake-up (about 1 ms) on a loaded machine.
pub const ON_TIME_FRACTION: f64 = 0.25;

/// The upper edges, in milliseconds, of the histogram's buckets (`TickLateness::
/// histogram`); a last bucket holds the ticks later than the last edge.
const BUCKET_EDGES_MS: [f64; 11] = [
    0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0,
];

/// The most lateness the histogram tells apart (an hour); later ticks count at it.
const MAX_LATENESS_US: u64 = 3_600_000_000;

/// The lateness of every realtime tick of a run (since the world started or resumed).
#[derive(Debug, Clone)]
pub struct TickLateness {
    dt_s: f64,
    ticks: u64,
    late: u64,
    /// Lateness in microseconds, 3 significant figures.
    us: Histogram<u64>,
}

/// One bucket of the lateness histogram: the ticks whose lateness was above the bucket
/// before's edge and at most `up_to_ms` (`None`: above the last edge).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatenessBucket {
    pub up_to_ms: Option<f64>,
    pub ticks: u64,
}

impl TickLateness {
    /// No tick yet, for ticks of `dt_s` seconds.
    pub fn new(dt_s: f64) -> Self {
        Self {
            dt_s,
            ticks: 0,
            late: 0,
            us: Histogram::new_with_bounds(1, MAX_LATENESS_US, 3)
                .expect("constant bounds: 1 us to an hour, 3 significant figures"),
        }
    }

    /// The most a tick may be late and still be on time: `ON_TIME_FRACTION` of `dt_s`.
    pub fn on_time_within(&self) -> Duration {
        Duration::from_secs_f64(ON_TIME_FRACTION * self.dt_s)
    }

    /// Whether a tick this late is on time.
    pub fn is_on_time(&self, lateness: Duration) -> bool {
        lateness <= self.on_time_within()
    }

    /// One tick, whose commands were taken `lateness` after its scheduled end.
    pub fn record(&mut self, lateness: Duration) {
        self.ticks += 1;
        if !self.is_on_time(lateness) {
            self.late += 1;
        }
        let us = u64::try_from(lateness.as_micros()).unwrap_or(u64::MAX);
        self.us.saturating_record(us.min(MAX_LATENESS_US));
    }

    /// The length of a tick this was measured for.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// The ticks recorded.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// The ticks that were not on time.
    pub fn late_ticks(&self) -> u64 {
        self.late
    }

    /// The lateness at quantile `q` (0 to 1) in milliseconds (0 without a tick).
    pub fn quantile_ms(&self, q: f64) -> f64 {
        self.us.value_at_quantile(q) as f64 / 1000.0
    }

    /// The largest lateness in milliseconds (0 without a tick).
    pub fn max_ms(&self) -> f64 {
        self.us.max() as f64 / 1000.0
    }

    /// The ticks by lateness, in buckets up to 0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500 and
    /// 1 000 ms, and above (to the histogram's 3 significant figures at the edges).
    pub fn histogram(&self) -> Vec<LatenessBucket> {
        let mut buckets: Vec<LatenessBucket> = BUCKET_EDGES_MS
            .iter()
            .map(|edge| LatenessBucket {
                up_to_ms: Some(*edge),
                ticks: 0,
            })
            .chain([LatenessBucket {
                up_to_ms: None,
                ticks: 0,
            }])
            .collect();
        for v in self.us.iter_recorded() {
            let ms = v.value_iterated_to() as f64 / 1000.0;
            let i = BUCKET_EDGES_MS
                .iter()
                .position(|edge| ms <= *edge)
                .unwrap_or(BUCKET_EDGES_MS.len());
            buckets[i].ticks += v.count_at_value();
        }
        buckets
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(x: f64) -> Duration {
        Duration::from_secs_f64(x / 1000.0)
    }

    #[test]
    fn a_tick_at_its_schedule_is_on_time_and_one_past_a_quarter_of_dt_is_late() {
        // 10 Hz: on time within 0.25 * 100 ms = 25 ms.
        let mut l = TickLateness::new(0.1);
        assert_eq!(l.on_time_within(), ms(25.0));
        assert!(l.is_on_time(Duration::ZERO));
        assert!(l.is_on_time(ms(25.0)));
        assert!(!l.is_on_time(ms(25.1)));
        l.record(Duration::ZERO);
        l.record(ms(24.0));
        l.record(ms(26.0));
        assert_eq!((l.ticks(), l.late_ticks()), (3, 1));
        // 30 Hz: within 0.25 * 33.3 ms = 8.33 ms, so 10 ms is late there.
        let fast = TickLateness::new(1.0 / 30.0);
        assert!(fast.is_on_time(ms(8.3)) && !fast.is_on_time(ms(10.0)));
    }

    #[test]
    fn the_percentiles_and_the_histogram_count_every_tick_once() {
        let mut l = TickLateness::new(0.05);
        // 98 ticks 0.3 ms late, one 7 ms, one 1.5 s.
        for _ in 0..98 {
            l.record(ms(0.3));
        }
        l.record(ms(7.0));
        l.record(ms(1500.0));
        // Late beyond 12.5 ms (a quarter of 50 ms): only the 1.5 s one.
        assert_eq!((l.ticks(), l.late_ticks()), (100, 1));
        // The 99th of 100 sorted values is the 7 ms one; the 50th is 0.3 ms.
        assert!(
            (l.quantile_ms(0.99) - 7.0).abs() < 0.01,
            "{}",
            l.quantile_ms(0.99)
        );
        assert!((l.quantile_ms(0.5) - 0.3).abs() < 0.001);
        assert!((l.max_ms() - 1500.0).abs() < 2.0);
        let h = l.histogram();
        assert_eq!(h.len(), 12);
        assert_eq!(
            h[0],
            LatenessBucket {
                up_to_ms: Some(0.5),
                ticks: 98
            }
        );
        // 7 ms is in (5, 10]; 1.5 s above the last edge.
        assert_eq!(
            h[4],
            LatenessBucket {
                up_to_ms: Some(10.0),
                ticks: 1
            }
        );
        assert_eq!(
            h[11],
            LatenessBucket {
                up_to_ms: None,
                ticks: 1
            }
        );
        assert_eq!(h.iter().map(|b| b.ticks).sum::<u64>(), 100);
    }

    #[test]
    fn without_a_tick_every_figure_is_zero() {
        let l = TickLateness::new(0.1);
        assert_eq!((l.ticks(), l.late_ticks()), (0, 0));
        assert_eq!((l.quantile_ms(0.99), l.max_ms()), (0.0, 0.0));
        assert!(l.histogram().iter().all(|b| b.ticks == 0));
    }
}
