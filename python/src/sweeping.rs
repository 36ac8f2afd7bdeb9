//! `nodswarm sweep SPEC --out DIR [--jobs N] [--replace]`: the spec planned and the
//! folder claimed as the binary does (same checks, same messages), then the lab's sweep on
//! its own threads, with the GIL released; Ctrl-C lets the runs under way finish, starts
//! no other, and raises `KeyboardInterrupt` (the same sweep into the same folder resumes).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use nodswarm_lab::folder::{self, Resumes};
use nodswarm_lab::sweep::spec::{self as sweep_spec, Plan, Shard};
use nodswarm_lab::sweep::{table, SweepConfig};
use nodswarm_lab::UsageError;
use pyo3::prelude::*;

use crate::watch::{Watch, POLL_EVERY};

/// Runs at once per core at most, as `nodswarm sweep --jobs` allows.
const MAX_JOBS_PER_CORE: usize = 4;

/// `--jobs`, or one run per core; at least 1, at most `MAX_JOBS_PER_CORE` per core (the
/// binary's check and messages).
fn check_jobs(jobs: Option<usize>, cores: usize) -> anyhow::Result<usize> {
    let most = MAX_JOBS_PER_CORE * cores;
    match jobs {
        None => Ok(cores),
        Some(0) => Err(UsageError("--jobs: value 0 must be at least 1".into()).into()),
        Some(j) if j > most => Err(UsageError(format!(
            "--jobs: value {j} must be at most {most}, {MAX_JOBS_PER_CORE} runs at once per \
             core of the {cores} this machine has"
        ))
        .into()),
        Some(j) => Ok(j),
    }
}

/// Whether `out` may take this sweep: the same sweep resumes, another's is refused
/// unless `replace` (the binary's rule for `sweep SPEC --out DIR`).
fn resumes(plan: &Plan, out: &Path) -> Resumes {
    match table::manifest(out) {
        Ok(m) if m.fingerprint == plan.fingerprint && m.shard == Shard::WHOLE => Resumes::Same,
        Ok(m) if m.fingerprint == plan.fingerprint => Resumes::Other(format!(
            "part {}/{} of this sweep, not {}/{}",
            m.shard.index, m.shard.count, 1, 1
        )),
        Ok(m) => Resumes::Other(format!(
            "of another sweep (fingerprint {}, this one {})",
            m.fingerprint, plan.fingerprint
        )),
        Err(_) => Resumes::Never,
    }
}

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
    let jobs = check_jobs(jobs, cores)?;
    let plan = if is_text {
        sweep_spec::plan(spec, Path::new("."))
            .map_err(|e| UsageError(format!("sweep spec: {e:#}")))?
    } else {
        sweep_spec::load(Path::new(spec))?
    };
    let resumes = resumes(&plan, out);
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
#[pyfunction]
#[pyo3(signature = (spec, out, is_text=false, jobs=None, replace=false))]
pub fn sweep_into_folder(
    py: Python<'_>,
    spec: &str,
    out: PathBuf,
    is_text: bool,
    jobs: Option<usize>,
    replace: bool,
) -> PyResult<PathBuf> {
    let cfg = config(spec, is_text, &out, jobs, replace).map_err(crate::errors::to_py)?;
    let stop = AtomicBool::new(false);
    let mut watch = Watch::new(None);
    let result = py.allow_threads(|| {
        std::thread::scope(|s| {
            let sweep = s.spawn(|| nodswarm_lab::sweep::run_until(cfg, &stop));
            while !sweep.is_finished() {
                std::thread::sleep(POLL_EVERY);
                if watch.poll(0, 0, true).is_err() {
                    stop.store(true, Ordering::Relaxed);
                }
            }
            sweep
                .join()
                .unwrap_or_else(|_| Err(anyhow::anyhow!("the sweep's thread panicked")))
        })
    });
    watch.outcome(result)?;
    Ok(out.join(table::RUNS))
}
