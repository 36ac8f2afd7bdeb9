//! `rows-complete`: every tick of the grid of `timeseries.csv` and `trajectories.csv` has
//! its rows, none twice, unless a `lost` monitor gap holds it.

use nodswarm_monitor_core::gaps::GapKind;

use super::{Record, Violations};

/// Every tick of the rows' grid has its rows, or lies in a `lost` gap; no tick has them
/// twice. The grid is walked as the monitor walks it when it sees every tick.
pub(super) fn rows_complete(r: &Record, v: &mut Violations) {
    const R: &str = "rows-complete";
    let Some(grid) = r.summary.row_grid else {
        return;
    };
    let (total, dt_s) = (r.world.ticks_total, r.world.dt_s);
    let t_of = |tick: u64| tick as f64 * dt_s;
    let lost = |tick: u64| {
        let t = t_of(tick);
        r.summary
            .monitor_gaps
            .iter()
            .any(|g| g.kind == GapKind::Lost && g.from_t_s <= t + 1e-9 && t + 1e-9 < g.to_t_s)
    };
    let mut missing = Vec::new();
    let mut next_t_s = 0.0;
    let mut samples = r.sample_ticks.iter().peekable();
    for tick in 0..=total {
        let t = t_of(tick);
        if !(t + 1e-9 >= next_t_s || tick == total) {
            continue;
        }
        while next_t_s <= t + 1e-9 {
            next_t_s += grid.sample_every_s;
        }
        while samples.next_if(|&&s| s < tick).is_some() {}
        if samples.next_if(|&&s| s == tick).is_none() && !lost(tick) {
            missing.push(format!("timeseries.csv tick {tick} (t = {t} s)"));
        }
    }
    if let Some(w) = r.sample_ticks.windows(2).find(|w| w[1] <= w[0]) {
        v.push(
            R,
            format!("timeseries.csv has tick {} after tick {}", w[1], w[0]),
        );
    }
    let every = grid.trajectory_every_ticks.max(1);
    for tick in (0..total).step_by(every as usize).chain([total]) {
        let rows = r.trajectory_rows.get(&tick).copied().unwrap_or(0);
        if rows > r.summary.agents {
            v.push(
                R,
                format!(
                    "trajectories.csv has {rows} rows of tick {tick} for {} robots",
                    r.summary.agents
                ),
            );
        } else if rows < r.summary.agents && !lost(tick) {
            missing.push(format!(
                "trajectories.csv tick {tick} (t = {} s): {rows} of {} rows",
                t_of(tick),
                r.summary.agents
            ));
        }
    }
    if !missing.is_empty() {
        let shown: Vec<&str> = missing.iter().take(5).map(String::as_str).collect();
        v.push(
            R,
            format!(
                "{} grid ticks without their rows and in no lost monitor gap: {}{}",
                missing.len(),
                shown.join("; "),
                if missing.len() > shown.len() {
                    "; ..."
                } else {
                    ""
                }
            ),
        );
    }
}
