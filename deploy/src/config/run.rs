//! `nodswarm run`: one swarm on this machine, its flags checked into a `RunConfig`.

use std::ops::Range;
use std::path::PathBuf;

use anyhow::Result;
use nodswarm_lab::folder::{self, Claim, Resumes};
use nodswarm_lab::input::UsageError;
use nodswarm_protocol::keys::RunName;
use nodswarm_world_core::Scenario;

use super::chaos::chaos_plan;
use super::shared::{
    check_lease, check_resume_grace, check_trajectory_every, out_dir, run_name, scenario_of,
    secure_dir, split_ids, ClockConfig, HttpConfig,
};
use crate::chaos::{self, Action, Fault, Process, Target};
use crate::cli::{RunArgs, Transport};

/// The longest path a unix socket takes (`sun_path` is 108 bytes, the last one NUL).
const SOCKET_PATH_MAX: usize = 107;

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
    /// How the children and the launcher reach the world's router (`--transport`).
    pub transport: Transport,
}

impl RunConfig {
    pub fn from_args(args: RunArgs) -> Result<Self> {
        let scenario = scenario_of(&args.scenario)?;
        check_trajectory_every(args.trajectory_every, &scenario)?;
        let clock = ClockConfig::from_args(&args.clock)?;
        check_lease(args.lease.lease_ms)?;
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
        if args.transport == Transport::Unix && args.secure.is_some() {
            return Err(UsageError(
                "--transport unix: not supported with --secure, whose links are TLS over \
                 TCP (a unix socket carries no TLS); drop one of the two"
                    .into(),
            )
            .into());
        }
        let faults = chaos_plan(
            args.chaos.as_deref(),
            &scenario,
            args.agents_per_process,
            args.lease.lease_ms,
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
        let cfg = Self {
            scenario,
            clock,
            out,
            out_claim,
            run_name,
            lease_ms: args.lease.lease_ms,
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
            transport: args.transport,
        };
        cfg.check_socket_path()?;
        Ok(cfg)
    }

    /// With `--transport unix`, the world's socket path fits a unix socket's 107 bytes
    /// on any port.
    fn check_socket_path(&self) -> Result<()> {
        let longest = self.socket_path(u16::MAX);
        if self.transport == Transport::Unix && longest.as_os_str().len() > SOCKET_PATH_MAX {
            return Err(UsageError(format!(
                "--transport unix: the world's socket {} would be longer than the {} bytes \
                 a unix socket's path takes; set TMPDIR to a shorter folder",
                longest.display(),
                SOCKET_PATH_MAX
            ))
            .into());
        }
        Ok(())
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

    /// The unix socket of the world on loopback `port` with `--transport unix`, in the
    /// system's temporary folder (a run's own folder may be too deep for the 107 bytes a
    /// socket's path may take): `nodswarm-<run>-<port>.sock`, the run's name cut to 32
    /// bytes. The port, which no other world holds, makes it the run's own.
    pub fn socket_path(&self, port: u16) -> PathBuf {
        let name: String = self.run_name.as_str().chars().take(32).collect();
        std::env::temp_dir().join(format!("nodswarm-{name}-{port}.sock"))
    }

    /// The agents' state folder, with `--agent-state`.
    pub fn agent_state_dir(&self) -> Option<PathBuf> {
        self.agent_state.then(|| self.out.join("agent-state"))
    }
}
