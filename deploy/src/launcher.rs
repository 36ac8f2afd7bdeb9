//! `nodswarm run`: starts a world, a monitor and one agent process per robot, all children
//! of this executable, each with its own log file; shows progress; stops every child on
//! Ctrl-C or on a failure; prints the allocation summary.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use nodswarm_monitor_core::Summary;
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
    /// Starts `exe args`; its output goes to `log`, appended to when `append` (a restart).
    fn spawn(
        exe: &Path,
        name: String,
        args: &[String],
        log: PathBuf,
        agent: bool,
        append: bool,
    ) -> Result<Self> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .write(true)
            .append(append)
            .truncate(!append)
            .open(&log)
            .with_context(|| format!("opening log file {}", log.display()))?;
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

    /// Sends `signal`, unless the child was reaped already (its pid may then belong to
    /// another process).
    fn signal(&self, signal: Signal) {
        if let Some(Ok(pid)) = self.child.id().map(i32::try_from) {
            let _ = kill(Pid::from_raw(pid), signal);
        }
    }

    fn terminate(&self) {
        self.signal(Signal::SIGTERM);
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

/// Starts the run's processes as children of this executable, each logging to its own
/// file (appended to on a restart).
struct Spawner {
    exe: PathBuf,
    logs: PathBuf,
    out: PathBuf,
    endpoint: String,
    run_name: String,
    scenario_path: PathBuf,
    /// The world's state folder, unless `--no-checkpoint`.
    world_state: Option<PathBuf>,
    agent_state: Option<PathBuf>,
    deadline_ms: u64,
    join_timeout_s: f64,
    resume_grace_s: f64,
    realtime: bool,
    durable: bool,
    lease_ms: u64,
    trajectory_every: u64,
    /// The `secure init` folder: every process gets its own configuration from it.
    secure: Option<PathBuf>,
}

impl Spawner {
    fn common(&self, mut v: Vec<String>) -> Vec<String> {
        v.extend([
            "--connect".into(),
            self.endpoint.clone(),
            "--run".into(),
            self.run_name.clone(),
        ]);
        v
    }

    fn world(&self, resume: bool) -> Result<Proc> {
        let mut a = vec!["world".to_owned()];
        match (&self.world_state, resume) {
            (Some(dir), true) => a.extend(["--resume".into(), dir.display().to_string()]),
            (None, true) => bail!("cannot resume a world run with --no-checkpoint"),
            (state, false) => {
                a.extend([
                    "--scenario".into(),
                    self.scenario_path.display().to_string(),
                ]);
                if let Some(dir) = state {
                    a.extend(["--state-dir".into(), dir.display().to_string()]);
                }
            }
        }
        a.extend([
            "--listen".into(),
            self.endpoint.clone(),
            "--run".into(),
            self.run_name.clone(),
            "--wait-monitor".into(),
            "--deadline-ms".into(),
            self.deadline_ms.to_string(),
            "--join-timeout-s".into(),
            self.join_timeout_s.to_string(),
            "--resume-grace-s".into(),
            self.resume_grace_s.to_string(),
        ]);
        if self.realtime {
            a.push("--realtime".into());
        }
        if self.durable {
            a.push("--durable".into());
        }
        if let Some(dir) = &self.secure {
            a.extend([
                "--config".into(),
                crate::secure::world_config(dir).display().to_string(),
            ]);
        }
        Proc::spawn(
            &self.exe,
            "world".into(),
            &a,
            self.logs.join("world.log"),
            false,
            resume,
        )
    }

    fn monitor(&self, resume: bool) -> Result<Proc> {
        let mut a = vec![
            "monitor".to_owned(),
            "--out".into(),
            self.out.display().to_string(),
            "--trajectory-every".into(),
            self.trajectory_every.to_string(),
        ];
        if resume {
            a.push("--resume".into());
        }
        if let Some(dir) = &self.secure {
            a.extend([
                "--config".into(),
                crate::secure::monitor_config(dir).display().to_string(),
            ]);
        }
        Proc::spawn(
            &self.exe,
            "monitor".into(),
            &self.common(a),
            self.logs.join("monitor.log"),
            false,
            resume,
        )
    }

    fn agent(&self, id: u32, restart: bool) -> Result<Proc> {
        let mut a = vec![
            "agent".to_owned(),
            "--id".into(),
            id.to_string(),
            "--lease-ms".into(),
            self.lease_ms.to_string(),
        ];
        if let Some(dir) = &self.agent_state {
            a.extend(["--state-dir".into(), dir.display().to_string()]);
        }
        if let Some(dir) = &self.secure {
            a.extend([
                "--config".into(),
                crate::secure::agent_config(dir, id).display().to_string(),
            ]);
        }
        Proc::spawn(
            &self.exe,
            format!("agent {id}"),
            &self.common(a),
            self.logs.join(format!("agent-{id}.log")),
            true,
            restart,
        )
    }

    /// Waits until the world accepts connections on its port, or its process ends.
    async fn world_up(&self, proc: &mut Proc, within: Duration) -> bool {
        let port = self
            .endpoint
            .rsplit(':')
            .next()
            .and_then(|p| p.parse::<u16>().ok())
            .unwrap_or(0);
        let up_by = Instant::now() + within;
        while Instant::now() < up_by {
            if std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
                return true;
            }
            if let Ok(Some(status)) = proc.child.try_wait() {
                warn!(%status, "world exited before listening");
                return false;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        false
    }
}

pub async fn run(args: RunArgs) -> Result<()> {
    let scenario = args.scenario.resolve()?;
    args.clock.validate()?;
    check_lease(args.lease_ms)?;
    crate::cli::check_resume_grace(args.resume_grace_s)?;
    let faults = args.chaos_plan()?;
    let secure = match &args.secure {
        Some(dir) => {
            let m = crate::secure::manifest(dir)?;
            if m.agents < scenario.robots.count {
                return Err(UsageError(format!(
                    "--secure {}: has users for {} agents, the run needs {}",
                    dir.display(),
                    m.agents,
                    scenario.robots.count
                ))
                .into());
            }
            Some(std::fs::canonicalize(dir).context("resolving --secure")?)
        }
        None => None,
    };
    crate::chaos::check(&faults, scenario.robots.count, scenario.duration_s)
        .map_err(|e| UsageError(format!("--chaos: {e}")))?;
    let stamp = nodswarm_protocol::wall::now_s();
    let out = crate::cli::out_dir(args.out.as_ref(), &scenario, "");
    let logs = out.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    if args.no_checkpoint
        && faults.iter().any(|f| {
            f.target == crate::chaos::Target::World && f.action == crate::chaos::Action::Kill
        })
    {
        return Err(UsageError(
            "--chaos: killing the world needs its checkpoint; drop --no-checkpoint".into(),
        )
        .into());
    }
    let world_state = out.join("world-state");
    if nodswarm_world_bus::persist::has_checkpoint(&world_state) {
        return Err(UsageError(format!(
            "--out {}: holds a previous run's world state; choose another folder",
            out.display()
        ))
        .into());
    }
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
    let mut spawner = Spawner {
        exe: std::env::current_exe().context("locating the nodswarm executable")?,
        logs: logs.clone(),
        out: out.clone(),
        endpoint: String::new(),
        run_name: run_name.clone(),
        scenario_path,
        world_state: (!args.no_checkpoint).then_some(world_state),
        agent_state: args.agent_state.then(|| out.join("agent-state")),
        deadline_ms: args.clock.deadline_ms,
        join_timeout_s: args.clock.join_timeout_s,
        resume_grace_s: args.resume_grace_s,
        realtime: args.clock.realtime,
        durable: args.durable,
        lease_ms: args.lease_ms,
        trajectory_every: args.trajectory_every,
        secure: secure.clone(),
    };

    // The world listens on a free loopback port; if another process takes the port
    // between our probe and the world's bind, try another.
    let mut world = None;
    for attempt in 1..=3 {
        let port = free_loopback_port()?;
        let link = if spawner.secure.is_some() {
            "tls"
        } else {
            "tcp"
        };
        spawner.endpoint = format!("{link}/127.0.0.1:{port}");
        if let Some(dir) = &spawner.world_state {
            let _ = std::fs::remove_dir_all(dir);
        }
        let mut proc = spawner.world(false)?;
        if spawner.world_up(&mut proc, Duration::from_secs(60)).await {
            world = Some(proc);
            break;
        }
        proc.stop(Duration::from_secs(2)).await;
        if attempt == 3 {
            bail!(
                "the world did not come up on {}; last lines of {}:\n{}",
                spawner.endpoint,
                proc.log.display(),
                tail(&proc.log, 15)
            );
        }
    }
    let mut world = world.context("world not started")?;
    let mut monitor = spawner.monitor(false)?;
    let mut agents = Vec::with_capacity(scenario.robots.count as usize);
    for id in 0..scenario.robots.count {
        match spawner.agent(id, false) {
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
        faults = faults.len(),
        "swarm started"
    );

    let mut procs = Procs {
        world,
        monitor,
        agents,
    };
    let outcome = supervise(&args, &scenario, &out, &spawner, &mut procs, faults).await;
    stop_all(&mut procs.world, &mut procs.monitor, &mut procs.agents).await;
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

struct Procs {
    world: Proc,
    monitor: Proc,
    agents: Vec<Proc>,
}

async fn stop_all(world: &mut Proc, monitor: &mut Proc, agents: &mut [Proc]) {
    // A stopped (SIGSTOP) process cannot act on SIGTERM: continue everyone first.
    for p in agents.iter().chain([&*world, &*monitor]) {
        p.signal(Signal::SIGCONT);
    }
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

/// What a fault does when its `after` has passed.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Recovery {
    Restart(Who),
    Cont(Who),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Who {
    World,
    Monitor,
    Agent(u32),
}

impl std::fmt::Display for Who {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Who::World => write!(f, "world"),
            Who::Monitor => write!(f, "monitor"),
            Who::Agent(id) => write!(f, "agent {id}"),
        }
    }
}

/// The fault plan as it unfolds: faults not yet due, recoveries not yet due, and the
/// reports the world has not yet acknowledged (it logs each as an event).
struct Chaos {
    faults: std::collections::VecDeque<crate::chaos::Fault>,
    recoveries: Vec<(Instant, Recovery)>,
    reports: std::collections::VecDeque<nodswarm_protocol::FaultReport>,
    rng: rand_chacha::ChaCha8Rng,
    world_down: bool,
    monitor_down: bool,
    /// Agents the launcher itself killed or stopped (their exit is not news).
    agents_down: std::collections::BTreeSet<u32>,
    /// Report ids: a random base (a restarted launcher would not collide), then +1.
    next_report_id: u64,
}

impl Chaos {
    fn report(&mut self, what: String, agents: Vec<u32>) {
        info!(fault = what, ?agents, "chaos");
        self.next_report_id += 1;
        self.reports.push_back(nodswarm_protocol::FaultReport {
            id: self.next_report_id,
            what,
            agents,
            wall_ms: nodswarm_protocol::wall::now_ms(),
        });
    }

    /// Injects every fault due at simulated time `t_s`.
    fn inject_due(&mut self, t_s: f64, procs: &mut Procs) {
        use crate::chaos::{Action, Target};
        use rand::seq::IndexedRandom as _;
        while self.faults.front().is_some_and(|f| f.at_s <= t_s + 1e-9) {
            let Some(f) = self.faults.pop_front() else {
                break;
            };
            let whos: Vec<Who> = match f.target {
                // A target that is down already (killed or stopped, its recovery pending)
                // is skipped: one fault at a time per process.
                Target::World if self.world_down => vec![],
                Target::Monitor if self.monitor_down => vec![],
                Target::Agent(id) if self.agents_down.contains(&id) => vec![],
                Target::World => vec![Who::World],
                Target::Monitor => vec![Who::Monitor],
                Target::Agent(id) => vec![Who::Agent(id)],
                Target::Agents(_) | Target::Percent(_) => {
                    let up: Vec<u32> = (0..procs.agents.len() as u32)
                        .filter(|id| !self.agents_down.contains(id))
                        .collect();
                    let k = crate::chaos::count_of(f.target, procs.agents.len()).min(up.len());
                    let mut chosen: Vec<u32> =
                        up.choose_multiple(&mut self.rng, k).copied().collect();
                    chosen.sort_unstable();
                    chosen.into_iter().map(Who::Agent).collect()
                }
            };
            let signal = match f.action {
                Action::Kill => Signal::SIGKILL,
                Action::Stop => Signal::SIGSTOP,
            };
            let mut hit = Vec::new();
            for who in &whos {
                let proc = match who {
                    Who::World => {
                        self.world_down = true;
                        &procs.world
                    }
                    Who::Monitor => {
                        self.monitor_down = true;
                        &procs.monitor
                    }
                    Who::Agent(id) => {
                        self.agents_down.insert(*id);
                        hit.push(*id);
                        &procs.agents[*id as usize]
                    }
                };
                proc.signal(signal);
                if let Some(after) = f.recover_after_s {
                    let at = Instant::now() + Duration::from_secs_f64(after);
                    self.recoveries.push((
                        at,
                        match f.action {
                            Action::Kill => Recovery::Restart(*who),
                            Action::Stop => Recovery::Cont(*who),
                        },
                    ));
                }
            }
            let what = match (&f.target, whos.as_slice()) {
                (_, []) => {
                    warn!(fault = f.text, "target already down: skipped");
                    format!("skipped (target already down): {}", f.text)
                }
                (Target::Agents(_) | Target::Percent(_), _) => format!("{} {}", f.action, f.target),
                (_, [who]) => format!("{} {who}", f.action),
                _ => f.text.clone(),
            };
            self.report(format!("{what} at t = {t_s:.2} s"), hit);
        }
    }

    /// Restarts or continues whatever is due.
    async fn recover_due(&mut self, spawner: &Spawner, procs: &mut Procs) -> Result<()> {
        let now = Instant::now();
        let due: Vec<Recovery> = self
            .recoveries
            .iter()
            .filter(|(at, _)| *at <= now)
            .map(|(_, r)| *r)
            .collect();
        self.recoveries.retain(|(at, _)| *at > now);
        for r in due {
            match r {
                Recovery::Cont(who) => {
                    let proc = match who {
                        Who::World => &procs.world,
                        Who::Monitor => &procs.monitor,
                        Who::Agent(id) => &procs.agents[id as usize],
                    };
                    proc.signal(Signal::SIGCONT);
                    match who {
                        Who::World => self.world_down = false,
                        Who::Monitor => self.monitor_down = false,
                        Who::Agent(id) => {
                            self.agents_down.remove(&id);
                        }
                    }
                    self.report(format!("cont {who}"), agent_list(who));
                }
                Recovery::Restart(Who::World) => {
                    let _ = procs.world.child.wait().await;
                    // The port may be briefly unavailable after the kill: retry.
                    let mut attempt = 0;
                    loop {
                        attempt += 1;
                        let mut proc = spawner.world(true)?;
                        if spawner.world_up(&mut proc, Duration::from_secs(10)).await {
                            procs.world = proc;
                            break;
                        }
                        proc.stop(Duration::from_secs(2)).await;
                        if attempt == 10 {
                            bail!(
                                "the restarted world did not come up; last lines of {}:\n{}",
                                proc.log.display(),
                                tail(&proc.log, 15)
                            );
                        }
                        tokio::time::sleep(Duration::from_millis(200)).await;
                    }
                    self.world_down = false;
                    self.report("restart world (resume)".into(), Vec::new());
                }
                Recovery::Restart(Who::Monitor) => {
                    let _ = procs.monitor.child.wait().await;
                    procs.monitor = spawner.monitor(true)?;
                    self.monitor_down = false;
                    self.report("restart monitor (resume)".into(), Vec::new());
                }
                Recovery::Restart(Who::Agent(id)) => {
                    let _ = procs.agents[id as usize].child.wait().await;
                    procs.agents[id as usize] = spawner.agent(id, true)?;
                    self.agents_down.remove(&id);
                    self.report(format!("restart agent {id}"), vec![id]);
                }
            }
        }
        Ok(())
    }

    /// Hands the world the reports it has not acknowledged yet, in order.
    async fn deliver(&mut self, session: &zenoh::Session, keys: &nodswarm_protocol::keys::Keys) {
        while let Some(report) = self.reports.front() {
            if self.world_down {
                return;
            }
            let Ok(bytes) = codec::encode(report) else {
                self.reports.pop_front();
                continue;
            };
            let Ok(replies) = session
                .get(keys.world_fault())
                .payload(bytes)
                .timeout(Duration::from_secs(1))
                .await
            else {
                return;
            };
            let acked = match replies.recv_async().await {
                Ok(reply) => reply
                    .result()
                    .ok()
                    .and_then(|s| {
                        codec::decode::<nodswarm_protocol::FaultAck>(&s.payload().to_bytes()).ok()
                    })
                    .is_some(),
                Err(_) => false,
            };
            if !acked {
                return;
            }
            self.reports.pop_front();
        }
    }
}

fn agent_list(who: Who) -> Vec<u32> {
    match who {
        Who::Agent(id) => vec![id],
        _ => Vec::new(),
    }
}

async fn supervise(
    args: &RunArgs,
    scenario: &nodswarm_world_core::Scenario,
    out: &Path,
    spawner: &Spawner,
    procs: &mut Procs,
    faults: Vec<crate::chaos::Fault>,
) -> Result<()> {
    use rand::SeedableRng as _;
    let observer = ZenohArgs {
        connect: vec![spawner.endpoint.clone()],
        run: spawner.run_name.clone(),
        config: spawner
            .secure
            .as_deref()
            .map(crate::secure::operator_config),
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
    let mut chaos = Chaos {
        faults: faults.into(),
        recoveries: Vec::new(),
        reports: Default::default(),
        // Which agents "kill 20% agents" hits: the run's seed decides.
        rng: rand_chacha::ChaCha8Rng::seed_from_u64(scenario.seed ^ 0x00c4_a05e),
        world_down: false,
        monitor_down: false,
        agents_down: Default::default(),
        next_report_id: nodswarm_protocol::wall::session_token() >> 16,
    };
    let mut rate: Option<(Instant, u64)> = None;
    let mut ticks_per_s = 0.0f64;
    let mut resources_written = false;
    let mut dead_agents = vec![false; procs.agents.len()];
    let mut monitor_done = false;
    let mut refresh = tokio::time::interval(Duration::from_millis(50));
    let mut last_bar = Instant::now();
    // Ctrl-C (SIGINT) or SIGTERM: stop every child, then report.
    let interrupted = crate::roles::shutdown_on_signals()?;
    let result = loop {
        tokio::select! {
            _ = interrupted.cancelled() => break Err(anyhow::anyhow!("interrupted: stopped every process")),
            status = procs.world.child.wait(), if !chaos.world_down => {
                match status {
                    Ok(s) if s.success() => break Ok(()),
                    Ok(s) => break Err(anyhow::anyhow!(
                        "the world exited with {s}; last lines of {}:\n{}",
                        procs.world.log.display(), tail(&procs.world.log, 15))),
                    Err(e) => break Err(anyhow::anyhow!("waiting for the world: {e}")),
                }
            }
            status = procs.monitor.child.wait(), if !monitor_done && !chaos.monitor_down => {
                match status {
                    // The monitor ends when it has the world's final state; the world
                    // lingers a moment after that.
                    Ok(s) if s.success() => monitor_done = true,
                    other => break Err(anyhow::anyhow!(
                        "the monitor exited early ({}); last lines of {}:\n{}",
                        other.map_or("unknown status".to_owned(), |s| s.to_string()),
                        procs.monitor.log.display(), tail(&procs.monitor.log, 15))),
                }
            }
            sample = states.recv_async() => {
                let Ok(sample) = sample else { continue };
                let now = Instant::now();
                // Decoding a big state every tick costs the world CPU on a small machine:
                // only when a fault is pending (its time must be hit closely) or the bar
                // is due.
                if chaos.faults.is_empty() && now.duration_since(last_bar) < Duration::from_millis(200) {
                    continue;
                }
                let Ok(state) = codec::decode::<WorldState>(&sample.payload().to_bytes()) else { continue };
                // Faults hit a running run only (check() keeps them before the end).
                if !state.finished {
                    chaos.inject_due(state.t_s, procs);
                }
                match rate {
                    Some((t0, k0)) if now.duration_since(t0) >= Duration::from_secs(1) => {
                        ticks_per_s = (state.tick.saturating_sub(k0)) as f64 / now.duration_since(t0).as_secs_f64();
                        rate = Some((now, state.tick));
                    }
                    None => rate = Some((now, state.tick)),
                    _ => {}
                }
                if now.duration_since(last_bar) >= Duration::from_millis(200) || state.finished {
                    last_bar = now;
                    let alive = state.robots.iter().filter(|r| r.alive).count();
                    let collected: u64 = state.patches.iter().map(|p| p.collected).sum();
                    bar.set_position(state.tick);
                    bar.set_message(format!(
                        "t {:.1}/{:.1} s | {:.0} ticks/s | alive {}/{} | collected {}",
                        state.t_s, scenario.duration_s, ticks_per_s, alive, state.robots.len(), collected
                    ));
                }
                if !resources_written && state.tick * 2 >= ticks_total {
                    resources_written = true;
                    write_resources(out, &state, &procs.world, &procs.monitor, &procs.agents);
                }
            }
            _ = refresh.tick() => {
                if let Err(e) = chaos.recover_due(spawner, procs).await {
                    break Err(e);
                }
                chaos.deliver(&session, &keys).await;
                for (i, a) in procs.agents.iter_mut().enumerate() {
                    if chaos.agents_down.contains(&(i as u32)) {
                        continue;
                    }
                    match a.child.try_wait() {
                        Ok(Some(status)) if !dead_agents[i] => {
                            dead_agents[i] = true;
                            if !status.success() {
                                warn!(agent = i, %status, log = %a.log.display(), "agent process ended");
                            }
                        }
                        Ok(None) => dead_agents[i] = false,
                        _ => {}
                    }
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
    let monitor = &mut procs.monitor;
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
