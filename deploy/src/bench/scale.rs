//! `nodswarm bench scale`: how the swarm scales on this machine, side by side with what
//! the bus itself allows, in one run. For each swarm size N, in this order:
//! - `sim`: the one-process reference (world, agents and the monitor's aggregate in one
//!   loop, no bus): the ceiling without a bus;
//! - `echo`: a minimal lockstep echo over Zenoh's default configuration, one process per
//!   agent (`echo.rs`): the bus's real floor at N, with nothing of nodswarm in it;
//! - `null`: a real `run` whose agents only answer each observation with a fixed command
//!   (`agent --null`): the floor of the bus at N;
//! - `nodswarm`: a real `run`, one agent per process;
//! - `null-kK`, `nodswarm-kK`: the same with K agents per process, for N >= `--multi-from`
//!   (sizes above `--single-up-to` run only these, and no `echo`).
//!
//! Before them, once: the bare bus's round trip (`bus.rs`), whose inverse is the ceiling
//! for one agent. Every `run` is the launcher's own (`launch::swarm`), measured from
//! outside every process (`resources.json`: start-up, a steady window's ticks/s and tick
//! periods, CPU by class of process, memory); the echo floor measures itself the same
//! way. Prints a table (with `null` and `nodswarm` against `echo` at the same N) and the
//! targets, writes `bench.json` and `scale.png`/`scale.svg`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Parser;
use serde::Serialize;

use super::bus::{self, RoundTrip};
use super::echo::{self, EchoRun};
use crate::cli::bench::ScaleBenchArgs;
use crate::cli::{Cli, Command, Transport};
use crate::config::RunConfig;
use crate::launch::{self, Measured, PerClass};
use nodswarm_lab::plots::{self, Curve};
use nodswarm_lab::UsageError;

/// What one run of the table is: the one-process reference, the minimal echo swarm, or
/// a swarm over the bus of null or nodswarm agents, `per_process` agents in each agent
/// process, reaching the world over `transport` (`run --transport`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Variant {
    Sim,
    Echo,
    Null {
        per_process: u32,
        transport: Transport,
    },
    Nodswarm {
        per_process: u32,
        transport: Transport,
    },
}

impl Variant {
    /// `null`, `nodswarm-k100`, and `/unix` after it over a unix socket.
    fn label(self) -> String {
        let (name, k, transport) = match self {
            Variant::Sim => return "sim".into(),
            Variant::Echo => return "echo".into(),
            Variant::Null {
                per_process,
                transport,
            } => ("null", per_process, transport),
            Variant::Nodswarm {
                per_process,
                transport,
            } => ("nodswarm", per_process, transport),
        };
        let split = if k == 1 {
            name.to_owned()
        } else {
            format!("{name}-k{k}")
        };
        match transport {
            Transport::Tcp => split,
            Transport::Unix => format!("{split}/unix"),
        }
    }
}

/// The sizes, ticks and variants to run, checked.
#[derive(Debug)]
struct Plan {
    sizes: Vec<u32>,
    ticks: Option<u64>,
    multi_from: u32,
    single_up_to: u32,
    per_process: u32,
    /// The transports every swarm runs over, one after the other.
    transports: Vec<Transport>,
    rounds: u64,
    out: PathBuf,
    /// `out`, its old results (with `--replace`) to be removed first.
    out_claim: nodswarm_lab::folder::Claim,
}

impl Plan {
    fn from_args(a: &ScaleBenchArgs) -> Result<Self> {
        let (out, out_claim) = super::claim_out(a.out.as_deref(), "scale", a.replace)?;
        let plan = if a.quick {
            Self {
                sizes: vec![1, 4],
                ticks: Some(100),
                multi_from: 4,
                single_up_to: 4,
                per_process: 2,
                transports: a.transport.clone(),
                rounds: 100,
                out,
                out_claim,
            }
        } else {
            Self {
                sizes: a.agents.clone(),
                ticks: a.ticks,
                multi_from: a.multi_from,
                single_up_to: a.single_up_to,
                per_process: a.agents_per_process,
                transports: a.transport.clone(),
                rounds: a.rounds,
                out,
                out_claim,
            }
        };
        let max = nodswarm_world_core::scenario::MAX_ROBOTS;
        if plan.sizes.is_empty() || plan.sizes.iter().any(|n| *n == 0 || *n > max) {
            return Err(UsageError(format!("--agents: 1 to {max} each")).into());
        }
        if plan.transports.is_empty() {
            return Err(UsageError("--transport: name tcp, unix or both".into()).into());
        }
        Ok(plan)
    }

    /// About 40 000 agent-steps per run, 200 to 4 000 ticks, unless `--ticks`.
    fn ticks(&self, n: u32) -> u64 {
        self.ticks
            .unwrap_or_else(|| (40_000 / u64::from(n)).clamp(200, 4000))
    }

    /// The reference, the echo floor (single-agent processes only), then each process
    /// split's null agents and nodswarm.
    fn variants(&self, n: u32) -> Vec<Variant> {
        let mut v = vec![Variant::Sim];
        let mut splits = Vec::new();
        if n <= self.single_up_to {
            v.push(Variant::Echo);
            splits.push(1);
        }
        if n >= self.multi_from && self.per_process < n {
            splits.push(self.per_process);
        }
        for per_process in splits {
            for &transport in &self.transports {
                v.push(Variant::Null {
                    per_process,
                    transport,
                });
                v.push(Variant::Nodswarm {
                    per_process,
                    transport,
                });
            }
        }
        v
    }
}

/// One row of the table.
#[derive(Debug, Clone, Serialize)]
struct Row {
    variant: String,
    agents: u32,
    /// Agent processes (0: the one-process reference).
    processes: usize,
    ticks: u64,
    ticks_per_s: f64,
    agent_steps_per_s: f64,
    tick_p50_ms: Option<f64>,
    tick_p99_ms: Option<f64>,
    /// From the launch of the monitor and agents to the world's first state.
    startup_s: Option<f64>,
    all_joined: Option<bool>,
    pss_kib_per_process: Option<u64>,
    pss_kib_per_agent: Option<f64>,
    /// CPU microseconds per agent-step, by class of process.
    cpu_us_per_agent_step: Option<PerClass>,
    /// Context switches per agent-step, by class of process.
    switches_per_agent_step: Option<PerClass>,
    deaths: usize,
    rejoins: u64,
    missed_commands: u64,
    /// Ticks/s against the echo floor's at the same N (`null` and `nodswarm`, one agent
    /// per process, as the echo runs).
    vs_echo: Option<f64>,
}

/// This machine, for the record.
#[derive(Debug, Serialize)]
pub(super) struct Machine {
    pub cores: usize,
    pub model: String,
    pub zenoh: &'static str,
    pub date: String,
}

impl Machine {
    /// The cores, the CPU's model, Zenoh's version and the date.
    pub(super) fn here() -> Self {
        let model = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|t| {
                t.lines()
                    .find_map(|l| l.strip_prefix("model name"))
                    .map(|v| v.trim_start_matches([' ', '\t', ':']).to_owned())
            })
            .unwrap_or_else(|| "unknown".into());
        Self {
            cores: std::thread::available_parallelism().map_or(0, |n| n.get()),
            model,
            zenoh: zenoh::GIT_VERSION,
            date: humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string(),
        }
    }
}

/// A target of the scale issue, checked against the table.
#[derive(Debug, Serialize)]
struct Target {
    what: String,
    wanted: String,
    measured: String,
    met: Option<bool>,
}

#[derive(Debug, Serialize)]
struct Bench {
    machine: Machine,
    bus: RoundTrip,
    rows: Vec<Row>,
    targets: Vec<Target>,
}

pub(crate) async fn scale(a: &ScaleBenchArgs) -> Result<()> {
    let plan = Plan::from_args(a)?;
    plan.out_claim.prepare()?;
    let machine = Machine::here();
    println!(
        "{} cores ({}), zenoh {}, {}",
        machine.cores, machine.model, machine.zenoh, machine.date
    );
    let bus = bus::round_trip(plan.rounds, &plan.out).await?;
    println!(
        "bare bus: {}-byte frame, {} round trips: p50 {:.0} us, p99 {:.0} us -> at most {:.0} ticks/s for one agent",
        bus.frame_bytes, bus.rounds, bus.p50_us, bus.p99_us, bus.ceiling_ticks_per_s
    );
    print_header();
    let mut rows = Vec::new();
    for &n in &plan.sizes {
        for variant in plan.variants(n) {
            let mut row = match variant {
                Variant::Sim => sim_row(&plan, n)?,
                Variant::Echo => echo_row(&plan, n).await?,
                _ => swarm_row(&plan, n, variant).await?,
            };
            row.vs_echo = vs_echo(&rows, &row);
            print_row(&row);
            rows.push(row);
        }
    }
    let targets = targets(&bus, &rows);
    println!();
    for t in &targets {
        let verdict = match t.met {
            Some(true) => "met",
            Some(false) => "MISSED",
            None => "not measured",
        };
        println!(
            "{verdict:>12}  {}: wanted {}, measured {}",
            t.what, t.wanted, t.measured
        );
    }
    plot(&plan.out, &bus, &rows)?;
    let bench = Bench {
        machine,
        bus,
        rows,
        targets,
    };
    let path = plan.out.join("bench.json");
    std::fs::write(&path, serde_json::to_vec_pretty(&bench)?)
        .with_context(|| format!("writing {}", path.display()))?;
    println!("wrote {} and scale.png", path.display());
    Ok(())
}

/// The launcher's configuration of one run, as `nodswarm run` would parse it: the
/// default scenario grown at its own density (`--keep-density`), no progress bar.
fn run_config(plan: &Plan, n: u32, variant: Variant) -> Result<RunConfig> {
    let ticks = plan.ticks(n);
    let dir = plan
        .out
        .join("runs")
        .join(format!("{}-{n}", variant.label().replace('/', "-")));
    let _ = std::fs::remove_dir_all(&dir);
    let mut line: Vec<String> = ["nodswarm", "run", "--quiet", "--keep-density"]
        .map(String::from)
        .into();
    line.extend(["--agents".into(), n.to_string()]);
    line.extend(["--out".into(), dir.display().to_string()]);
    let transport = match variant {
        Variant::Null {
            per_process,
            transport,
        } => {
            line.push("--null-agents".into());
            line.extend(["--agents-per-process".into(), per_process.to_string()]);
            transport
        }
        Variant::Nodswarm {
            per_process,
            transport,
        } => {
            line.extend(["--agents-per-process".into(), per_process.to_string()]);
            transport
        }
        Variant::Sim | Variant::Echo => Transport::Tcp,
    };
    if transport == Transport::Unix {
        line.extend(["--transport".into(), "unix".into()]);
    }
    let Command::Run(args) = Cli::try_parse_from(&line)?.command else {
        unreachable!("a run line parses as a run");
    };
    let mut cfg = RunConfig::from_args(args)?;
    cfg.scenario = cfg
        .scenario
        .clone()
        .with_duration(ticks as f64 * cfg.scenario.dt_s);
    cfg.scenario
        .validate()
        .map_err(|e| UsageError(format!("--ticks {ticks}: {e}")))?;
    Ok(cfg)
}

fn sim_row(plan: &Plan, n: u32) -> Result<Row> {
    let cfg = run_config(plan, n, Variant::Sim)?;
    let (_, wall) =
        nodswarm_lab::sim::simulate_into(&cfg.scenario, 1.0, cfg.trajectory_every, |_, _| Ok(()))?;
    Ok(Row {
        variant: Variant::Sim.label(),
        agents: n,
        processes: 0,
        ticks: cfg.scenario.ticks(),
        ticks_per_s: wall.ticks_per_s,
        agent_steps_per_s: wall.ticks_per_s * f64::from(n),
        tick_p50_ms: None,
        tick_p99_ms: None,
        startup_s: None,
        all_joined: None,
        pss_kib_per_process: None,
        pss_kib_per_agent: None,
        cpu_us_per_agent_step: None,
        switches_per_agent_step: None,
        deaths: 0,
        rejoins: 0,
        missed_commands: 0,
        vs_echo: None,
    })
}

/// The echo floor at `n` agents for the plan's ticks, its processes logging into the
/// run's own folder.
async fn echo_row(plan: &Plan, n: u32) -> Result<Row> {
    let dir = plan.out.join("runs").join(format!("echo-{n}"));
    let _ = std::fs::remove_dir_all(&dir);
    let run = echo::floor(n, plan.ticks(n), &dir).await?;
    Ok(echo_row_of(&run))
}

/// The table's row of an echo run: its steady window's figures per agent-step.
fn echo_row_of(e: &EchoRun) -> Row {
    let steps = (e.ticks * 3 / 4 - e.ticks / 4) as f64 * f64::from(e.agents);
    Row {
        variant: Variant::Echo.label(),
        agents: e.agents,
        processes: e.agents as usize,
        ticks: e.ticks,
        ticks_per_s: e.ticks_per_s,
        agent_steps_per_s: e.ticks_per_s * f64::from(e.agents),
        tick_p50_ms: Some(e.tick_p50_ms),
        tick_p99_ms: Some(e.tick_p99_ms),
        startup_s: Some(e.join_s),
        all_joined: Some(true),
        pss_kib_per_process: e.pss_kib_median,
        pss_kib_per_agent: e.pss_kib_total.map(|t| t as f64 / f64::from(e.agents)),
        cpu_us_per_agent_step: (steps > 0.0).then(|| e.cpu_s.scaled(1e6 / steps)),
        switches_per_agent_step: (steps > 0.0).then(|| e.switches.scaled(1.0 / steps)),
        deaths: 0,
        rejoins: 0,
        missed_commands: 0,
        vs_echo: None,
    }
}

async fn swarm_row(plan: &Plan, n: u32, variant: Variant) -> Result<Row> {
    let cfg = run_config(plan, n, variant)?;
    let (summary, m) = launch::swarm(&cfg).await?;
    if !summary.finished {
        bail!(
            "{} at {n} agents did not finish; see {}",
            variant.label(),
            cfg.logs().display()
        );
    }
    row_of(variant, n, &summary, &m)
}

fn row_of(
    variant: Variant,
    n: u32,
    summary: &nodswarm_monitor_core::Summary,
    m: &Measured,
) -> Result<Row> {
    let Some(w) = &m.window else {
        bail!(
            "{} at {n} agents: no steady window was measured",
            variant.label()
        );
    };
    let steps = (w.to_tick - w.from_tick) as f64 * f64::from(n);
    Ok(Row {
        variant: variant.label(),
        agents: n,
        processes: m.agent_processes,
        ticks: summary.ticks,
        ticks_per_s: w.ticks_per_s,
        agent_steps_per_s: w.ticks_per_s * f64::from(n),
        tick_p50_ms: w.tick_period.map(|p| p.p50_ms),
        tick_p99_ms: w.tick_period.map(|p| p.p99_ms),
        startup_s: m.start.map(|s| s.first_state_s),
        all_joined: m.start.map(|s| s.all_joined),
        pss_kib_per_process: m.memory.as_ref().map(|x| x.agent_pss_kib_median),
        pss_kib_per_agent: m
            .memory
            .as_ref()
            .map(|x| x.agent_pss_kib_total as f64 / f64::from(n)),
        cpu_us_per_agent_step: (steps > 0.0).then(|| w.cpu_s.scaled(1e6 / steps)),
        switches_per_agent_step: (steps > 0.0).then(|| w.switches.scaled(1.0 / steps)),
        deaths: summary.deaths.len(),
        rejoins: summary.rejoins,
        missed_commands: summary.missed_commands,
        vs_echo: None,
    })
}

/// A `null` or `nodswarm` row's ticks/s against the echo floor's among `rows` at the same
/// N (the echo runs one agent per process, as these do); `None` for any other row.
fn vs_echo(rows: &[Row], row: &Row) -> Option<f64> {
    if !matches!(
        row.variant.as_str(),
        "null" | "nodswarm" | "null/unix" | "nodswarm/unix"
    ) {
        return None;
    }
    rows.iter()
        .find(|r| r.variant == "echo" && r.agents == row.agents)
        .filter(|e| e.ticks_per_s > 0.0)
        .map(|e| row.ticks_per_s / e.ticks_per_s)
}

fn print_header() {
    println!(
        "{:<14} {:>6} {:>5} {:>9} {:>11} {:>8} {:>8} {:>8} {:>9} {:>9} {:>26} {:>28} {:>7} {:>7}",
        "variant",
        "agents",
        "procs",
        "ticks/s",
        "agent-st/s",
        "p50 ms",
        "p99 ms",
        "start s",
        "PSS/proc",
        "PSS/agent",
        "CPU us/agent-step w/m/a/l",
        "switches/agent-step w/m/a/l",
        "deaths",
        "/echo"
    );
}

fn print_row(r: &Row) {
    let opt = |v: Option<f64>, p: usize| v.map_or("-".into(), |x| format!("{x:.p$}"));
    let kib = |v: Option<f64>| v.map_or("-".into(), |x| format!("{x:.0} KiB"));
    let cpu = r.cpu_us_per_agent_step.map_or("-".into(), |c| {
        format!(
            "{:.0}/{:.0}/{:.0}/{:.0}",
            c.world, c.monitor, c.agents, c.launcher
        )
    });
    let switches = r.switches_per_agent_step.map_or("-".into(), |c| {
        format!(
            "{:.1}/{:.1}/{:.1}/{:.1}",
            c.world, c.monitor, c.agents, c.launcher
        )
    });
    println!(
        "{:<14} {:>6} {:>5} {:>9.1} {:>11.0} {:>8} {:>8} {:>8} {:>9} {:>9} {:>26} {:>28} {:>7} {:>7}",
        r.variant,
        r.agents,
        r.processes,
        r.ticks_per_s,
        r.agent_steps_per_s,
        opt(r.tick_p50_ms, 2),
        opt(r.tick_p99_ms, 2),
        opt(r.startup_s, 2),
        kib(r.pss_kib_per_process.map(|k| k as f64)),
        kib(r.pss_kib_per_agent),
        cpu,
        switches,
        r.deaths,
        r.vs_echo.map_or("-".into(), |x| format!("{:.0}%", 100.0 * x))
    );
}

/// The targets, each against the rows that measure it (not measured when the
/// table has no such row).
fn targets(bus: &RoundTrip, rows: &[Row]) -> Vec<Target> {
    let find = |variant: &str, n: u32| rows.iter().find(|r| r.variant == variant && r.agents == n);
    let mut t = Vec::new();
    let one = find("nodswarm", 1);
    t.push(Target {
        what: "1 agent against the bare bus".into(),
        wanted: format!(
            ">= 75% of 1/RTT ({:.0} ticks/s)",
            0.75 * bus.ceiling_ticks_per_s
        ),
        measured: one.map_or("-".into(), |r| {
            format!(
                "{:.0} ticks/s ({:.0}%)",
                r.ticks_per_s,
                100.0 * r.ticks_per_s / bus.ceiling_ticks_per_s
            )
        }),
        met: one.map(|r| r.ticks_per_s >= 0.75 * bus.ceiling_ticks_per_s),
    });
    for null in rows.iter().filter(|r| r.variant.starts_with("null")) {
        let ours_label = null.variant.replacen("null", "nodswarm", 1);
        let ours = find(&ours_label, null.agents);
        let (base, over) = match null.variant.split_once('/') {
            Some((base, transport)) => (base, format!(" over {transport}")),
            None => (null.variant.as_str(), String::new()),
        };
        let split = match base.strip_prefix("null-k") {
            Some(k) => format!(" ({k} per process)"),
            None => String::new(),
        };
        t.push(Target {
            what: format!(
                "{} agents{split}{over} against the null-agent floor",
                null.agents
            ),
            wanted: format!(">= 70% of {:.1} ticks/s", null.ticks_per_s),
            measured: ours.map_or("-".into(), |r| {
                format!(
                    "{:.1} ticks/s ({:.0}%)",
                    r.ticks_per_s,
                    100.0 * r.ticks_per_s / null.ticks_per_s
                )
            }),
            met: ours.map(|r| r.ticks_per_s >= 0.7 * null.ticks_per_s),
        });
    }
    let k1000 = find("nodswarm", 1000);
    t.push(Target {
        what: "1 000 agent processes".into(),
        wanted: ">= 20 ticks/s, all joined within 5 s".into(),
        measured: k1000.map_or("-".into(), |r| {
            format!(
                "{:.1} ticks/s, first state after {}",
                r.ticks_per_s,
                r.startup_s.map_or("-".into(), |s| format!("{s:.1} s"))
            )
        }),
        met: k1000.map(|r| {
            r.ticks_per_s >= 20.0
                && r.all_joined == Some(true)
                && r.startup_s.is_some_and(|s| s <= 5.0)
        }),
    });
    let multi = rows
        .iter()
        .find(|r| r.agents == 10_000 && r.variant.starts_with("nodswarm-k"));
    t.push(Target {
        what: "10 000 agents in multi-agent processes".into(),
        wanted: ">= 10 ticks/s, <= 64 KiB per agent".into(),
        measured: multi.map_or("-".into(), |r| {
            format!(
                "{:.1} ticks/s, {:.0} KiB per agent",
                r.ticks_per_s,
                r.pss_kib_per_agent.unwrap_or(f64::NAN)
            )
        }),
        met: multi.map(|r| r.ticks_per_s >= 10.0 && r.pss_kib_per_agent.is_some_and(|k| k <= 64.0)),
    });
    // The binary's pages are shared by every agent process: the largest swarm of
    // single-agent processes is where the private part shows.
    let largest = rows
        .iter()
        .filter(|r| r.variant == "nodswarm" && r.pss_kib_per_process.is_some())
        .max_by_key(|r| r.agents);
    t.push(Target {
        what: "private memory per single-agent process (largest swarm)".into(),
        wanted: "<= 1.5 MiB".into(),
        measured: largest.map_or("-".into(), |r| {
            format!(
                "{:.2} MiB at {} agents",
                r.pss_kib_per_process.unwrap_or(0) as f64 / 1024.0,
                r.agents
            )
        }),
        met: largest.map(|r| r.pss_kib_per_process.is_some_and(|k| k <= 1536)),
    });
    t
}

/// Ticks per second against the swarm size, both on log10 scales, one curve per variant,
/// and the bare bus's ceiling for one agent.
fn plot(out: &Path, bus: &RoundTrip, rows: &[Row]) -> Result<()> {
    let mut labels: Vec<&str> = rows.iter().map(|r| r.variant.as_str()).collect();
    labels.dedup();
    labels.sort_unstable();
    labels.dedup();
    let curves: Vec<Curve<'_>> = labels
        .iter()
        .map(|label| Curve {
            label,
            points: rows
                .iter()
                .filter(|r| r.variant == *label && r.ticks_per_s > 0.0)
                .map(|r| (f64::from(r.agents).log10(), r.ticks_per_s.log10()))
                .collect(),
        })
        .collect();
    plots::lines(
        out,
        "scale",
        "lockstep ticks per second against the swarm size",
        ("log10 agents", "log10 ticks/s"),
        &curves,
        &[(0.0, bus.ceiling_ticks_per_s.log10())],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(flags: &[&str]) -> ScaleBenchArgs {
        let mut line = vec!["nodswarm", "bench", "scale"];
        line.extend(flags);
        let Command::Bench(crate::cli::bench::BenchCommand::Scale(a)) =
            Cli::try_parse_from(line).expect("parses").command
        else {
            panic!("not bench scale");
        };
        a
    }

    #[test]
    fn each_size_runs_sim_echo_null_and_nodswarm_and_big_ones_also_in_shared_processes() {
        let plan =
            Plan::from_args(&args(&["--agents", "10,1000,10000", "--out", "o"])).expect("valid");
        let labels = |n| {
            plan.variants(n)
                .into_iter()
                .map(Variant::label)
                .collect::<Vec<_>>()
        };
        assert_eq!(labels(10), ["sim", "echo", "null", "nodswarm"]);
        assert_eq!(
            labels(1000),
            [
                "sim",
                "echo",
                "null",
                "nodswarm",
                "null-k100",
                "nodswarm-k100"
            ]
        );
        let both = Plan::from_args(&args(&[
            "--agents",
            "10",
            "--transport",
            "tcp,unix",
            "--out",
            "o",
        ]))
        .expect("valid");
        let both: Vec<String> = both.variants(10).into_iter().map(Variant::label).collect();
        assert_eq!(
            both,
            [
                "sim",
                "echo",
                "null",
                "nodswarm",
                "null/unix",
                "nodswarm/unix"
            ]
        );
        // 10 000 is above --single-up-to: no single-agent processes, so no echo.
        assert_eq!(labels(10000), ["sim", "null-k100", "nodswarm-k100"]);
        // About 40 000 agent-steps, within 200 to 4 000 ticks.
        assert_eq!(
            (plan.ticks(1), plan.ticks(100), plan.ticks(1000)),
            (4000, 400, 200)
        );
        let e = Plan::from_args(&args(&["--agents", "0"])).expect_err("0 agents");
        assert!(e.to_string().starts_with("--agents: 1 to"));
    }

    #[test]
    fn a_run_line_is_the_scale_scenario_for_the_planned_ticks() {
        let tmp = tempfile::tempdir().expect("temp dir");
        let out = tmp.path().display().to_string();
        let plan = Plan::from_args(&args(&["--agents", "48", "--ticks", "120", "--out", &out]))
            .expect("valid");
        let cfg = run_config(
            &plan,
            48,
            Variant::Null {
                per_process: 1,
                transport: Transport::Tcp,
            },
        )
        .expect("valid");
        assert!(cfg.null_agents && cfg.quiet);
        assert_eq!((cfg.scenario.robots.count, cfg.scenario.ticks()), (48, 120));
        let default = nodswarm_world_core::Scenario::default_scenario();
        assert!(cfg.scenario.arena.half_width_m > default.arena.half_width_m);
        let multi = run_config(
            &plan,
            48,
            Variant::Nodswarm {
                per_process: 8,
                transport: Transport::Unix,
            },
        )
        .expect("valid");
        assert_eq!(multi.agent_hosts().len(), 6);
        assert_eq!(multi.transport, Transport::Unix);
        assert!(multi.out.ends_with("runs/nodswarm-k8-unix-48"));
    }

    fn row(variant: &str, agents: u32, ticks_per_s: f64) -> Row {
        Row {
            variant: variant.into(),
            agents,
            processes: agents as usize,
            ticks: 100,
            ticks_per_s,
            agent_steps_per_s: ticks_per_s * f64::from(agents),
            tick_p50_ms: None,
            tick_p99_ms: None,
            startup_s: Some(3.0),
            all_joined: Some(true),
            pss_kib_per_process: Some(1400),
            pss_kib_per_agent: Some(1400.0),
            cpu_us_per_agent_step: None,
            switches_per_agent_step: None,
            deaths: 0,
            rejoins: 0,
            missed_commands: 0,
            vs_echo: None,
        }
    }

    #[test]
    fn null_and_nodswarm_are_set_against_the_echo_of_their_own_size_only() {
        let rows = [row("echo", 10, 200.0), row("echo", 100, 40.0)];
        let ratio = |variant: &str, agents: u32, ticks_per_s: f64| {
            vs_echo(&rows, &row(variant, agents, ticks_per_s))
        };
        assert_eq!(ratio("nodswarm", 10, 150.0), Some(0.75)); // 150 / 200
        assert_eq!(ratio("null", 100, 50.0), Some(1.25)); // 50 / 40
                                                          // No echo at 1 000; shared processes and the reference are not set against it.
        assert_eq!(ratio("nodswarm", 1000, 8.0), None);
        assert_eq!(ratio("nodswarm-k2", 10, 300.0), None);
        assert_eq!(ratio("sim", 10, 9000.0), None);
    }

    #[test]
    fn targets_compare_with_the_floor_of_the_same_size_and_say_what_was_not_measured() {
        let bus = RoundTrip {
            frame_bytes: 60,
            rounds: 10,
            p50_us: 400.0,
            p99_us: 900.0,
            ceiling_ticks_per_s: 2500.0,
        };
        let rows = [
            row("null", 1, 2600.0),
            row("nodswarm", 1, 1900.0),
            row("null", 100, 200.0),
            row("nodswarm", 100, 139.0),
        ];
        let t = targets(&bus, &rows);
        let met = |what: &str| t.iter().find(|t| t.what.starts_with(what)).expect(what).met;
        assert_eq!(met("1 agent against the bare bus"), Some(true)); // 1900 >= 1875
        assert_eq!(met("1 agents against the null"), Some(true));
        assert_eq!(met("100 agents against the null"), Some(false)); // 139 < 140
        let multi = [row("null-k10", 100, 300.0), row("nodswarm-k10", 100, 290.0)];
        let t = targets(&bus, &multi);
        let same_split = t
            .iter()
            .find(|t| t.what.contains("10 per process"))
            .expect("k10");
        assert_eq!(same_split.met, Some(true));
        assert_eq!(met("1 000 agent processes"), None);
        assert_eq!(met("10 000 agents"), None);
        assert_eq!(met("private memory"), Some(true));
    }
}
