//! Memory of the run's processes, sampled once mid-run from `/proc` (Linux) into
//! `resources.json`. Best effort: a process that cannot be read is left out, a file that
//! cannot be written is a warning, never a failure of the run.

use std::path::Path;

use serde::Serialize;
use tracing::warn;

use super::proc::Procs;

/// Proportional and resident memory of one process.
#[derive(Debug, Clone, Copy, Serialize)]
struct Memory {
    pss_kib: u64,
    rss_kib: u64,
}

fn memory_of(pid: u32) -> Option<Memory> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/smaps_rollup")).ok()?;
    parse_smaps_rollup(&text)
}

fn parse_smaps_rollup(text: &str) -> Option<Memory> {
    let field = |name: &str| {
        text.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse().ok())
    };
    Some(Memory {
        pss_kib: field("Pss:")?,
        rss_kib: field("Rss:")?,
    })
}

/// The upper median (0 for none).
fn median(mut v: Vec<u64>) -> u64 {
    v.sort_unstable();
    v.get(v.len() / 2).copied().unwrap_or(0)
}

#[derive(Debug, Serialize)]
struct Resources {
    agents_sampled: usize,
    agent_pss_kib_median: u64,
    agent_rss_kib_median: u64,
    world: Option<Memory>,
    monitor: Option<Memory>,
    sampled_at_tick: u64,
}

/// Samples every process of `procs` now and writes `out/resources.json`.
pub(super) fn write(out: &Path, tick: u64, procs: &Procs) {
    let mems: Vec<Memory> = procs
        .agents
        .iter()
        .filter_map(|a| memory_of(a.pid))
        .collect();
    let r = Resources {
        agents_sampled: mems.len(),
        agent_pss_kib_median: median(mems.iter().map(|m| m.pss_kib).collect()),
        agent_rss_kib_median: median(mems.iter().map(|m| m.rss_kib).collect()),
        world: memory_of(procs.world.pid),
        monitor: memory_of(procs.monitor.pid),
        sampled_at_tick: tick,
    };
    let path = out.join("resources.json");
    match serde_json::to_vec_pretty(&r) {
        Ok(json) => {
            if let Err(e) = std::fs::write(&path, json) {
                warn!("cannot write {}: {e}", path.display());
            }
        }
        Err(e) => warn!("resources not serializable: {e}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_median_is_the_upper_middle_value_and_zero_for_none() {
        assert_eq!(median(vec![]), 0);
        assert_eq!(median(vec![5]), 5);
        assert_eq!(median(vec![9, 1, 5]), 5);
        assert_eq!(median(vec![4, 1, 3, 2]), 3);
    }

    #[test]
    fn pss_and_rss_are_read_from_smaps_rollup() {
        let text =
            "55d0c-7ffd [rollup]\nRss:                9216 kB\nPss:                4100 kB\n";
        let m = parse_smaps_rollup(text).expect("both fields");
        assert_eq!((m.pss_kib, m.rss_kib), (4100, 9216));
        assert!(parse_smaps_rollup("Rss: 1 kB\n").is_none());
    }
}
