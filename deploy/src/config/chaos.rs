//! `nodswarm chaos`, and the fault plan that `run --chaos` names: parsed, or drawn for
//! the run's agents and duration (`plan_bounds`).

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Result;
use nodswarm_lab::folder::{self, Claim, Resumes};
use nodswarm_lab::input::{read_bounded, UsageError};
use nodswarm_world_core::Scenario;

use super::shared::{check_lease, check_resume_grace, scenario_of};
use crate::chaos::{self, Fault};
use crate::cli::chaos::ChaosArgs;
use crate::cli::ScenarioArgs;

/// The chaos plan: `random:SEED` (a plan drawn from SEED for this scenario's agents,
/// duration and lease), the file named by --chaos if there is one, else the text itself.
pub(super) fn chaos_plan(
    plan: Option<&str>,
    scenario: &Scenario,
    agents_per_process: u32,
    lease_ms: u64,
) -> Result<Vec<Fault>> {
    let Some(plan) = plan else {
        return Ok(Vec::new());
    };
    if let Some(seed) = plan.strip_prefix("random:") {
        let seed: u64 = seed.trim().parse().map_err(|_| {
            UsageError(format!(
                "--chaos {plan}: expected random:SEED with SEED a whole number"
            ))
        })?;
        return Ok(chaos::random::draw(
            seed,
            plan_bounds(scenario, agents_per_process, lease_ms),
        ));
    }
    // Every inline fault has spaces (`kill agent 3 at 5s`); a word without one names a
    // file, and a missing file is said to be missing rather than parsed as a plan.
    let path = Path::new(plan);
    let text = if path.exists() || !plan.trim().contains(char::is_whitespace) {
        read_bounded(path).map_err(|why| UsageError(format!("--chaos {plan}: {why}")))?
    } else {
        plan.to_owned()
    };
    chaos::parse(&text).map_err(|e| UsageError(format!("--chaos: {e}")).into())
}

/// What a random plan for `scenario` with `agents_per_process` agents in each process
/// and the agents' lease `lease_ms` must fit.
pub(crate) fn plan_bounds(
    scenario: &Scenario,
    agents_per_process: u32,
    lease_ms: u64,
) -> chaos::random::Bounds {
    chaos::random::Bounds {
        agents: scenario.robots.count,
        agents_per_process,
        duration_s: scenario.duration_s,
        lease_ms,
    }
}

/// `nodswarm chaos`: seeds of random fault plans on one scenario.
#[derive(Debug)]
pub(crate) struct ChaosConfig {
    /// The scenario of every run, its duration set by `--ticks`.
    pub scenario: Scenario,
    /// The first seed and how many.
    pub first: u64,
    pub seeds: u64,
    pub lease_ms: u64,
    pub resume_grace_s: f64,
    /// Agents hosted by each agent process, at least 1 (`run --agents-per-process`).
    pub agents_per_process: u32,
    pub agent_state: bool,
    pub timeout: Duration,
    /// The campaign's folder; no results are in it yet, or `out_claim` removes them.
    pub out: PathBuf,
    pub out_claim: Claim,
}

impl ChaosConfig {
    pub fn from_args(args: ChaosArgs) -> Result<Self> {
        if !(1..=100_000).contains(&args.seeds) {
            return Err(UsageError(format!("--seeds {}: must be 1 to 100000", args.seeds)).into());
        }
        if args.first.checked_add(args.seeds).is_none() {
            return Err(UsageError(format!(
                "--first {}: the last seed would pass {}",
                args.first,
                u64::MAX
            ))
            .into());
        }
        if !(100..=10_000_000).contains(&args.ticks) {
            return Err(
                UsageError(format!("--ticks {}: must be 100 to 10000000", args.ticks)).into(),
            );
        }
        if !(1..=86_400).contains(&args.timeout_s) {
            return Err(UsageError(format!(
                "--timeout-s {}: must be 1 to 86400",
                args.timeout_s
            ))
            .into());
        }
        check_lease(args.lease.lease_ms)?;
        check_resume_grace(args.resume_grace_s)?;
        if args.agents_per_process == 0 {
            return Err(UsageError("--agents-per-process 0: must be 1 or more".into()).into());
        }
        let scenario = scenario_of(&ScenarioArgs {
            file: args.scenario,
            agents: Some(args.agents),
            keep_density: false,
            duration: None,
            seed: args.seed,
        })?;
        let duration_s = args.ticks as f64 * scenario.dt_s;
        let scenario = scenario.with_duration(duration_s);
        scenario
            .validate()
            .map_err(|e| UsageError(format!("scenario: {e} (from --ticks)")))?;
        let out = args.out.unwrap_or_else(|| {
            PathBuf::from(format!("out/chaos-{}", nodswarm_protocol::wall::now_s()))
        });
        let out_claim = folder::claim(&out, "--out", args.replace, Resumes::Never)?;
        Ok(Self {
            out_claim,
            scenario,
            first: args.first,
            seeds: args.seeds,
            lease_ms: args.lease.lease_ms,
            resume_grace_s: args.resume_grace_s,
            agents_per_process: args.agents_per_process,
            agent_state: args.agent_state,
            timeout: Duration::from_secs(args.timeout_s),
            out,
        })
    }
}
