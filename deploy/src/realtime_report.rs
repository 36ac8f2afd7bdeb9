//! `realtime.json`: how late a realtime world's ticks were, as the world writes it in the
//! run's folder when its last tick is done (`world --realtime-report`, which `run
//! --realtime` passes) and `bench realtime` reads it. Only the realtime clock writes one:
//! a lockstep run's files are what they were. A world restarted by a chaos plan writes
//! its own, for the ticks since its restart, over its predecessor's.

use std::path::Path;

use anyhow::{Context, Result};
use nodswarm_world_bus::shell::{TickLateness, ON_TIME_FRACTION};
use serde::{Deserialize, Serialize};

/// The file's name in a run's folder.
pub(crate) const FILE: &str = "realtime.json";

/// The figures of `realtime.json`. A tick's lateness is how long after its scheduled end
/// the world took its commands; it is on time within `on_time_ms`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct RealtimeReport {
    /// The tick's length, `dt_s` of the scenario.
    pub dt_s: f64,
    /// The share of `dt_s` a tick may be late and still be on time.
    pub on_time_fraction: f64,
    /// `on_time_fraction` of `dt_s`, in milliseconds.
    pub on_time_ms: f64,
    /// The realtime ticks the world stepped (since it started or resumed).
    pub ticks: u64,
    /// Those that were not on time.
    pub late_ticks: u64,
    pub lateness_p50_ms: f64,
    pub lateness_p99_ms: f64,
    pub lateness_p999_ms: f64,
    pub lateness_max_ms: f64,
    /// The ticks by lateness: each bucket's upper edge (`None`: above the last) and count.
    pub histogram: Vec<Bucket>,
}

/// One bucket of the histogram.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub(crate) struct Bucket {
    pub up_to_ms: Option<f64>,
    pub ticks: u64,
}

impl RealtimeReport {
    /// The figures of the world's measurement.
    pub fn of(l: &TickLateness) -> Self {
        Self {
            dt_s: l.dt_s(),
            on_time_fraction: ON_TIME_FRACTION,
            on_time_ms: l.on_time_within().as_secs_f64() * 1000.0,
            ticks: l.ticks(),
            late_ticks: l.late_ticks(),
            lateness_p50_ms: l.quantile_ms(0.5),
            lateness_p99_ms: l.quantile_ms(0.99),
            lateness_p999_ms: l.quantile_ms(0.999),
            lateness_max_ms: l.max_ms(),
            histogram: l
                .histogram()
                .into_iter()
                .map(|b| Bucket {
                    up_to_ms: b.up_to_ms,
                    ticks: b.ticks,
                })
                .collect(),
        }
    }

    /// Writes the report to `path` (a file being replaced is never left half-written).
    pub fn write(&self, path: &Path) -> Result<()> {
        let json = serde_json::to_vec_pretty(self)?;
        let tmp = path.with_extension("json.tmp");
        std::fs::write(&tmp, json).with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
    }

    /// The report in `dir`.
    pub fn read(dir: &Path) -> Result<Self> {
        let path = dir.join(FILE);
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn the_report_says_how_many_ticks_were_late_and_reads_back_as_written() {
        // 10 Hz: on time within 25 ms; of 4 ticks, the 40 ms one is late.
        let mut l = TickLateness::new(0.1);
        for ms in [0, 1, 3, 40] {
            l.record(Duration::from_millis(ms));
        }
        let r = RealtimeReport::of(&l);
        assert_eq!((r.ticks, r.late_ticks), (4, 1));
        assert!((r.on_time_ms - 25.0).abs() < 1e-9);
        assert_eq!(r.on_time_fraction, 0.25);
        assert!((r.lateness_max_ms - 40.0).abs() < 0.05);
        assert_eq!(r.histogram.iter().map(|b| b.ticks).sum::<u64>(), 4);
        let tmp = tempfile::tempdir().expect("temp dir");
        r.write(&tmp.path().join(FILE)).expect("written");
        assert_eq!(RealtimeReport::read(tmp.path()).expect("read"), r);
    }

    #[test]
    fn only_a_realtime_world_takes_a_realtime_report() {
        use clap::Parser;
        let parse = |line: &[&str]| crate::cli::Cli::try_parse_from(line).map(|_| ());
        assert!(parse(&[
            "nodswarm",
            "world",
            "--realtime",
            "--realtime-report",
            "r.json"
        ])
        .is_ok());
        // A lockstep world measures no lateness: the flag alone is refused.
        let e = parse(&["nodswarm", "world", "--realtime-report", "r.json"]).expect_err("refused");
        assert!(e.to_string().contains("--realtime"), "{e}");
    }
}
