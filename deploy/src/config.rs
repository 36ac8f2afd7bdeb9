//! Raw flags (`cli`) to a typed, validated configuration, once per command, before any
//! process or session starts: `RunConfig::from_args(RunArgs)` and the same for the world,
//! an agent, the monitor, `sim` and `chaos`. Every check of these commands' flags and of the
//! scenario is here, each failure a `UsageError` naming the flag or field (exit code 2);
//! a refused command has written nothing. It reads what the flags name (scenario, chaos
//! plan, secure manifest) but writes nothing and starts nothing; downstream code takes
//! only these configurations, never the clap structs. (Opening the world's state folder
//! is the world role's first step, not a check: its errors name `--resume` or
//! `--state-dir`. The offline commands, `analyze`, `experiment`, `bench` and `secure`,
//! check their few flags where they start; the model parameters of `analyze` and the base
//! scenario of `experiment` are checked here.)

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result};
use nodswarm_agent_core::analysis::Params;
use nodswarm_protocol::keys::{Keys, RunName};
use nodswarm_world_bus::shell::Clock;
use nodswarm_world_core::{Scenario, ScenarioError};

use crate::chaos::{self, Action, Fault, Process, Target};
use crate::cli::analyze::ModelArgs;
use crate::cli::chaos::ChaosArgs;
use crate::cli::experiment::SeedArgs;
use crate::cli::sweep::SweepArgs;
use crate::cli::{
    AgentArgs, ClockArgs, HttpArgs, MonitorArgs, RunArgs, ScenarioArgs, SimArgs, ViewArgs,
    WorldArgs,
};
use crate::error::UsageError;
use crate::folder::{self, Claim, Resumes};
use crate::sweep::spec::{self as sweep_spec, Plan, Shard};
use crate::zenoh_cfg::{self, Role};

/// The most a scenario file, a chaos plan, a sweep spec or a Zenoh configuration may
/// hold (a run's own files have their own bound, `outputs::MAX_TABLE_BYTES`): the largest
/// shipped scenario is under 10 KiB, and a file past this is not one (`/dev/zero`, a log
/// named by mistake), which must be refused before it is read into memory.
pub(crate) const MAX_INPUT_BYTES: u64 = 1 << 20;

/// The text of the file at `path`, read only up to `MAX_INPUT_BYTES`: the reason in words
/// when it cannot be read, is not a regular file, is longer, or is not UTF-8.
pub(crate) fn read_bounded(path: &Path) -> std::result::Result<String, String> {
    read_at_most(path, MAX_INPUT_BYTES)
}

/// The text of the regular file at `path`, at most `max` bytes. A FIFO or a device is
/// refused before it is opened (opening a FIFO waits for a writer; a device may never
/// end), and the read stops at `max` whatever the file's length says (it may grow).
pub(crate) fn read_at_most(path: &Path, max: u64) -> std::result::Result<String, String> {
    use std::io::Read as _;
    let cannot = |e: std::io::Error| format!("cannot read {}: {e}", path.display());
    let meta = std::fs::metadata(path).map_err(cannot)?;
    let longer = || {
        format!(
            "{} is longer than {max} bytes, the most such a file may hold",
            path.display()
        )
    };
    if !meta.is_file() {
        return Err(format!(
            "{} is not a regular file (a FIFO, a device or a folder)",
            path.display()
        ));
    }
    if meta.len() > max {
        return Err(longer());
    }
    let file = std::fs::File::open(path).map_err(cannot)?;
    let mut bytes = Vec::new();
    file.take(max + 1).read_to_end(&mut bytes).map_err(cannot)?;
    if bytes.len() as u64 > max {
        return Err(longer());
    }
    String::from_utf8(bytes).map_err(|_| format!("{} is not UTF-8 text", path.display()))
}

/// The scenario in the file at `path`, validated. A refusal that has a line names the
/// file too: the line is of that file.
pub(crate) fn read_scenario(path: &Path) -> Result<Scenario> {
    let text = read_bounded(path)
        .map_err(|why| UsageError(format!("scenario: cannot use scenario file: {why}")))?;
    Ok(Scenario::from_toml(&text).map_err(|e| {
        let file = path.display();
        UsageError(match e {
            ScenarioError::Refused {
                field,
                reason,
                line: Some(line),
            } => format!("scenario: {field}: {reason} ({file}, line {line})"),
            ScenarioError::Parse(why) => format!("scenario: {file} is not valid TOML: {why}"),
            e => format!("scenario: {e}"),
        })
    })?)
}

/// The scenario with the flags applied, validated as a whole; a bad value that came from
/// a flag names the flag too.
fn scenario_of(args: &ScenarioArgs) -> Result<Scenario> {
    let mut s = match &args.scenario {
        Some(path) => read_scenario(path)?,
        None => Scenario::default_scenario(),
    };
    if let Some(n) = args.agents {
        if args.keep_density {
            s = s
                .at_density(n)
                .map_err(|e| UsageError(format!("scenario: {e} (from --agents --keep-density)")))?;
        } else {
            s.robots.count = n;
        }
    }
    if let Some(d) = args.duration {
        s = s.with_duration(d);
    }
    if let Some(seed) = args.seed {
        s.seed = seed;
    }
    s.validate().map_err(|e| {
        let flag = match &e {
            ScenarioError::Invalid { field, .. } => match field.as_str() {
                "robots.count" if args.agents.is_some() => " (from --agents)",
                "duration_s" if args.duration.is_some() => " (from --duration)",
                _ => "",
            },
            _ => "",
        };
        UsageError(format!("scenario: {e}{flag}"))
    })?;
    Ok(s)
}

/// The output folder: `--out`, or `out/<scenario>-seed<seed>[-<tag>]-<unix time>`.
fn out_dir(out: Option<PathBuf>, scenario: &Scenario, tag: &str) -> PathBuf {
    out.unwrap_or_else(|| {
        let stamp = nodswarm_protocol::wall::now_s();
        PathBuf::from(format!(
            "out/{}-seed{}{tag}-{stamp}",
            scenario.name, scenario.seed
        ))
    })
}

fn check_resume_grace(s: f64) -> Result<()> {
    if !(s.is_finite() && s > 0.0 && s <= 3600.0) {
        return Err(UsageError(format!(
            "--resume-grace-s {s}: must be a number in (0, 3600]"
        ))
        .into());
    }
    Ok(())
}

fn check_lease(lease_ms: u64) -> Result<()> {
    if !(100..=600_000).contains(&lease_ms) {
        return Err(UsageError(format!("--lease-ms {lease_ms}: must be 100 to 600000")).into());
    }
    Ok(())
}

/// How the world keeps time, checked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ClockConfig {
    pub realtime: bool,
    pub deadline_ms: u64,
    pub join_timeout_s: f64,
}

impl ClockConfig {
    fn from_args(args: &ClockArgs) -> Result<Self> {
        if args.deadline_ms == 0 || args.deadline_ms > 600_000 {
            return Err(UsageError(format!(
                "--deadline-ms {}: must be 1 to 600000",
                args.deadline_ms
            ))
            .into());
        }
        if !(args.join_timeout_s.is_finite() && args.join_timeout_s > 0.0) {
            return Err(UsageError(format!(
                "--join-timeout-s {}: must be a number > 0",
                args.join_timeout_s
            ))
            .into());
        }
        Ok(Self {
            realtime: args.realtime,
            deadline_ms: args.deadline_ms,
            join_timeout_s: args.join_timeout_s,
        })
    }

    /// The world shell's clock: realtime, or lockstep with its command deadline.
    pub fn world_clock(&self) -> Clock {
        if self.realtime {
            Clock::Realtime { max_age_ticks: 5 }
        } else {
            let deadline = Duration::from_millis(self.deadline_ms);
            Clock::Lockstep {
                deadline,
                resend: (deadline / 4).max(Duration::from_millis(50)),
            }
        }
    }
}

/// The chaos plan: `random:SEED` (a plan drawn from SEED for this scenario's agents,
/// duration and lease), the file named by --chaos if there is one, else the text itself.
fn chaos_plan(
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

/// The `secure init` folder, resolved, if it has users for every agent of the run.
fn secure_dir(dir: &Path, agents: u32) -> Result<PathBuf> {
    let m = crate::secure::layout::manifest(dir)?;
    if m.agents < agents {
        return Err(UsageError(format!(
            "--secure {}: has users for {} agents, the run needs {agents}",
            dir.display(),
            m.agents,
        ))
        .into());
    }
    std::fs::canonicalize(dir).context("resolving --secure")
}

/// `--run`, or a name derived from the scenario, this process and the time.
fn run_name(run: Option<String>, scenario: &Scenario, stamp: u64) -> Result<RunName> {
    let name = run.unwrap_or_else(|| {
        let base: String = scenario
            .name
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
            .take(32)
            .collect();
        format!("{base}-{}-{stamp}", std::process::id())
    });
    Ok(RunName::new(&name).map_err(|e| UsageError(format!("--run: {e}")))?)
}

/// Robots `0..agents` in consecutive ranges of `per` (the last one shorter when `per`
/// does not divide `agents`): ceil(agents / per) ranges, none empty.
pub(crate) fn split_ids(agents: u32, per: u32) -> Vec<Range<u32>> {
    let per = per.max(1);
    (0..agents.div_ceil(per))
        .map(|i| {
            let start = i * per;
            start..start.saturating_add(per).min(agents)
        })
        .collect()
}

/// `nodswarm run`: one swarm on this machine.
#[derive(Debug)]
pub(crate) struct RunConfig {
    /// The scenario as run, flags applied.
    pub scenario: Scenario,
    pub clock: ClockConfig,
    /// The run's folder; no results are in it yet, or `out_claim` removes them.
    pub out: PathBuf,
    pub out_claim: Claim,
    pub run_name: RunName,
    pub lease_ms: u64,
    /// Agents hosted by each agent process, at least 1.
    pub agents_per_process: u32,
    /// Agent processes starting at once (0: no limit).
    pub launch_window: usize,
    /// Niceness added to every agent process.
    pub agent_nice: i32,
    /// Null agents: the bus's floor, robots standing still.
    pub null_agents: bool,
    pub quiet: bool,
    pub trajectory_every: u64,
    /// The chaos plan, in order of time, checked against the scenario.
    pub faults: Vec<Fault>,
    pub agent_state: bool,
    pub durable: bool,
    /// Whether the world keeps a checkpoint (no `--no-checkpoint`).
    pub checkpoint: bool,
    pub resume_grace_s: f64,
    /// The `secure init` folder, canonical.
    pub secure: Option<PathBuf>,
    /// Where the monitor serves metrics and the live view (`--http`).
    pub http: Option<HttpConfig>,
}

impl RunConfig {
    pub fn from_args(args: RunArgs) -> Result<Self> {
        let scenario = scenario_of(&args.scenario)?;
        check_trajectory_every(args.trajectory_every, &scenario)?;
        let clock = ClockConfig::from_args(&args.clock)?;
        check_lease(args.lease_ms)?;
        check_resume_grace(args.resume_grace_s)?;
        if args.agents_per_process == 0 {
            return Err(UsageError("--agents-per-process 0: must be 1 or more".into()).into());
        }
        if args.agents_per_process > 1 && args.secure.is_some() {
            // `secure init` makes one user per agent, allowed that agent's keys only: one
            // session cannot be several users.
            return Err(UsageError(
                "--agents-per-process: above 1 is not supported with --secure, whose \
                 users each hold one agent's keys"
                    .into(),
            )
            .into());
        }
        let faults = chaos_plan(
            args.chaos.as_deref(),
            &scenario,
            args.agents_per_process,
            args.lease_ms,
        )?;
        let secure = match &args.secure {
            Some(dir) => Some(secure_dir(dir, scenario.robots.count)?),
            None => None,
        };
        chaos::check(&faults, scenario.robots.count, scenario.duration_s)
            .map_err(|e| UsageError(format!("--chaos: {e}")))?;
        let stamp = nodswarm_protocol::wall::now_s();
        let out = out_dir(args.out, &scenario, "");
        if args.no_checkpoint
            && faults
                .iter()
                .any(|f| f.target == Target::One(Process::World) && f.action == Action::Kill)
        {
            return Err(UsageError(
                "--chaos: killing the world needs its checkpoint; drop --no-checkpoint".into(),
            )
            .into());
        }
        let out_claim = folder::claim(&out, "--out", args.replace, Resumes::Never)?;
        let run_name = run_name(args.run, &scenario, stamp)?;
        Ok(Self {
            scenario,
            clock,
            out,
            out_claim,
            run_name,
            lease_ms: args.lease_ms,
            agents_per_process: args.agents_per_process,
            launch_window: args.launch_window,
            agent_nice: args.agent_nice,
            null_agents: args.null_agents,
            quiet: args.quiet,
            trajectory_every: args.trajectory_every,
            faults,
            agent_state: args.agent_state,
            durable: args.durable,
            checkpoint: !args.no_checkpoint,
            resume_grace_s: args.resume_grace_s,
            secure,
            http: HttpConfig::from_args(&args.http)?
                .map(HttpConfig::with_free_port)
                .transpose()?,
        })
    }

    /// The agent processes, each as the robots it hosts: consecutive ranges of
    /// `agents_per_process` ids in order, the last one shorter if they do not divide.
    pub fn agent_hosts(&self) -> Vec<Range<u32>> {
        split_ids(self.scenario.robots.count, self.agents_per_process)
    }

    /// Every child's log file is in here.
    pub fn logs(&self) -> PathBuf {
        self.out.join("logs")
    }

    /// The scenario as run, which the world reads.
    pub fn scenario_file(&self) -> PathBuf {
        self.out.join("scenario.toml")
    }

    /// The world's state folder, unless `--no-checkpoint`.
    pub fn world_state(&self) -> Option<PathBuf> {
        self.checkpoint.then(|| self.out.join("world-state"))
    }

    /// The agents' state folder, with `--agent-state`.
    pub fn agent_state_dir(&self) -> Option<PathBuf> {
        self.agent_state.then(|| self.out.join("agent-state"))
    }
}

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
}

impl WorldConfig {
    pub fn from_args(args: WorldArgs) -> Result<Self> {
        let clock = ClockConfig::from_args(&args.clock)?;
        check_resume_grace(args.resume_grace_s)?;
        let persisted = args
            .state_dir
            .as_ref()
            .filter(|dir| args.resume_if_any && nodswarm_world_bus::persist::has_checkpoint(dir));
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
        })
    }
}

/// The robots of `agent --ids A..B`: A to B-1, half-open like a Rust range, not empty.
fn parse_ids(text: &str) -> Result<Range<u32>> {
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

/// `--http ADDR [--http-linger-s S]`, checked.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct HttpConfig {
    pub addr: std::net::SocketAddr,
    pub linger: Duration,
}

impl HttpConfig {
    pub fn from_args(args: &HttpArgs) -> Result<Option<Self>> {
        let Some(addr) = &args.http else {
            return Ok(None);
        };
        let addr = http_addr("--http", addr)?;
        let s = args.http_linger_s;
        if !(s.is_finite() && (0.0..=86_400.0).contains(&s)) {
            return Err(UsageError(format!("--http-linger-s {s}: must be 0 to 86400")).into());
        }
        Ok(Some(Self {
            addr,
            linger: Duration::from_secs_f64(s),
        }))
    }
}

impl HttpConfig {
    /// Port 0 made a free port of the host, found by binding it once: a monitor restarted
    /// by `run --chaos` must come back on the port the first one had, so `run` picks it
    /// before the first one starts.
    fn with_free_port(self) -> Result<Self> {
        if self.addr.port() != 0 {
            return Ok(self);
        }
        let bound = std::net::TcpListener::bind(self.addr)
            .and_then(|l| l.local_addr())
            .map_err(|e| UsageError(format!("--http {}: cannot serve there: {e}", self.addr)))?;
        Ok(Self {
            addr: bound,
            ..self
        })
    }
}

/// A `HOST:PORT` to serve on, with the flag named if it is not one.
fn http_addr(flag: &str, addr: &str) -> Result<std::net::SocketAddr> {
    addr.parse().map_err(|_| {
        UsageError(format!(
            "{flag} {addr}: not an address to serve on, HOST:PORT such as 127.0.0.1:9464"
        ))
        .into()
    })
}

/// `nodswarm view`.
#[derive(Debug)]
pub(crate) struct ViewConfig {
    pub out_dir: PathBuf,
    pub addr: std::net::SocketAddr,
}

impl ViewConfig {
    pub fn from_args(args: ViewArgs) -> Result<Self> {
        if !args.out_dir.join("summary.json").is_file() {
            return Err(UsageError(format!(
                "{}: not a run's output folder (no summary.json)",
                args.out_dir.display()
            ))
            .into());
        }
        Ok(Self {
            addr: http_addr("--http", &args.http)?,
            out_dir: args.out_dir,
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

/// Rows of trajectories.csv carry each agent's opinion from its telemetry, which agents
/// publish every `telemetry_every` ticks: a row between two would have none.
fn check_trajectory_every(every: u64, scenario: &Scenario) -> Result<()> {
    let telemetry = u64::from(scenario.telemetry_every);
    if every % telemetry != 0 {
        return Err(UsageError(format!(
            "--trajectory-every {every}: must be a multiple of the scenario's \
             telemetry_every ({telemetry}), the ticks on which agents report their opinion"
        ))
        .into());
    }
    Ok(())
}

/// `nodswarm sim`.
#[derive(Debug)]
pub(crate) struct SimConfig {
    pub scenario: Scenario,
    /// The output folder, its old results (with `--replace`) to be removed first.
    pub out: Claim,
    pub trajectory_every: u64,
}

impl SimConfig {
    pub fn from_args(args: SimArgs) -> Result<Self> {
        let scenario = scenario_of(&args.scenario)?;
        check_trajectory_every(args.trajectory_every, &scenario)?;
        let out = out_dir(args.out, &scenario, "-sim");
        Ok(Self {
            out: folder::claim(&out, "--out", args.replace, Resumes::Never)?,
            scenario,
            trajectory_every: args.trajectory_every,
        })
    }
}

/// `nodswarm sweep`: what to do, with the spec planned and every flag checked.
#[derive(Debug)]
pub(crate) enum SweepConfig {
    /// Run this part of the plan into `out`, then report if asked.
    Run {
        plan: Plan,
        /// The results folder: new, this part of this sweep to resume, or cleared first.
        out: Claim,
        shard: Shard,
        jobs: usize,
        report: bool,
        /// Print the plan only.
        plan_only: bool,
    },
    /// Join the parts' folders into `out`, then report if asked.
    Merge {
        parts: Vec<PathBuf>,
        /// The joined folder: new, this sweep's merge already, or cleared first.
        out: Claim,
        report: bool,
    },
    /// Report on the results already in `out`.
    Report { out: PathBuf },
    /// Print the figures of a finished run's folder; re-allocation from `kill_at_s` if
    /// given (`--kill-at`), else from the kill its events record.
    Measure {
        run_dir: PathBuf,
        kill_at_s: Option<f64>,
    },
}

impl SweepConfig {
    pub fn from_args(args: SweepArgs) -> Result<Self> {
        if let Some(run_dir) = args.measure {
            if !run_dir.join("summary.json").is_file() {
                return Err(UsageError(format!(
                    "--measure: {} is not a run's output folder (no summary.json)",
                    run_dir.display()
                ))
                .into());
            }
            let kill_at_s = match args.kill_at {
                Some(t) if !(t.is_finite() && t >= 0.0) => {
                    return Err(UsageError(format!(
                        "--kill-at: value {t} must be a time in seconds of the run, >= 0"
                    ))
                    .into())
                }
                t => t,
            };
            return Ok(Self::Measure { run_dir, kill_at_s });
        }
        if let Some(t) = args.kill_at {
            return Err(UsageError(format!(
                "--kill-at: value {t} is a time for --measure RUN_DIR, which is not given"
            ))
            .into());
        }
        if !args.merge.is_empty() {
            let out = args.out.ok_or_else(|| {
                UsageError("--merge: needs --out DIR for the joined table".into())
            })?;
            let mut fingerprint = None;
            for part in &args.merge {
                let Ok(m) = crate::sweep::table::manifest(part) else {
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
            let resumes = match crate::sweep::table::manifest(&out) {
                Ok(m)
                    if Some(&m.fingerprint) == fingerprint.as_ref() && m.shard == Shard::WHOLE =>
                {
                    Resumes::Same
                }
                Ok(m) => Resumes::Other(format!(
                    "of sweep {} (part {}/{})",
                    m.fingerprint, m.shard.index, m.shard.count
                )),
                Err(_) => Resumes::Never,
            };
            return Ok(Self::Merge {
                parts: args.merge,
                out: folder::claim(&out, "--out", args.replace, resumes)?,
                report: args.report,
            });
        }
        let Some(spec) = args.spec else {
            // clap asks for SPEC unless --merge, --report or --measure: this is --report.
            if args.replace {
                return Err(UsageError(
                    "--replace: --report alone reports on the results in --out and replaces \
                     nothing; give SPEC or --merge to replace them"
                        .into(),
                )
                .into());
            }
            let out = args.out.ok_or_else(|| {
                UsageError("--report: needs --out DIR, a sweep's results folder".into())
            })?;
            if !out.join("runs.csv").is_file() {
                return Err(
                    UsageError(format!("--report: {} holds no runs.csv", out.display())).into(),
                );
            }
            return Ok(Self::Report { out });
        };
        let shard = match &args.shard {
            Some(text) => Shard::parse(text)
                .map_err(|e| UsageError(format!("--shard: value {text:?} {e}")))?,
            None => Shard::WHOLE,
        };
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let jobs = check_jobs(args.jobs, cores)?;
        let plan = sweep_spec::load(&spec)?;
        let out = args.out.unwrap_or_else(|| {
            let stem = spec
                .file_stem()
                .map_or("sweep".into(), |s| s.to_string_lossy().into_owned());
            PathBuf::from("out").join(format!("sweep-{stem}"))
        });
        // The same part of the same sweep resumes; anything else is another run's. A plan
        // only printed writes nothing.
        let resumes = match crate::sweep::table::manifest(&out) {
            _ if args.plan => Resumes::Same,
            Ok(m) if m.fingerprint == plan.fingerprint && m.shard == shard => Resumes::Same,
            Ok(m) if m.fingerprint == plan.fingerprint => Resumes::Other(format!(
                "part {}/{} of this sweep, not {}/{}",
                m.shard.index, m.shard.count, shard.index, shard.count
            )),
            Ok(m) => Resumes::Other(format!(
                "of another sweep (fingerprint {}, this one {})",
                m.fingerprint, plan.fingerprint
            )),
            Err(_) => Resumes::Never,
        };
        let out = folder::claim(&out, "--out", args.replace, resumes)?;
        Ok(Self::Run {
            plan,
            out,
            shard,
            jobs,
            report: args.report,
            plan_only: args.plan,
        })
    }
}

/// Whether `a` and `b` name one folder (both exist and resolve to the same path).
fn same_folder(a: &Path, b: &Path) -> bool {
    match (std::fs::canonicalize(a), std::fs::canonicalize(b)) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

/// Runs at once per core at most (`sweep --jobs`): each run is one busy thread, so more
/// than one per core only shares the cores, and each holds a world in memory.
pub(crate) const MAX_JOBS_PER_CORE: usize = 4;

/// `--jobs`, or one run per core; at least 1, at most `MAX_JOBS_PER_CORE` per core.
fn check_jobs(jobs: Option<usize>, cores: usize) -> Result<usize> {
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
        check_lease(args.lease_ms)?;
        check_resume_grace(args.resume_grace_s)?;
        if args.agents_per_process == 0 {
            return Err(UsageError("--agents-per-process 0: must be 1 or more".into()).into());
        }
        let scenario = scenario_of(&ScenarioArgs {
            scenario: args.scenario,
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
            lease_ms: args.lease_ms,
            resume_grace_s: args.resume_grace_s,
            agents_per_process: args.agents_per_process,
            agent_state: args.agent_state,
            timeout: Duration::from_secs(args.timeout_s),
            out,
        })
    }
}

impl SeedArgs {
    /// The scenario to repeat over the seeds: `--scenario`, or the shipped one.
    pub(crate) fn base_scenario(&self, shipped_toml: &str) -> Result<Scenario> {
        if self.seeds == 0 || self.seeds > 100_000 {
            return Err(UsageError(format!("--seeds {}: must be 1 to 100000", self.seeds)).into());
        }
        match &self.scenario {
            Some(p) => read_scenario(p),
            None => Scenario::from_toml(shipped_toml).context("the shipped scenario"),
        }
    }
}

impl ModelArgs {
    /// The model parameters, each checked with its flag's name.
    pub(crate) fn params(&self) -> Result<Params> {
        for (name, v) in [
            ("--d", self.d),
            ("--u", self.u),
            ("--kx", self.kx),
            ("--kz", self.kz),
            ("--k", self.k),
            ("--sigma", self.sigma),
            ("--rho", self.rho),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(
                    UsageError(format!("{name}: must be a finite number > 0 (got {v})")).into(),
                );
            }
        }
        if !self.b.is_finite() {
            return Err(UsageError(format!("--b: must be finite (got {})", self.b)).into());
        }
        Ok(Params {
            d: self.d,
            u: self.u,
            kx: self.kx,
            kz: self.kz,
            k: self.k,
            sigma: self.sigma,
            rho: self.rho,
        })
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser as _;

    use super::*;
    use crate::cli::{Cli, Command};

    fn run_config(flags: &[&str]) -> Result<RunConfig> {
        let argv = ["nodswarm", "run"].iter().chain(flags);
        let Command::Run(args) = Cli::try_parse_from(argv).expect("flags parse").command else {
            panic!("not a run");
        };
        RunConfig::from_args(args)
    }

    fn usage_message(e: anyhow::Error) -> String {
        assert!(
            e.downcast_ref::<UsageError>().is_some(),
            "not a usage error: {e:#}"
        );
        e.to_string()
    }

    #[test]
    fn a_run_name_is_derived_from_the_scenario_unless_given() {
        let mut s = Scenario::default_scenario();
        s.name = "fig 5/a*".into();
        let name = run_name(None, &s, 42).expect("a valid name");
        assert!(name.as_str().starts_with("fig-5-a--"), "{name}");
        assert!(name.as_str().ends_with("-42"), "{name}");
        assert_eq!(
            run_name(Some("mine".into()), &s, 42)
                .expect("valid")
                .as_str(),
            "mine"
        );
        let e = run_name(Some("a/b".into()), &s, 42).expect_err("a slash accepted");
        assert!(usage_message(e).starts_with("--run: "));
    }

    #[test]
    fn a_bad_value_from_a_flag_names_the_flag_and_the_field() {
        let e = run_config(&["--agents", "0"]).expect_err("no agents accepted");
        let m = usage_message(e);
        assert!(
            m.contains("robots.count") && m.ends_with("(from --agents)"),
            "{m}"
        );
        let e = run_config(&["--lease-ms", "99"]).expect_err("short lease accepted");
        assert_eq!(usage_message(e), "--lease-ms 99: must be 100 to 600000");
        let e = run_config(&["--resume-grace-s", "0"]).expect_err("no grace accepted");
        assert_eq!(
            usage_message(e),
            "--resume-grace-s 0: must be a number in (0, 3600]"
        );
        let e = run_config(&["--deadline-ms", "0"]).expect_err("no deadline accepted");
        assert_eq!(usage_message(e), "--deadline-ms 0: must be 1 to 600000");
    }

    #[test]
    fn a_missing_plan_file_is_named_and_an_endless_scenario_is_refused_unread() {
        let e = run_config(&["--chaos", "/no/such/plan.txt"]).expect_err("a missing file");
        let m = usage_message(e);
        assert!(
            m.starts_with("--chaos /no/such/plan.txt: cannot read /no/such/plan.txt"),
            "{m}"
        );
        // An inline plan is still a plan.
        let cfg =
            run_config(&["--duration", "30", "--chaos", "kill agent 1 at 5s"]).expect("valid");
        assert_eq!(cfg.faults.len(), 1);
        // A device that never ends is refused unread.
        let e = run_config(&["--scenario", "/dev/zero"]).expect_err("an endless file");
        let m = usage_message(e);
        assert!(m.contains("/dev/zero is not a regular file"), "{m}");
        let dir = tempfile::tempdir().expect("tempdir");
        let big = dir.path().join("big.toml");
        std::fs::write(&big, vec![b'#'; (MAX_INPUT_BYTES + 1) as usize]).expect("write");
        let e = run_config(&["--chaos", big.to_str().expect("utf-8")]).expect_err("a big plan");
        assert!(usage_message(e).contains("longer than"));
    }

    #[test]
    fn sweep_jobs_are_capped_at_a_stated_multiple_of_the_cores() {
        assert_eq!(check_jobs(None, 2).expect("default"), 2);
        assert_eq!(check_jobs(Some(8), 2).expect("4 per core"), 8);
        let e = check_jobs(Some(100_000), 2).expect_err("100000 threads");
        assert_eq!(
            usage_message(e),
            "--jobs: value 100000 must be at most 8, 4 runs at once per core of the 2 this \
             machine has"
        );
        let e = check_jobs(Some(0), 2).expect_err("no thread");
        assert_eq!(usage_message(e), "--jobs: value 0 must be at least 1");
    }

    #[test]
    fn every_file_a_command_reads_is_a_regular_file_read_up_to_its_bound() {
        let dir = tempfile::tempdir().expect("tempdir");
        let fifo = dir.path().join("fifo.toml");
        let made = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .expect("mkfifo runs");
        assert!(made.success());
        // Sparse: as long as it says, without the disk.
        let huge = dir.path().join("huge.toml");
        std::fs::File::create(&huge)
            .and_then(|f| f.set_len(MAX_INPUT_BYTES + 1))
            .expect("a sparse file");
        let fifo_s = fifo.to_str().expect("utf-8");
        let huge_s = huge.to_str().expect("utf-8");
        for (path, why) in [
            ("/dev/zero", "/dev/zero is not a regular file"),
            (fifo_s, &format!("{fifo_s} is not a regular file") as &str),
            (
                huge_s,
                &format!("{huge_s} is longer than 1048576 bytes") as &str,
            ),
        ] {
            for flags in [["--scenario", path], ["--chaos", path]] {
                let m = usage_message(run_config(&flags).expect_err(path));
                assert!(m.contains(why), "{flags:?}: {m}");
            }
        }
        // Exactly at the bound is still read.
        let full = dir.path().join("full.txt");
        std::fs::write(&full, vec![b'#'; MAX_INPUT_BYTES as usize]).expect("write");
        assert_eq!(
            read_bounded(&full).expect("at the bound").len() as u64,
            MAX_INPUT_BYTES
        );
    }

    #[test]
    fn a_random_plan_is_drawn_for_the_run_s_agents_and_duration() {
        let flags = ["--agents", "4", "--duration", "30", "--chaos", "random:7"];
        let cfg = run_config(&flags).expect("valid");
        let bounds = chaos::random::Bounds {
            agents: 4,
            agents_per_process: 1,
            duration_s: 30.0,
            lease_ms: 3000,
        };
        assert_eq!(cfg.faults, chaos::random::draw(7, bounds));
        assert!(!cfg.faults.is_empty());
        // With several agents per process, the plan is drawn for its processes.
        let shared = [&flags[..], &["--agents-per-process", "3"]].concat();
        let cfg = run_config(&shared).expect("valid");
        let bounds = chaos::random::Bounds {
            agents_per_process: 3,
            ..bounds
        };
        assert_eq!(cfg.faults, chaos::random::draw(7, bounds));
        let e = run_config(&["--chaos", "random:x"]).expect_err("a bad seed accepted");
        assert!(usage_message(e).starts_with("--chaos random:x: "));
    }

    #[test]
    fn the_agents_are_split_into_consecutive_ranges_the_last_one_shorter() {
        assert_eq!(split_ids(6, 4), vec![0..4, 4..6]);
        assert_eq!(split_ids(8, 4), vec![0..4, 4..8]);
        assert_eq!(split_ids(3, 1), vec![0..1, 1..2, 2..3]);
        assert_eq!(split_ids(3, 10), vec![0..3]);
        assert_eq!(split_ids(10_000, 100).len(), 100);
        let near_the_top = split_ids(u32::MAX, u32::MAX / 2);
        assert_eq!(near_the_top.len(), 3);
        assert_eq!(near_the_top.last(), Some(&(u32::MAX - 1..u32::MAX)));
        for (agents, per) in [(1, 1), (7, 3), (100, 7), (5, 5)] {
            let hosts = split_ids(agents, per);
            assert_eq!(hosts.len() as u32, agents.div_ceil(per));
            let ids: Vec<u32> = hosts.iter().cloned().flatten().collect();
            assert_eq!(ids, (0..agents).collect::<Vec<_>>(), "{agents} by {per}");
            assert!(hosts.iter().all(|h| !h.is_empty() && h.len() as u32 <= per));
        }
        let cfg = run_config(&["--agents", "6", "--agents-per-process", "4"]).expect("valid");
        assert_eq!(cfg.agent_hosts(), vec![0..4, 4..6]);
        assert_eq!(run_config(&[]).expect("valid").agents_per_process, 1);
        let e = run_config(&["--agents-per-process", "0"]).expect_err("0 accepted");
        assert_eq!(
            usage_message(e),
            "--agents-per-process 0: must be 1 or more"
        );
        let flags = ["--agents-per-process", "2", "--secure", "no/such/folder"];
        let e = run_config(&flags).expect_err("several agents per secure process accepted");
        assert!(usage_message(e)
            .starts_with("--agents-per-process: above 1 is not supported with --secure"),);
    }

    #[test]
    fn trajectory_rows_fall_on_ticks_with_telemetry() {
        // The default scenario's agents report every 5th tick.
        assert!(run_config(&["--trajectory-every", "10"]).is_ok());
        let e = run_config(&["--trajectory-every", "3"]).expect_err("3 is not a multiple of 5");
        assert_eq!(
            usage_message(e),
            "--trajectory-every 3: must be a multiple of the scenario's telemetry_every (5), \
             the ticks on which agents report their opinion"
        );
    }

    fn agent_config(flags: &[&str]) -> Result<AgentConfig> {
        let argv = ["nodswarm", "agent"].iter().chain(flags);
        let Command::Agent(args) = Cli::try_parse_from(argv).expect("flags parse").command else {
            panic!("not an agent");
        };
        AgentConfig::from_args(args)
    }

    #[test]
    fn an_agent_process_hosts_one_robot_or_a_half_open_range_of_them() {
        assert_eq!(agent_config(&["--id", "7"]).expect("valid").ids, 7..8);
        assert_eq!(
            agent_config(&["--ids", "0..1000"]).expect("valid").ids,
            0..1000
        );
        assert_eq!(
            agent_config(&["--ids", " 4 .. 6 "]).expect("valid").ids,
            4..6
        );
        let top = format!("0..{}", u32::MAX);
        assert_eq!(
            agent_config(&["--ids", &top]).expect("valid").ids.len(),
            u32::MAX as usize
        );
        for (ids, why) in [
            ("5..5", "the range is empty"),
            ("6..2", "the range is empty"),
            ("3", "no `..`"),
            ("1..=3", "`..=` is not taken"),
            ("a..3", "start `a`"),
            ("0..4294967296", "end `4294967296`"),
            ("..3", "start ``"),
        ] {
            let e = agent_config(&["--ids", ids]).expect_err(ids);
            let m = usage_message(e);
            assert!(m.starts_with(&format!("--ids {ids}: {why}")), "{m}");
        }
        let e = agent_config(&["--id", &u32::MAX.to_string()]).expect_err("u32::MAX accepted");
        assert!(usage_message(e).starts_with("--id 4294967295: "));
        // --id and --ids exclude each other, and one of them is needed.
        let parse = |flags: &[&str]| Cli::try_parse_from(["nodswarm", "agent"].iter().chain(flags));
        assert!(parse(&["--id", "1", "--ids", "0..2"]).is_err());
        assert!(parse(&[]).is_err());
    }

    #[test]
    fn keep_density_grows_the_layout_with_agents_and_needs_them() {
        let base = Scenario::default_scenario();
        let cfg = run_config(&["--agents", "1200", "--keep-density"]).expect("valid");
        assert_eq!(cfg.scenario, base.at_density(1200).expect("valid"));
        assert_eq!(
            cfg.scenario.arena.half_width_m,
            base.arena.half_width_m * 10.0
        );
        // Without the flag only the count changes; at the scenario's own count, nothing.
        let plain = run_config(&["--agents", "1200"]).expect("valid");
        assert_eq!(plain.scenario.arena, base.arena);
        let same = run_config(&["--agents", "12", "--keep-density"]).expect("valid");
        assert_eq!(same.scenario, base);
        let e = run_config(&["--agents", "20000", "--keep-density"]).expect_err("too many");
        assert!(usage_message(e).ends_with("(from --agents --keep-density)"));
        let argv = ["nodswarm", "run", "--keep-density"];
        assert!(Cli::try_parse_from(argv).is_err(), "--keep-density alone");
    }

    fn chaos_config(flags: &[&str]) -> Result<ChaosConfig> {
        let argv = ["nodswarm", "chaos"].iter().chain(flags);
        let Command::Chaos(args) = Cli::try_parse_from(argv).expect("flags parse").command else {
            panic!("not chaos");
        };
        ChaosConfig::from_args(args)
    }

    #[test]
    fn a_campaign_s_runs_last_its_ticks_and_bad_flags_are_named() {
        let cfg = chaos_config(&["--ticks", "600", "--agents", "3"]).expect("valid");
        assert_eq!(cfg.scenario.ticks(), 600);
        assert_eq!(cfg.scenario.robots.count, 3);
        assert_eq!((cfg.first, cfg.seeds), (1, 3));
        for (flags, flag) in [
            (&["--seeds", "0"][..], "--seeds 0: "),
            (&["--ticks", "10"][..], "--ticks 10: "),
            (&["--timeout-s", "0"][..], "--timeout-s 0: "),
            (&["--lease-ms", "5"][..], "--lease-ms 5: "),
            (&["--first", &u64::MAX.to_string()][..], "--first "),
        ] {
            let e = chaos_config(flags).expect_err("accepted");
            assert!(usage_message(e).starts_with(flag), "{flags:?}");
        }
        let e = chaos_config(&["--agents", "0"]).expect_err("no agents accepted");
        assert!(usage_message(e).ends_with("(from --agents)"));
        assert_eq!(cfg.agents_per_process, 1);
        let cfg = chaos_config(&["--agents-per-process", "3"]).expect("valid");
        assert_eq!(cfg.agents_per_process, 3);
        let e = chaos_config(&["--agents-per-process", "0"]).expect_err("0 accepted");
        assert_eq!(
            usage_message(e),
            "--agents-per-process 0: must be 1 or more"
        );
    }

    #[test]
    fn a_plan_that_kills_the_world_needs_its_checkpoint_and_nothing_is_written() {
        let dir = tempfile::tempdir().expect("tempdir");
        let out = dir.path().join("run");
        let out_flag = out.to_str().expect("utf-8");
        let plan = "kill world at 1s, restart after 1s";
        let e = run_config(&["--out", out_flag, "--no-checkpoint", "--chaos", plan])
            .expect_err("killing a world without checkpoint accepted");
        assert!(usage_message(e).contains("drop --no-checkpoint"));
        assert!(!out.exists(), "a refused run left its folder behind");
        let cfg = run_config(&["--out", out_flag, "--chaos", plan]).expect("valid");
        assert_eq!(cfg.faults.len(), 1);
        assert_eq!(cfg.world_state(), Some(out.join("world-state")));
        assert_eq!(cfg.agent_state_dir(), None);
    }
}
