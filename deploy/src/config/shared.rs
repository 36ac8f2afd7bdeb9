//! What several command groups check alike: the scenario with its flags applied, the
//! output folder's default name, the lease and resume grace, the clock, the HTTP address,
//! the run's name, the secure folder, and how agents split into processes (`split_ids`).

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result};
use nodswarm_lab::input::{read_scenario, UsageError};
use nodswarm_protocol::keys::RunName;
use nodswarm_world_bus::shell::Clock;
use nodswarm_world_core::{Scenario, ScenarioError};

use crate::cli::{ClockArgs, HttpArgs, ScenarioArgs};

/// The scenario with the flags applied, validated as a whole; a bad value that came from
/// a flag names the flag too.
pub(super) fn scenario_of(args: &ScenarioArgs) -> Result<Scenario> {
    let mut s = match &args.file.scenario {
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
    if let Some(seed) = args.seed.seed {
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
pub(super) fn out_dir(out: Option<PathBuf>, scenario: &Scenario, tag: &str) -> PathBuf {
    out.unwrap_or_else(|| {
        let stamp = nodswarm_protocol::wall::now_s();
        PathBuf::from(format!(
            "out/{}-seed{}{tag}-{stamp}",
            scenario.name, scenario.seed
        ))
    })
}

pub(super) fn check_resume_grace(s: f64) -> Result<()> {
    if !(s.is_finite() && s > 0.0 && s <= 3600.0) {
        return Err(UsageError(format!(
            "--resume-grace-s {s}: must be a number in (0, 3600]"
        ))
        .into());
    }
    Ok(())
}

pub(super) fn check_lease(lease_ms: u64) -> Result<()> {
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
    pub(super) fn from_args(args: &ClockArgs) -> Result<Self> {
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

/// The `secure init` folder, resolved, if it has users for every agent of the run.
pub(super) fn secure_dir(dir: &Path, agents: u32) -> Result<PathBuf> {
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
pub(super) fn run_name(run: Option<String>, scenario: &Scenario, stamp: u64) -> Result<RunName> {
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
    pub(super) fn with_free_port(self) -> Result<Self> {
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
pub(super) fn http_addr(flag: &str, addr: &str) -> Result<std::net::SocketAddr> {
    addr.parse().map_err(|_| {
        UsageError(format!(
            "{flag} {addr}: not an address to serve on, HOST:PORT such as 127.0.0.1:9464"
        ))
        .into()
    })
}

/// Rows of trajectories.csv carry each agent's opinion from its telemetry, which agents
/// publish every `telemetry_every` ticks: a row between two would have none.
pub(super) fn check_trajectory_every(every: u64, scenario: &Scenario) -> Result<()> {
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
