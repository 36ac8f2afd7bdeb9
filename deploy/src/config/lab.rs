//! The lab's commands (`sim`, `sweep`, `analyze`, `experiment`): their flags into the
//! lab's own configurations (`nodswarm_lab`), which know no clap.

use std::path::{Path, PathBuf};

use anyhow::Result;
use nodswarm_lab::analyze::{Analysis, Diagram, DiagramParam, Model, SafetyFilter};
use nodswarm_lab::experiment::{Bifurcation, Experiment, Seeds};
use nodswarm_lab::folder::{self, Resumes};
use nodswarm_lab::input::UsageError;
use nodswarm_lab::sim::SimConfig;
use nodswarm_lab::sweep::spec::{self as sweep_spec, Shard};
use nodswarm_lab::sweep::SweepConfig;

use super::shared::{check_trajectory_every, out_dir, scenario_of};
use crate::cli;
use crate::cli::analyze::{AnalyzeCommand, ModelArgs};
use crate::cli::experiment::{ExperimentCommand, SeedArgs};
use crate::cli::sweep::SweepArgs;
use crate::cli::SimArgs;

/// `nodswarm sim`'s flags, checked.
pub(crate) fn sim_config(args: SimArgs) -> Result<SimConfig> {
    let scenario = scenario_of(&args.scenario)?;
    check_trajectory_every(args.trajectory_every, &scenario)?;
    let out = out_dir(args.out, &scenario, "-sim");
    Ok(SimConfig {
        out: folder::claim(&out, "--out", args.replace, Resumes::Never)?,
        scenario,
        trajectory_every: args.trajectory_every,
    })
}

/// `nodswarm sweep`'s flags, checked, with the spec planned.
pub(crate) fn sweep_config(mut args: SweepArgs) -> Result<SweepConfig> {
    if let Some(run_dir) = args.measure {
        return measure_config(run_dir, args.kill_at);
    }
    if let Some(t) = args.kill_at {
        return Err(UsageError(format!(
            "--kill-at: value {t} is a time for --measure RUN_DIR, which is not given"
        ))
        .into());
    }
    if !args.merge.is_empty() {
        return merge_config(args);
    }
    match args.spec.take() {
        Some(spec) => run_config(args, &spec),
        // clap asks for SPEC unless --merge, --report or --measure: this is --report.
        None => report_config(args),
    }
}

/// `sweep --measure RUN_DIR [--kill-at S]`: a run's output folder, and a time >= 0.
fn measure_config(run_dir: PathBuf, kill_at: Option<f64>) -> Result<SweepConfig> {
    if !run_dir.join("summary.json").is_file() {
        return Err(UsageError(format!(
            "--measure: {} is not a run's output folder (no summary.json)",
            run_dir.display()
        ))
        .into());
    }
    let kill_at_s = match kill_at {
        Some(t) if !(t.is_finite() && t >= 0.0) => {
            return Err(UsageError(format!(
                "--kill-at: value {t} must be a time in seconds of the run, >= 0"
            ))
            .into())
        }
        t => t,
    };
    Ok(SweepConfig::Measure { run_dir, kill_at_s })
}

/// `sweep --merge PART... --out DIR`: every part a sweep's results folder and none of
/// them the folder written into; the same sweep merged again into DIR is written again.
fn merge_config(args: SweepArgs) -> Result<SweepConfig> {
    let out = args
        .out
        .ok_or_else(|| UsageError("--merge: needs --out DIR for the joined table".into()))?;
    let mut fingerprint = None;
    for part in &args.merge {
        let Ok(m) = nodswarm_lab::sweep::table::manifest(part) else {
            return Err(UsageError(format!(
                "--merge: {} is not a sweep's results folder (no sweep.json)",
                part.display()
            ))
            .into());
        };
        // The folder written into must not be one read from: --replace would
        // empty it before it is read, and a merge over it loses the part.
        if same_folder(part, &out) {
            return Err(UsageError(format!(
                "--out {}: is one of the parts given to --merge; choose another folder",
                out.display()
            ))
            .into());
        }
        fingerprint.get_or_insert(m.fingerprint);
    }
    // The same sweep merged again is the same results, written again.
    let resumes = match nodswarm_lab::sweep::table::manifest(&out) {
        Ok(m) if Some(&m.fingerprint) == fingerprint.as_ref() && m.shard == Shard::WHOLE => {
            Resumes::Same
        }
        Ok(m) => Resumes::Other(format!(
            "of sweep {} (part {}/{})",
            m.fingerprint, m.shard.index, m.shard.count
        )),
        Err(_) => Resumes::Never,
    };
    Ok(SweepConfig::Merge {
        parts: args.merge,
        out: folder::claim(&out, "--out", args.replace, resumes)?,
        report: args.report,
    })
}

/// `sweep --report --out DIR` alone: a folder with a `runs.csv`, nothing replaced.
fn report_config(args: SweepArgs) -> Result<SweepConfig> {
    if args.replace {
        return Err(UsageError(
            "--replace: --report alone reports on the results in --out and replaces \
                 nothing; give SPEC or --merge to replace them"
                .into(),
        )
        .into());
    }
    let out = args
        .out
        .ok_or_else(|| UsageError("--report: needs --out DIR, a sweep's results folder".into()))?;
    if !out.join("runs.csv").is_file() {
        return Err(UsageError(format!("--report: {} holds no runs.csv", out.display())).into());
    }
    Ok(SweepConfig::Report { out })
}

/// `sweep SPEC`: the part, the jobs, the spec planned, and the results folder, which
/// resumes only the same part of the same sweep.
fn run_config(args: SweepArgs, spec: &Path) -> Result<SweepConfig> {
    let shard = match &args.shard {
        Some(text) => {
            Shard::parse(text).map_err(|e| UsageError(format!("--shard: value {text:?} {e}")))?
        }
        None => Shard::WHOLE,
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs = nodswarm_lab::sweep::check_jobs(args.jobs, cores)?;
    let plan = sweep_spec::load(spec)?;
    let out = args.out.unwrap_or_else(|| {
        let stem = spec
            .file_stem()
            .map_or("sweep".into(), |s| s.to_string_lossy().into_owned());
        PathBuf::from("out").join(format!("sweep-{stem}"))
    });
    // The same part of the same sweep resumes; anything else is another run's. A plan
    // only printed writes nothing.
    let resumes = if args.plan {
        Resumes::Same
    } else {
        nodswarm_lab::sweep::resumes(&plan, &out, shard)
    };
    let out = folder::claim(&out, "--out", args.replace, resumes)?;
    Ok(SweepConfig::Run {
        plan,
        out,
        shard,
        jobs,
        report: args.report,
        plan_only: args.plan,
    })
}

/// Whether `a` and `b` name one folder (both exist and resolve to the same path).
pub(super) fn same_folder(a: &Path, b: &Path) -> bool {
    match (std::fs::canonicalize(a), std::fs::canonicalize(b)) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

/// `analyze`'s flags as the lab's analysis; `Model::params` checks the values.
impl From<AnalyzeCommand> for Analysis {
    fn from(cmd: AnalyzeCommand) -> Self {
        match cmd {
            AnalyzeCommand::Thresholds(a) => Analysis::Thresholds(a.into()),
            AnalyzeCommand::Pitchfork(a) => Analysis::Pitchfork(a.into()),
            AnalyzeCommand::Diagram(a) => Analysis::Diagram(Diagram {
                model: a.model.into(),
                param: match a.param {
                    cli::analyze::DiagramParam::U => DiagramParam::U,
                    cli::analyze::DiagramParam::B => DiagramParam::B,
                    cli::analyze::DiagramParam::Kx => DiagramParam::Kx,
                },
                from: a.from,
                to: a.to,
                steps: a.steps,
            }),
            AnalyzeCommand::Sensitivity(a) => Analysis::Sensitivity(a.into()),
            AnalyzeCommand::SafetyFilter(a) => Analysis::SafetyFilter(SafetyFilter {
                scene: a.scene,
                json: a.json,
            }),
        }
    }
}

impl From<ModelArgs> for Model {
    fn from(a: ModelArgs) -> Self {
        let ModelArgs {
            d,
            u,
            b,
            kx,
            kz,
            k,
            sigma,
            rho,
            json,
            out,
        } = a;
        Model {
            d,
            u,
            b,
            kx,
            kz,
            k,
            sigma,
            rho,
            json,
            out,
        }
    }
}

/// `experiment`'s flags as the lab's experiment; `Seeds::base_scenario` checks them.
impl From<ExperimentCommand> for Experiment {
    fn from(cmd: ExperimentCommand) -> Self {
        let seeds = |a: SeedArgs| Seeds {
            scenario: a.scenario,
            seeds: a.seeds,
            json: a.json,
        };
        match cmd {
            ExperimentCommand::Fig5(a) => Experiment::Fig5(seeds(a)),
            ExperimentCommand::Fig6(a) => Experiment::Fig6(seeds(a)),
            ExperimentCommand::Fig6Bifurcation(a) => Experiment::Fig6Bifurcation(Bifurcation {
                kx_fast: a.kx_fast,
                kx_slow: a.kx_slow,
                u: a.u,
                rate: a.rate,
                seeds: a.seeds,
                json: a.json,
            }),
            ExperimentCommand::Declustering(a) => Experiment::Declustering(seeds(a)),
        }
    }
}
