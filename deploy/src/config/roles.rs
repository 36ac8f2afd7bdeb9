//! `nodswarm world`, `nodswarm agent` and `nodswarm monitor`: one role each, its flags
//! checked into its configuration.

use std::ops::Range;
use std::path::PathBuf;

use anyhow::Result;
use nodswarm_lab::folder::{self, Claim, Resumes};
use nodswarm_lab::input::UsageError;
use nodswarm_protocol::keys::Keys;
use nodswarm_world_core::Scenario;

use super::shared::{check_lease, check_resume_grace, scenario_of, ClockConfig, HttpConfig};
use crate::cli::{AgentArgs, MonitorArgs, WorldArgs};
use crate::zenoh_cfg::{self, Role};

/// How a world starts: afresh from a scenario, or from a persisted run.
#[derive(Debug)]
pub(crate) enum WorldStart {
    Fresh {
        scenario: Box<Scenario>,
        /// The state folder, holding no world's state yet (or to be cleared first).
        state_dir: Option<Claim>,
    },
    Resume(PathBuf),
}

/// `nodswarm world`.
#[derive(Debug)]
pub(crate) struct WorldConfig {
    pub start: WorldStart,
    pub clock: ClockConfig,
    pub keys: Keys,
    pub zenoh: zenoh::Config,
    pub wait_monitor: bool,
    pub durable: bool,
    pub resume_grace_s: f64,
    pub await_fault_report: Option<u64>,
    pub inbox: Option<usize>,
    /// Where the realtime clock's tick lateness goes at the end (`--realtime-report`).
    pub realtime_report: Option<PathBuf>,
}

impl WorldConfig {
    pub fn from_args(args: WorldArgs) -> Result<Self> {
        let clock = ClockConfig::from_args(&args.clock)?;
        check_resume_grace(args.resume_grace_s)?;
        let persisted = args
            .state_dir
            .as_ref()
            .filter(|dir| args.resume_if_any && nodswarm_world_files::has_checkpoint(dir));
        let start = match (args.resume, persisted) {
            (Some(dir), _) => WorldStart::Resume(dir),
            (None, Some(dir)) => WorldStart::Resume(dir.clone()),
            (None, None) => {
                // A state folder with an event log but no checkpoint to go with it is an
                // earlier run's, not nothing: starting afresh would overwrite its log.
                let resumes = if args.resume_if_any {
                    Resumes::Other("but no checkpoint to resume from".into())
                } else {
                    Resumes::Never
                };
                let state_dir = match &args.state_dir {
                    Some(dir) => Some(folder::claim(dir, "--state-dir", args.replace, resumes)?),
                    None => None,
                };
                WorldStart::Fresh {
                    scenario: Box::new(scenario_of(&args.scenario)?),
                    state_dir,
                }
            }
        };
        Ok(Self {
            start,
            clock,
            keys: zenoh_cfg::keys(&args.zenoh)?,
            zenoh: zenoh_cfg::config(&args.zenoh, Role::World)?,
            wait_monitor: args.wait_monitor,
            durable: args.durable,
            resume_grace_s: args.resume_grace_s,
            await_fault_report: args.await_fault_report,
            inbox: args.inbox.map(|n| n as usize),
            realtime_report: args.realtime_report,
        })
    }
}

/// The robots of `agent --ids A..B`: A to B-1, half-open like a Rust range, not empty.
pub(super) fn parse_ids(text: &str) -> Result<Range<u32>> {
    let bad = |why: &str| {
        UsageError(format!(
            "--ids {text}: {why} (expected A..B, the robots A to B-1, with 0 <= A < B <= {})",
            u32::MAX
        ))
    };
    let Some((a, b)) = text.trim().split_once("..") else {
        return Err(bad("no `..`").into());
    };
    if b.starts_with('=') {
        return Err(bad("`..=` is not taken; the range is half-open").into());
    }
    let bound = |s: &str, which: &str| -> Result<u32> {
        s.trim()
            .parse::<u32>()
            .map_err(|_| bad(&format!("{which} `{s}` is not a whole number within u32")).into())
    };
    let (start, end) = (bound(a, "start")?, bound(b, "end")?);
    if start >= end {
        return Err(bad("the range is empty").into());
    }
    Ok(start..end)
}

/// `nodswarm agent`: one agent, or many in one process.
#[derive(Debug)]
pub(crate) struct AgentConfig {
    /// The robots this process drives (one for `--id N`), never empty.
    pub ids: Range<u32>,
    pub state_dir: Option<PathBuf>,
    pub null: bool,
    pub keys: Keys,
    pub zenoh: zenoh::Config,
}

impl AgentConfig {
    pub fn from_args(args: AgentArgs) -> Result<Self> {
        check_lease(args.lease_ms)?;
        let ids = match (args.id, &args.ids) {
            (Some(id), None) => match id.checked_add(1) {
                Some(end) => id..end,
                None => {
                    return Err(UsageError(format!("--id {id}: must be below {}", u32::MAX)).into())
                }
            },
            (None, Some(text)) => parse_ids(text)?,
            // clap refuses both and neither; a configuration never has them.
            _ => return Err(UsageError("give one of --id N and --ids A..B".into()).into()),
        };
        Ok(Self {
            ids,
            state_dir: args.state_dir,
            null: args.null,
            keys: zenoh_cfg::keys(&args.zenoh)?,
            zenoh: zenoh_cfg::config(
                &args.zenoh,
                Role::Agent {
                    lease_ms: args.lease_ms,
                },
            )?,
        })
    }
}

/// `nodswarm monitor`.
#[derive(Debug)]
pub(crate) struct MonitorConfig {
    pub out: PathBuf,
    pub sample_s: f64,
    pub trajectory_every: u64,
    pub resume: bool,
    pub http: Option<HttpConfig>,
    pub keys: Keys,
    pub zenoh: zenoh::Config,
}

impl MonitorConfig {
    pub fn from_args(args: MonitorArgs) -> Result<Self> {
        if !(args.sample_s.is_finite() && args.sample_s > 0.0) {
            return Err(UsageError(format!(
                "--sample-s {}: must be a number > 0",
                args.sample_s
            ))
            .into());
        }
        Ok(Self {
            keys: zenoh_cfg::keys(&args.zenoh)?,
            zenoh: zenoh_cfg::config(&args.zenoh, Role::Client)?,
            out: args.out,
            sample_s: args.sample_s,
            trajectory_every: args.trajectory_every,
            resume: args.resume,
            http: HttpConfig::from_args(&args.http)?,
        })
    }
}
