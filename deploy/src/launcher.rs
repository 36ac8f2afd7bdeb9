//! `nodswarm run`: starts a world, a monitor and one agent process per robot, all children
//! of this executable, each with its own log file; shows progress; stops every child on
//! Ctrl-C or on a failure; prints the allocation summary.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use nodswarm_monitor::Summary;
use nodswarm_protocol::keys::RunName;
use nodswarm_protocol::{codec, WorldState};
use serde::Serialize;
use tokio::process::{Child, Command};
use tokio::time::Instant;
use tracing::{info, warn};
use zenoh::handlers::RingChannel;

use crate::cli::{check_lease, RunArgs};
use crate::zenoh_cfg::{Role, ZenohArgs};
use crate::UsageError;

/// Agents hand Zenoh's internal runtimes over to one small one: half the threads, and
/// about twice the lockstep throughput on two cores (measured; see the README).
const AGENT_ZENOH_RUNTIME: &str =
    "(rx:(handover:app),tx:(handover:app),net:(handover:app),acc:(handover:app),app:(worker_threads:1))";

struct Proc {
    name: String,
    child: Child,
    pid: u32,
    log: PathBuf,
}

impl Proc {
    fn spawn(exe: &Path, name: String, args: &[String], log: PathBuf, agent: bool) -> Result<Self> {
        let file = std::fs::File::create(&log)
            .with_context(|| format!("creating log file {}", log.display()))?;
        let err = file.try_clone().context("duplicating a log file handle")?;
        let mut cmd = Command::new(exe);
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(file)
            .stderr(err)
            // Own process group: a terminal's Ctrl-C reaches only the launcher, which then
            // stops the children in order.
            .process_group(0)
            .kill_on_drop(true);
        if agent && std::env::var_os("ZENOH_RUNTIME").is_none() {
            cmd.env("ZENOH_RUNTIME", AGENT_ZENOH_RUNTIME);
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("starting {name} ({})", exe.display()))?;
        let pid = child.id().unwrap_or(0);
        Ok(Self {
            name,
            child,
            pid,
            log,
        })
    }

    /// SIGTERM, unless the child was reaped already (its pid may then belong to another).
    fn terminate(&self) {
        if let Some(Ok(pid)) = self.child.id().map(i32::try_from) {
            let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
        }
    }

    /// SIGTERM, then SIGKILL after `grace`.
    async fn stop(&mut self, grace: Duration) {
        if matches!(self.child.try_wait(), Ok(Some(_))) {
            return;
        }
        self.terminate();
        if tokio::time::timeout(grace, self.child.wait())
            .await
            .is_err()
        {
            warn!(process = self.name, "did not stop on SIGTERM; killing it");
            let _ = self.child.kill().await;
        }
    }
}

/// The last lines of a log, to show with a failure.
fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

fn free_loopback_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free port")?;
    Ok(l.local_addr()?.port())
}

/// Proportional and resident memory of one process, from /proc (Linux).
#[derive(Debug, Clone, Copy, Serialize)]
struct Memory {
    pss_kib: u64,
    rss_kib: u64,
}

fn memory_of(pid: u32) -> Option<Memory> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/smaps_rollup")).ok()?;
    let field = |name: &str| {
        text.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse().ok())
    };
    Some(Memory {
        pss_kib: field("Pss:")?,
        rss_kib: field("Rss:")?,
    })
}

fn median(mut v: Vec<u64>) -> u64 {
    v.sort_unstable();
    v.get(v.len() / 2).copied().unwrap_or(0)
}

#[derive(Debug, Serialize)]
struct Resources {
    agents_sampled: usize,
    agent_pss_kib_median: u64,
    agent_rss_kib_median: u64,
    world: Option<Memory>,
    monitor: Option<Memory>,
    sampled_at_tick: u64,
}

pub async fn run(args: RunArgs) -> Result<()> {
    let scenario = args.scenario.resolve()?;
    args.clock.validate()?;
    check_lease(args.lease_ms)?;
    let stamp = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let out = crate::cli::out_dir(args.out.as_ref(), &scenario, "");
    let logs = out.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    let scenario_path = out.join("scenario.toml");
    std::fs::write(
        &scenario_path,
        toml::to_string(&scenario).context("serializing the scenario")?,
    )
    .with_context(|| format!("writing {}", scenario_path.display()))?;

    let run_name = args.run.clone().unwrap_or_else(|| {
        let base: String = scenario
            .name
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
            .take(32)
            .collect();
        format!("{base}-{}-{stamp}", std::process::id())
    });
    RunName::new(&run_name).map_err(|e| UsageError(format!("--run: {e}")))?;
    let exe = std::env::current_exe().context("locating the nodswarm executable")?;

    // The world listens on a free loopback port; if another process takes the port
    // between our probe and the world's bind, try another.
    let mut world = None;
    let mut endpoint = String::new();
    for attempt in 1..=3 {
        let port = free_loopback_port()?;
        endpoint = format!("tcp/127.0.0.1:{port}");
        let mut world_args = vec![
            "world".to_owned(),
            "--scenario".into(),
            scenario_path.display().to_string(),
            "--listen".into(),
            endpoint.clone(),
            "--run".into(),
            run_name.clone(),
            "--wait-monitor".into(),
            "--deadline-ms".into(),
            args.clock.deadline_ms.to_string(),
            "--join-timeout-s".into(),
            args.clock.join_timeout_s.to_string(),
        ];
        if args.clock.realtime {
            world_args.push("--realtime".into());
        }
        let mut proc = Proc::spawn(
            &exe,
            "world".into(),
            &world_args,
            logs.join("world.log"),
            false,
        )?;
        let up_by = Instant::now() + Duration::from_secs(60);
        let mut up = false;
        while Instant::now() < up_by {
            if std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
                up = true;
                break;
            }
            if let Ok(Some(status)) = proc.child.try_wait() {
                warn!(attempt, %status, "world exited before listening");
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        if up {
            world = Some(proc);
            break;
        }
        proc.stop(Duration::from_secs(2)).await;
        if attempt == 3 {
            bail!(
                "the world did not come up on {endpoint}; last lines of {}:\n{}",
                proc.log.display(),
                tail(&proc.log, 15)
            );
        }
    }
    let mut world = world.context("world not started")?;
    let common = |extra: &[String]| -> Vec<String> {
        let mut v = extra.to_vec();
        v.extend([
            "--connect".into(),
            endpoint.clone(),
            "--run".into(),
            run_name.clone(),
        ]);
        v
    };
    let mut monitor = Proc::spawn(
        &exe,
        "monitor".into(),
        &common(&[
            "monitor".into(),
            "--out".into(),
            out.display().to_string(),
            "--trajectory-every".into(),
            args.trajectory_every.to_string(),
        ]),
        logs.join("monitor.log"),
        false,
    )?;
    let mut agents = Vec::with_capacity(scenario.robots.count as usize);
    for id in 0..scenario.robots.count {
        let a = common(&[
            "agent".into(),
            "--id".into(),
            id.to_string(),
            "--lease-ms".into(),
            args.lease_ms.to_string(),
        ]);
        match Proc::spawn(
            &exe,
            format!("agent {id}"),
            &a,
            logs.join(format!("agent-{id}.log")),
            true,
        ) {
            Ok(p) => agents.push(p),
            Err(e) => {
                warn!("{e:#}");
                stop_all(&mut world, &mut monitor, &mut agents).await;
                return Err(e);
            }
        }
        // Let the router accept in batches rather than all at once.
        if id % 50 == 49 {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
    info!(
        agents = agents.len(),
        out = %out.display(),
        run = run_name,
        "swarm started"
    );

    let outcome = supervise(
        &args,
        &scenario,
        &out,
        &endpoint,
        &run_name,
        &mut world,
        &mut monitor,
        &mut agents,
    )
    .await;
    stop_all(&mut world, &mut monitor, &mut agents).await;
    outcome?;

    let text = std::fs::read_to_string(out.join("summary.json"))
        .with_context(|| format!("reading {}", out.join("summary.json").display()))?;
    let summary: Summary = serde_json::from_str(&text).context("parsing summary.json")?;
    crate::report::write(&out, &scenario, &summary).context("writing the report")?;
    print_summary(&summary, &out);
    if !summary.finished {
        bail!("the run did not finish; see {}", logs.display());
    }
    Ok(())
}

async fn stop_all(world: &mut Proc, monitor: &mut Proc, agents: &mut [Proc]) {
    // Agents first (they only hold still without a world), then the world, then the
    // monitor, which writes its files on SIGTERM.
    for a in agents.iter() {
        a.terminate();
    }
    let grace = Instant::now() + Duration::from_secs(5);
    for a in agents.iter_mut() {
        let left = grace.saturating_duration_since(Instant::now());
        if tokio::time::timeout(left, a.child.wait()).await.is_err() {
            let _ = a.child.kill().await;
        }
    }
    world.stop(Duration::from_secs(5)).await;
    monitor.stop(Duration::from_secs(10)).await;
}

#[allow(clippy::too_many_arguments)]
async fn supervise(
    args: &RunArgs,
    scenario: &nodswarm_world::Scenario,
    out: &Path,
    endpoint: &str,
    run_name: &str,
    world: &mut Proc,
    monitor: &mut Proc,
    agents: &mut [Proc],
) -> Result<()> {
    let observer = ZenohArgs {
        connect: vec![endpoint.to_owned()],
        run: run_name.to_owned(),
        ..ZenohArgs::default()
    };
    let keys = observer.keys()?;
    let session = zenoh::open(observer.config(Role::Client)?)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .context("opening the launcher's Zenoh session")?;
    let states = session
        .declare_subscriber(keys.world_state())
        .with(RingChannel::new(1))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .context("subscribing to the world state")?;

    let ticks_total = scenario.ticks();
    let bar = if args.quiet {
        ProgressBar::with_draw_target(Some(ticks_total), ProgressDrawTarget::hidden())
    } else {
        ProgressBar::new(ticks_total)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:30.cyan/blue} {msg}")
            .expect("static template")
            .progress_chars("=> "),
    );
    let mut rate: Option<(Instant, u64)> = None;
    let mut ticks_per_s = 0.0f64;
    let mut resources_written = false;
    let mut dead_agents = vec![false; agents.len()];
    let mut monitor_done = false;
    let mut refresh = tokio::time::interval(Duration::from_millis(200));
    // Ctrl-C (SIGINT) or SIGTERM: stop every child, then report.
    let interrupted = crate::roles::shutdown_on_signals()?;
    let result = loop {
        tokio::select! {
            _ = interrupted.cancelled() => break Err(anyhow::anyhow!("interrupted: stopped every process")),
            status = world.child.wait() => {
                match status {
                    Ok(s) if s.success() => break Ok(()),
                    Ok(s) => break Err(anyhow::anyhow!(
                        "the world exited with {s}; last lines of {}:\n{}",
                        world.log.display(), tail(&world.log, 15))),
                    Err(e) => break Err(anyhow::anyhow!("waiting for the world: {e}")),
                }
            }
            status = monitor.child.wait(), if !monitor_done => {
                match status {
                    // The monitor ends when it has the world's final state; the world
                    // lingers a moment after that.
                    Ok(s) if s.success() => monitor_done = true,
                    other => break Err(anyhow::anyhow!(
                        "the monitor exited early ({}); last lines of {}:\n{}",
                        other.map_or("unknown status".to_owned(), |s| s.to_string()),
                        monitor.log.display(), tail(&monitor.log, 15))),
                }
            }
            _ = refresh.tick() => {
                for (i, a) in agents.iter_mut().enumerate() {
                    if !dead_agents[i] {
                        if let Ok(Some(status)) = a.child.try_wait() {
                            dead_agents[i] = true;
                            if !status.success() {
                                warn!(agent = i, %status, log = %a.log.display(), "agent process ended");
                            }
                        }
                    }
                }
                let Ok(Some(sample)) = states.try_recv() else { continue };
                let Ok(state) = codec::decode::<WorldState>(&sample.payload().to_bytes()) else { continue };
                let now = Instant::now();
                match rate {
                    Some((t0, k0)) if now.duration_since(t0) >= Duration::from_secs(1) => {
                        ticks_per_s = (state.tick.saturating_sub(k0)) as f64 / now.duration_since(t0).as_secs_f64();
                        rate = Some((now, state.tick));
                    }
                    None => rate = Some((now, state.tick)),
                    _ => {}
                }
                let alive = state.robots.iter().filter(|r| r.alive).count();
                let collected: u64 = state.patches.iter().map(|p| p.collected).sum();
                bar.set_position(state.tick);
                bar.set_message(format!(
                    "t {:.1}/{:.1} s | {:.0} ticks/s | alive {}/{} | collected {}",
                    state.t_s, scenario.duration_s, ticks_per_s, alive, state.robots.len(), collected
                ));
                if !resources_written && state.tick * 2 >= ticks_total {
                    resources_written = true;
                    write_resources(out, &state, world, monitor, agents);
                }
            }
        }
    };
    bar.finish_and_clear();
    let _ = session.close().await;
    result?;
    if monitor_done {
        return Ok(());
    }
    // The world is done: the monitor writes its files on the final state.
    match tokio::time::timeout(Duration::from_secs(30), monitor.child.wait()).await {
        Ok(Ok(s)) if s.success() => Ok(()),
        Ok(Ok(s)) => bail!(
            "the monitor exited with {s}; last lines of {}:\n{}",
            monitor.log.display(),
            tail(&monitor.log, 15)
        ),
        Ok(Err(e)) => bail!("waiting for the monitor: {e}"),
        Err(_) => bail!("the monitor did not finish within 30 s after the world"),
    }
}

fn write_resources(out: &Path, state: &WorldState, world: &Proc, monitor: &Proc, agents: &[Proc]) {
    let mems: Vec<Memory> = agents.iter().filter_map(|a| memory_of(a.pid)).collect();
    let r = Resources {
        agents_sampled: mems.len(),
        agent_pss_kib_median: median(mems.iter().map(|m| m.pss_kib).collect()),
        agent_rss_kib_median: median(mems.iter().map(|m| m.rss_kib).collect()),
        world: memory_of(world.pid),
        monitor: memory_of(monitor.pid),
        sampled_at_tick: state.tick,
    };
    let path = out.join("resources.json");
    match serde_json::to_vec_pretty(&r) {
        Ok(json) => {
            if let Err(e) = std::fs::write(&path, json) {
                warn!("cannot write {}: {e}", path.display());
            }
        }
        Err(e) => warn!("resources not serializable: {e}"),
    }
}

pub fn print_summary(s: &Summary, out: &Path) {
    println!(
        "\nnodswarm: {} ticks, {:.1} s simulated in {:.1} s wall ({:.0} ticks/s){}",
        s.ticks,
        s.sim_time_s,
        s.wall.elapsed_s,
        s.wall.ticks_per_s,
        if s.finished { "" } else { " - NOT FINISHED" }
    );
    println!(
        "agents {} (alive at end {}), patch switches {}, deaths {}, missed commands {}\n",
        s.agents,
        s.agents_alive,
        s.switches_total,
        s.deaths.len(),
        s.missed_commands
    );
    println!(
        "{:<6} {:>14} {:>8} {:>6} {:>10} {:>10}",
        "patch", "agents at end", "initial", "added", "collected", "remaining"
    );
    for p in &s.patches {
        println!(
            "{:<6} {:>14} {:>8} {:>6} {:>10} {:>10}",
            p.id, p.agents_at_end, p.initial, p.added, p.collected, p.remaining
        );
    }
    let between = s.agents - s.patches.iter().map(|p| p.agents_at_end).sum::<u32>();
    println!(
        "{:<6} {:>14} {:>8} {:>6} {:>10} {:>10}",
        "total",
        format!("{} (+{between} between)", s.agents - between),
        s.trash_initial_total,
        s.trash_added_total,
        s.trash_collected_total,
        s.trash_remaining_total
    );
    for d in &s.deaths {
        println!("agent {} died at t = {:.2} s", d.agent, d.t_s);
    }
    println!("\nwrote {}", out.display());
}
