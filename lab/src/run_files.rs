//! What `run` and `sim` both leave behind besides the monitor's files: the scenario as
//! run (`scenario.toml`) and the summary table on stdout; and how the commands write a
//! whole file (`write_atomic`). It reads no flags and starts nothing.

use std::path::Path;

use anyhow::{Context, Result};
use nodswarm_monitor_core::Summary;
use nodswarm_world_core::Scenario;

/// Writes `scenario.toml` into `out`, which must exist.
pub fn write_scenario(out: &Path, scenario: &Scenario) -> Result<()> {
    let text = toml::to_string(scenario).context("serializing the scenario")?;
    write_atomic(&out.join("scenario.toml"), text.as_bytes())
}

/// Writes `bytes` to `path` through a temporary file beside it (`path` with `.tmp`
/// added), renamed into place, so that a reader never sees half a file; a temporary file
/// that cannot be written whole (a full disk) is removed, and `path` keeps what it held.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    std::fs::write(&tmp, bytes)
        .and_then(|()| std::fs::rename(&tmp, path))
        .inspect_err(|_| {
            let _ = std::fs::remove_file(&tmp);
        })
        .with_context(|| format!("cannot write {}", path.display()))
}

/// Prints the allocation summary of a finished (or stopped) run.
pub fn print_summary(s: &Summary, out: &Path) {
    println!(
        "\nnodswarm: {} ticks, {:.1} s simulated in {:.1} s wall ({:.0} ticks/s){}",
        s.ticks,
        s.sim_time_s,
        s.wall.elapsed_s,
        s.wall.ticks_per_s,
        match (s.finished, s.interrupted_at_tick) {
            (true, _) => String::new(),
            (false, Some(tick)) => format!(" - NOT FINISHED: interrupted at tick {tick}"),
            (false, None) => " - NOT FINISHED".to_owned(),
        }
    );
    println!(
        "agents {} (alive at end {}), patch switches {}, deaths {}, missed commands {}\n",
        s.agents,
        s.agents_alive,
        s.switches_total,
        s.deaths.len(),
        s.missed_commands
    );
    println!(
        "{:<6} {:>14} {:>8} {:>6} {:>10} {:>10}",
        "patch", "agents at end", "initial", "added", "collected", "remaining"
    );
    for p in &s.patches {
        println!(
            "{:<6} {:>14} {:>8} {:>6} {:>10} {:>10}",
            p.id, p.agents_at_end, p.initial, p.added, p.collected, p.remaining
        );
    }
    let between = s.agents - s.patches.iter().map(|p| p.agents_at_end).sum::<u32>();
    println!(
        "{:<6} {:>14} {:>8} {:>6} {:>10} {:>10}",
        "total",
        format!("{} (+{between} between)", s.agents - between),
        s.trash_initial_total,
        s.trash_added_total,
        s.trash_collected_total,
        s.trash_remaining_total
    );
    for d in &s.deaths {
        println!("agent {} died at t = {:.2} s", d.agent, d.t_s);
    }
    println!("\nwrote {}", out.display());
}
