//! The swarm's Prometheus metrics. Everything the world counts is cumulative in its state,
//! so the values are set, not incremented: a collector (`Swarm`) encodes the latest values
//! at each scrape, as constant gauges and counters, and a restarted monitor reports the
//! same totals as the one before it. The tick duration is the one metric the monitor
//! measures itself, as a histogram of the wall time between two world states per tick.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use nodswarm_monitor_core::summary::WallClock;
use nodswarm_monitor_core::Aggregator;
use prometheus_client::encoding::{DescriptorEncoder, EncodeMetric};
use prometheus_client::metrics::counter::ConstCounter;
use prometheus_client::metrics::gauge::ConstGauge;
use prometheus_client::metrics::histogram::{exponential_buckets, Histogram};
use prometheus_client::metrics::MetricType;
use prometheus_client::registry::{Registry, Unit};

/// What `/metrics` answers with.
pub const CONTENT_TYPE: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

/// The latest values, as the last `Metrics::update` left them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Values {
    pub agents: u64,
    pub alive: u64,
    /// Robots in patch 1, patch 2 and between, by position.
    pub in_patch: [u64; 3],
    /// Robots whose latest opinion is positive, negative.
    pub by_opinion: [u64; 2],
    pub switches: u64,
    pub collected: [u64; 2],
    pub remaining: [u64; 2],
    pub tick: u64,
    pub ticks_total: u64,
    pub sim_time_s: f64,
    pub ticks_per_s: f64,
    pub finished: bool,
    /// Dropped inputs by kind (`summary.json`'s `dropped`).
    pub dropped: BTreeMap<String, u64>,
    pub deaths: u64,
    pub rejoins: u64,
    pub missed_commands: u64,
    /// Observations and commands the lossy links dropped (`[links]`; `summary.json`'s
    /// `observations_lost_total`, `commands_lost_total`).
    pub observations_lost: u64,
    pub commands_lost: u64,
    pub monitor_gaps: u64,
    pub monitor_gap_s: f64,
}

impl Values {
    /// The values of the aggregate now (none before the world's first state).
    pub fn of(agg: &Aggregator, ticks_per_s: f64) -> Option<Self> {
        let stats = agg.stats(ticks_per_s)?;
        let summary = agg.summary(WallClock::default())?;
        let a = stats.allocation;
        Some(Values {
            agents: u64::from(stats.agents),
            alive: u64::from(stats.agents_alive),
            in_patch: [a.patch1, a.patch2, a.between].map(u64::from),
            by_opinion: [a.z_positive, a.z_negative].map(u64::from),
            switches: stats.switches_total,
            collected: stats.collected,
            remaining: stats.remaining,
            tick: stats.tick,
            ticks_total: stats.ticks_total,
            sim_time_s: stats.t_s,
            ticks_per_s,
            finished: stats.finished,
            dropped: summary.dropped,
            deaths: summary.deaths.len() as u64,
            rejoins: summary.rejoins,
            missed_commands: summary.missed_commands,
            observations_lost: summary.observations_lost_total,
            commands_lost: summary.commands_lost_total,
            monitor_gaps: summary.monitor_gaps.len() as u64,
            monitor_gap_s: gap_seconds(&summary.monitor_gaps),
        })
    }
}

/// The simulated time `gaps` cover. Folded from +0: Rust's sum of no f64 is -0 (the
/// identity of IEEE 754 addition), which the text format would show as `-0.0`.
fn gap_seconds(gaps: &[nodswarm_monitor_core::gaps::Gap]) -> f64 {
    gaps.iter()
        .fold(0.0, |total, g| total + (g.to_t_s - g.from_t_s))
}

/// The registry and the values its collector reads.
#[derive(Debug)]
pub struct Metrics {
    registry: Registry,
    values: Arc<Mutex<Option<Values>>>,
    tick_duration: Histogram,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    pub fn new() -> Self {
        let mut registry = Registry::with_prefix("nodswarm");
        let values = Arc::new(Mutex::new(None));
        registry.register_collector(Box::new(Swarm(values.clone())));
        // 100 us to 6.5 s: a lockstep tick of a few agents to a stalled world.
        let tick_duration = Histogram::new(exponential_buckets(1e-4, 2.0, 17));
        registry.register_with_unit(
            "tick_duration",
            "Wall time per tick between two world states the monitor received",
            Unit::Seconds,
            tick_duration.clone(),
        );
        Metrics {
            registry,
            values,
            tick_duration,
        }
    }

    pub fn update(&self, v: Values) {
        *lock(&self.values) = Some(v);
    }

    /// `seconds` of wall time per tick over `ticks` ticks (each tick counted once).
    pub fn observe_ticks(&self, seconds_per_tick: f64, ticks: u64) {
        for _ in 0..ticks.min(1000) {
            self.tick_duration.observe(seconds_per_tick);
        }
    }

    /// The OpenMetrics text format, which Prometheus scrapes (`CONTENT_TYPE`).
    pub fn render(&self) -> String {
        let mut out = String::new();
        // Writing to a String cannot fail.
        let _ = prometheus_client::encoding::text::encode(&mut out, &self.registry);
        out
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[derive(Debug)]
struct Swarm(Arc<Mutex<Option<Values>>>);

type Labels = Vec<(&'static str, String)>;

/// One metric family: name, help, unit, type and its samples (labels, value).
struct Family {
    name: &'static str,
    help: &'static str,
    unit: Option<Unit>,
    counter: bool,
    samples: Vec<(Labels, f64)>,
}

fn one(name: &'static str, help: &'static str, counter: bool, v: f64) -> Family {
    Family {
        name,
        help,
        unit: None,
        counter,
        samples: vec![(Vec::new(), v)],
    }
}

fn by_patch(name: &'static str, help: &'static str, counter: bool, v: [u64; 2]) -> Family {
    Family {
        name,
        help,
        unit: None,
        counter,
        samples: (0..2)
            .map(|i| (vec![("patch", (i + 1).to_string())], v[i] as f64))
            .collect(),
    }
}

fn families(v: &Values) -> Vec<Family> {
    let mut f = vec![
        one("agents", "Robots in the run", false, v.agents as f64),
        one(
            "agents_alive",
            "Robots whose agent is alive",
            false,
            v.alive as f64,
        ),
        Family {
            name: "agents_in_patch",
            help: "Robots by where they are: patch 1, patch 2, or between (patch=\"none\")",
            unit: None,
            counter: false,
            samples: ["1", "2", "none"]
                .iter()
                .zip(v.in_patch)
                .map(|(p, n)| (vec![("patch", (*p).to_owned())], n as f64))
                .collect(),
        },
        Family {
            name: "agents_by_opinion",
            help: "Robots by the sign of their latest opinion z (positive: patch 1)",
            unit: None,
            counter: false,
            samples: ["positive", "negative"]
                .iter()
                .zip(v.by_opinion)
                .map(|(s, n)| (vec![("sign", (*s).to_owned())], n as f64))
                .collect(),
        },
        one(
            "patch_switches",
            "Entries of robots into the patch other than the one they visited last",
            true,
            v.switches as f64,
        ),
        by_patch(
            "trash_collected",
            "Pieces of trash picked up",
            true,
            v.collected,
        ),
        by_patch(
            "trash_remaining",
            "Pieces of trash on the ground",
            false,
            v.remaining,
        ),
        one(
            "tick",
            "Ticks the world has completed",
            false,
            v.tick as f64,
        ),
        one(
            "run_ticks",
            "Ticks in the whole run",
            false,
            v.ticks_total as f64,
        ),
        Family {
            name: "sim_time",
            help: "Simulated time of the world's latest state",
            unit: Some(Unit::Seconds),
            counter: false,
            samples: vec![(Vec::new(), v.sim_time_s)],
        },
        one(
            "ticks_per_second",
            "Ticks per wall second over the last second",
            false,
            v.ticks_per_s,
        ),
        one(
            "run_finished",
            "1 once the run has ended",
            false,
            f64::from(u8::from(v.finished)),
        ),
        Family {
            name: "dropped_inputs",
            help: "Inputs the world or the monitor dropped, by kind",
            unit: None,
            counter: true,
            samples: v
                .dropped
                .iter()
                .map(|(k, n)| (vec![("kind", k.clone())], *n as f64))
                .collect(),
        },
        one("deaths", "Agents declared dead", true, v.deaths as f64),
        one(
            "rejoins",
            "Agents that joined again after a death",
            true,
            v.rejoins as f64,
        ),
        one(
            "missed_commands",
            "Commands of live agents that missed the tick's deadline",
            true,
            v.missed_commands as f64,
        ),
        one(
            "observations_lost",
            "Observations the lossy links ([links]) dropped on their way to the agents",
            true,
            v.observations_lost as f64,
        ),
        one(
            "commands_lost",
            "Commands the lossy links ([links]) dropped on their way to the world",
            true,
            v.commands_lost as f64,
        ),
        one(
            "monitor_gaps",
            "Stretches of the run a restarted monitor did not see",
            true,
            v.monitor_gaps as f64,
        ),
    ];
    f.push(Family {
        name: "monitor_gap",
        help: "Simulated time a restarted monitor did not see",
        unit: Some(Unit::Seconds),
        counter: true,
        samples: vec![(Vec::new(), v.monitor_gap_s)],
    });
    f
}

impl prometheus_client::collector::Collector for Swarm {
    fn encode(&self, mut encoder: DescriptorEncoder) -> Result<(), std::fmt::Error> {
        let Some(values) = lock(&self.0).clone() else {
            return Ok(()); // nothing before the world's first state
        };
        for fam in families(&values) {
            let kind = if fam.counter {
                MetricType::Counter
            } else {
                MetricType::Gauge
            };
            let mut metric =
                encoder.encode_descriptor(fam.name, fam.help, fam.unit.as_ref(), kind)?;
            for (labels, v) in &fam.samples {
                let sample = metric.encode_family(labels)?;
                // No count or level of the swarm is negative: -0 is written as 0.
                let v = &(*v + 0.0);
                if fam.counter {
                    ConstCounter::new(*v).encode(sample)?;
                } else {
                    ConstGauge::new(*v).encode(sample)?;
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values() -> Values {
        Values {
            agents: 12,
            alive: 11,
            in_patch: [7, 4, 1],
            by_opinion: [8, 3],
            switches: 5,
            collected: [30, 4],
            remaining: [20, 6],
            tick: 400,
            ticks_total: 2000,
            sim_time_s: 20.0,
            ticks_per_s: 950.5,
            finished: false,
            dropped: [("stale_tick".to_owned(), 2), ("malformed".to_owned(), 0)]
                .into_iter()
                .collect(),
            deaths: 1,
            rejoins: 0,
            missed_commands: 3,
            observations_lost: 7,
            commands_lost: 9,
            monitor_gaps: 1,
            monitor_gap_s: 1.5,
        }
    }

    /// The sample lines, `name{labels} value`, without comments.
    fn samples(text: &str) -> BTreeMap<String, f64> {
        text.lines()
            .filter(|l| !l.starts_with('#') && !l.is_empty())
            .map(|l| {
                let (k, v) = l.rsplit_once(' ').expect("`name value`");
                (k.to_owned(), v.parse().expect("a number"))
            })
            .collect()
    }

    #[test]
    fn metrics_follow_prometheus_names_and_carry_the_values_set() {
        let m = Metrics::new();
        assert!(
            samples(&m.render())
                .keys()
                .all(|k| k.starts_with("nodswarm_tick_duration")),
            "nothing but the histogram before a state"
        );
        m.update(values());
        m.observe_ticks(0.002, 3);
        let text = m.render();
        let s = samples(&text);
        assert_eq!(s["nodswarm_agents_alive"], 11.0);
        assert_eq!(s["nodswarm_agents_in_patch{patch=\"none\"}"], 1.0);
        assert_eq!(s["nodswarm_agents_by_opinion{sign=\"negative\"}"], 3.0);
        assert_eq!(s["nodswarm_trash_collected_total{patch=\"1\"}"], 30.0);
        assert_eq!(s["nodswarm_trash_remaining{patch=\"2\"}"], 6.0);
        assert_eq!(s["nodswarm_dropped_inputs_total{kind=\"stale_tick\"}"], 2.0);
        assert_eq!(s["nodswarm_monitor_gap_seconds_total"], 1.5);
        assert_eq!(s["nodswarm_observations_lost_total"], 7.0);
        assert_eq!(s["nodswarm_commands_lost_total"], 9.0);
        assert_eq!(s["nodswarm_sim_time_seconds"], 20.0);
        assert_eq!(s["nodswarm_tick_duration_seconds_count"], 3.0);
        assert!((s["nodswarm_tick_duration_seconds_sum"] - 0.006).abs() < 1e-12);
        assert!(text.contains("# TYPE nodswarm_deaths counter"), "{text}");
        assert!(text.contains("# TYPE nodswarm_agents gauge"), "{text}");
    }

    #[test]
    fn a_run_without_monitor_gaps_shows_zero_gap_seconds_not_minus_zero() {
        // What `Values::of` sums for a summary with no gaps.
        let none: [nodswarm_monitor_core::gaps::Gap; 0] = [];
        let m = Metrics::new();
        m.update(Values {
            monitor_gaps: 0,
            monitor_gap_s: gap_seconds(&none),
            ..values()
        });
        let text = m.render();
        let line = text
            .lines()
            .find(|l| l.starts_with("nodswarm_monitor_gap_seconds_total "))
            .expect("the gap counter");
        assert_eq!(line, "nodswarm_monitor_gap_seconds_total 0.0", "{text}");
        assert!(
            !text
                .lines()
                .any(|l| !l.starts_with('#') && l.contains(" -")),
            "a negative sample: {text}"
        );
    }
}
