//! The one-process reference run into a folder, as `nodswarm sim` writes it (the same
//! calls: `write_scenario`, the monitor's `Streams` for the streamed tables, `write` for
//! the rest; only the report and the summary on stdout are left out), and a finished
//! run's folder read back as bytes, its tables checked by the monitor's own reader.

use std::collections::BTreeMap;
use std::io::Read as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use nodswarm_lab::folder::{self, Resumes};
use nodswarm_monitor_files::{read_tables, Streams, MAX_TABLE_BYTES};
use pyo3::prelude::*;
use pyo3::types::PyBytes;

use crate::errors::usage;
use crate::scenario::Scenario;
use crate::watch::Watch;

/// The files of a run's folder that `read_run_files` hands back, the tables first.
pub const RUN_FILES: [&str; 7] = [
    "timeseries.csv",
    "trajectories.csv",
    "agents.csv",
    "trash.csv",
    "events.csv",
    "summary.json",
    "scenario.toml",
];

/// `--trajectory-every N` as `nodswarm sim` checks it: at least 1, and a multiple of the
/// scenario's `telemetry_every` (the ticks on which agents report their opinion).
fn check_trajectory_every(every: u64, telemetry_every: u32) -> PyResult<()> {
    if every == 0 {
        return Err(usage(
            "--trajectory-every 0: must be at least 1 (ticks between rows of trajectories.csv)",
        ));
    }
    let telemetry = u64::from(telemetry_every);
    if every % telemetry != 0 {
        return Err(usage(format!(
            "--trajectory-every {every}: must be a multiple of the scenario's \
             telemetry_every ({telemetry}), the ticks on which agents report their opinion"
        )));
    }
    Ok(())
}

/// Runs `scenario` to its end, writing the run's files into `out` as `nodswarm sim --out
/// OUT [--replace]` does (the folder created if missing; one holding results refused
/// unless `replace`, with the CLI's message), with the GIL released; Ctrl-C stops it
/// with `KeyboardInterrupt`. `progress(ticks_done, ticks_total)` is called about every
/// 0.1 s if given.
#[pyfunction]
#[pyo3(signature = (scenario, out, trajectory_every=5, progress=None, replace=false))]
pub fn simulate_into_folder(
    py: Python<'_>,
    scenario: &Scenario,
    out: PathBuf,
    trajectory_every: u64,
    progress: Option<Py<PyAny>>,
    replace: bool,
) -> PyResult<()> {
    check_trajectory_every(trajectory_every, scenario.inner.telemetry_every)?;
    let claim =
        folder::claim(&out, "--out", replace, Resumes::Never).map_err(crate::errors::to_py)?;
    let scenario = scenario.inner.clone();
    let mut watch = Watch::new(progress);
    let result = py.allow_threads(|| {
        claim.prepare()?;
        simulate(&scenario, claim.dir(), trajectory_every, &mut watch)
    });
    watch.outcome(result)
}

/// `nodswarm sim`'s files for `scenario` in `out`, `watch` polled after every tick.
fn simulate(
    scenario: &nodswarm_world_core::Scenario,
    out: &Path,
    trajectory_every: u64,
    watch: &mut Watch,
) -> anyhow::Result<()> {
    nodswarm_lab::run_files::write_scenario(out, scenario)?;
    let mut streams = Streams::create(out)?;
    let total = scenario.ticks();
    let mut ticks = 0u64;
    let (agg, wall) =
        nodswarm_lab::sim::simulate_into(scenario, 1.0, trajectory_every, |rows, _| {
            streams.append(&rows)?;
            ticks = (ticks + 1).min(total);
            watch.poll(ticks, total, false)?;
            Ok(())
        })?;
    streams.commit()?;
    let summary = agg.summary(wall).context("no state")?;
    nodswarm_monitor_files::write(out, &agg, &summary)?;
    watch.poll(total, total, true)?;
    Ok(())
}

/// The bytes of the regular file at `path`, at most `MAX_TABLE_BYTES`.
fn read_bounded(path: &Path) -> anyhow::Result<Vec<u8>> {
    let meta =
        std::fs::metadata(path).with_context(|| format!("cannot read {}", path.display()))?;
    anyhow::ensure!(
        meta.is_file(),
        "{} is not a regular file (a FIFO, a device or a folder)",
        path.display()
    );
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_TABLE_BYTES + 1).read_to_end(&mut bytes))
        .with_context(|| format!("cannot read {}", path.display()))?;
    anyhow::ensure!(
        bytes.len() as u64 <= MAX_TABLE_BYTES,
        "{} is longer than {MAX_TABLE_BYTES} bytes",
        path.display()
    );
    Ok(bytes)
}

/// The files of a finished run's folder (from `nodswarm run` or `sim`) as bytes, by
/// name: the five tables and `summary.json`, and `scenario.toml` when the folder has it.
/// The tables the report reads are checked with the monitor's own reader first, so a
/// folder that is not a run's is refused with the file and line that is wrong.
#[pyfunction]
pub fn read_run_files(py: Python<'_>, dir: PathBuf) -> PyResult<BTreeMap<String, Py<PyBytes>>> {
    let files = py.allow_threads(|| -> anyhow::Result<Vec<(String, Vec<u8>)>> {
        let summary = dir.join("summary.json");
        if !summary.is_file() {
            return Err(nodswarm_lab::UsageError(format!(
                "{} is not a run's output folder (no summary.json)",
                dir.display()
            ))
            .into());
        }
        read_tables(&dir)?;
        let mut files = Vec::new();
        for name in RUN_FILES {
            let path = dir.join(name);
            if name == "scenario.toml" && !path.exists() {
                continue;
            }
            files.push((name.to_owned(), read_bounded(&path)?));
        }
        Ok(files)
    });
    let files = files.map_err(crate::errors::to_py)?;
    Ok(files
        .into_iter()
        .map(|(name, bytes)| (name, PyBytes::new(py, &bytes).unbind()))
        .collect())
}
