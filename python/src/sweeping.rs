//! `nodswarm sweep SPEC --out DIR [--jobs N] [--replace]`: the spec planned and the
//! folder claimed as the binary does (same checks, same messages), then the lab's sweep on
//! its own threads, with the GIL released; Ctrl-C lets the runs under way finish, starts
//! no other, and raises `KeyboardInterrupt` (the same sweep into the same folder resumes).
//! The progress callback hears the runs done (those a resumed sweep found included) of
//! the runs in all.

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;

use nodswarm_lab::folder;
use nodswarm_lab::sweep::spec::{self as sweep_spec, Shard};
use nodswarm_lab::sweep::{table, Remote, SweepConfig};
use nodswarm_lab::UsageError;
use pyo3::prelude::*;

use crate::watch::{Watch, POLL_EVERY};

/// The sweep's configuration: `spec` is the spec file's path, or with `is_text` its text
/// (whose scenario path is relative to the working folder).
fn config(
    spec: &str,
    is_text: bool,
    out: &Path,
    jobs: Option<usize>,
    replace: bool,
) -> anyhow::Result<SweepConfig> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs = nodswarm_lab::sweep::check_jobs(jobs, cores)?;
    let plan = if is_text {
        sweep_spec::plan(spec, Path::new("."))
            .map_err(|e| UsageError(format!("sweep spec: {e:#}")))?
    } else {
        sweep_spec::load(Path::new(spec))?
    };
    let resumes = nodswarm_lab::sweep::resumes(&plan, out, Shard::WHOLE);
    Ok(SweepConfig::Run {
        out: folder::claim(out, "--out", replace, resumes)?,
        plan,
        shard: Shard::WHOLE,
        jobs,
        report: false,
        plan_only: false,
    })
}

/// Runs the sweep `spec` (a spec file's path, or with `is_text=True` its TOML text) into
/// the results folder `out`, as `nodswarm sweep SPEC --out OUT [--jobs JOBS]
/// [--replace]`; returns the path of its `runs.csv`. The GIL is released while it runs;
/// Ctrl-C raises `KeyboardInterrupt` once the runs under way have finished.
/// `progress(runs_done, runs_total)` is called about every 0.1 s if given.
#[pyfunction]
#[pyo3(signature = (spec, out, is_text=false, jobs=None, replace=false, progress=None))]
pub fn sweep_into_folder(
    py: Python<'_>,
    spec: &str,
    out: PathBuf,
    is_text: bool,
    jobs: Option<usize>,
    replace: bool,
    progress: Option<Py<PyAny>>,
) -> PyResult<PathBuf> {
    let cfg = config(spec, is_text, &out, jobs, replace).map_err(crate::errors::to_py)?;
    let remote = Remote::default();
    let mut watch = Watch::new(progress);
    let result = py.allow_threads(|| {
        std::thread::scope(|s| {
            let sweep = s.spawn(|| nodswarm_lab::sweep::run_until(cfg, &remote));
            while !sweep.is_finished() {
                std::thread::sleep(POLL_EVERY);
                let done = remote.done.load(Ordering::Relaxed) as u64;
                let total = remote.total.load(Ordering::Relaxed) as u64;
                if watch.poll(done, total, true).is_err() {
                    remote.stop.store(true, Ordering::Relaxed);
                }
            }
            // The last count, so that a bar ends full.
            let done = remote.done.load(Ordering::Relaxed) as u64;
            let total = remote.total.load(Ordering::Relaxed) as u64;
            let _ = watch.poll(done, total, true);
            sweep
                .join()
                .unwrap_or_else(|_| Err(anyhow::anyhow!("the sweep's thread panicked")))
        })
    });
    watch.outcome(result)?;
    Ok(out.join(table::RUNS))
}
