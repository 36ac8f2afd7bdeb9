//! The echo floor of `bench scale`: a minimal lockstep swarm over Zenoh's default
//! configuration, with nothing of nodswarm in it. The world's side is a router session in
//! the benchmark's own process (as `bus.rs` does: the benchmark does nothing else while it
//! runs, so its CPU is the world's, router included); per tick it puts one
//! `FRAME_BYTES`-byte frame on each agent's key (`express`), then waits for every agent's
//! `REPLY_BYTES`-byte reply of that tick before the next. Each agent is a process
//! (`nodswarm bench echo-agent`), started as the launcher starts an agent process
//! (`launch::proc`, Zenoh's runtimes handed over to one worker, one tokio worker): one
//! client session that subscribes to its key and puts its reply from the subscriber's
//! callback. No liveliness, no queries, no join protocol: an agent has joined once it
//! answered tick 0, which the world puts again until it does.

use std::path::Path;
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use hdrhistogram::Histogram;
use nodswarm_protocol::keys::RunName;
use tokio::sync::mpsc;
use tokio::time::Instant;
use tracing::warn;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::Wait;

use crate::cli::bench::EchoAgentArgs;
use crate::cli::flag;
use crate::launch::proc::{Kind, Proc};
use crate::launch::{cpu_of, pss_kib_of, switches_of, PerClass};

/// The world's frame to each agent per tick, as big as the issue's.
pub(crate) const FRAME_BYTES: usize = 120;
/// Each agent's reply per tick.
pub(crate) const REPLY_BYTES: usize = 48;
/// Echo processes started and not yet answering at any time (as `run --launch-window`).
const LAUNCH_WINDOW: usize = 32;
/// The join fails when no further agent answered tick 0 for this long.
const JOIN_STALL: Duration = Duration::from_secs(30);
/// How often the world puts tick 0 again to the agents that have not answered it.
const JOIN_RETRY: Duration = Duration::from_millis(100);

/// One echo run, measured over the steady window (a quarter to three quarters of the
/// ticks, as the launcher measures a run).
#[derive(Debug, Clone)]
pub(crate) struct EchoRun {
    pub agents: u32,
    /// Lockstep ticks run after tick 0 (the join).
    pub ticks: u64,
    /// From the start of the first echo process to every agent's answer to tick 0.
    pub join_s: f64,
    pub ticks_per_s: f64,
    pub tick_p50_ms: f64,
    pub tick_p99_ms: f64,
    /// CPU seconds in the window: `world` is this process (router and tick loop),
    /// `agents` the echo processes summed; there is no monitor and no launcher apart.
    pub cpu_s: PerClass,
    /// Context switches in the window, by the same classes.
    pub switches: PerClass,
    /// Median and total PSS of the echo processes at half time.
    pub pss_kib_median: Option<u64>,
    pub pss_kib_total: Option<u64>,
}

/// The keys of one echo run: the world's frame to agent `i` and the agent's reply.
struct EchoKeys {
    root: String,
}

impl EchoKeys {
    fn new(run: &str) -> Result<Self> {
        let run = RunName::new(run).map_err(|e| anyhow!("echo run name: {e}"))?;
        Ok(Self {
            root: format!("nodswarm-echo/{run}"),
        })
    }

    fn frame(&self, agent: u32) -> String {
        format!("{}/{agent}/frame", self.root)
    }

    fn reply(&self, agent: u32) -> String {
        format!("{}/{agent}/reply", self.root)
    }

    fn replies(&self) -> String {
        format!("{}/*/reply", self.root)
    }
}

/// `len` bytes: the tick and the agent's id (little-endian), then zeros.
fn message(len: usize, tick: u64, agent: u32) -> Vec<u8> {
    let mut m = vec![0u8; len];
    m[..8].copy_from_slice(&tick.to_le_bytes());
    m[8..12].copy_from_slice(&agent.to_le_bytes());
    m
}

/// The tick and the agent's id a frame or reply carries; `None` for a shorter one.
fn header(bytes: &[u8]) -> Option<(u64, u32)> {
    let tick = u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?);
    let agent = u32::from_le_bytes(bytes.get(8..12)?.try_into().ok()?);
    Some((tick, agent))
}

/// Zenoh's default configuration with `mode`, one endpoint at `endpoint_key` and
/// multicast scouting off; nothing else is set, but the router's limit of sessions
/// (1 000 by default) is raised to `sessions` if that is more.
fn default_config(
    mode: &str,
    endpoint_key: &str,
    endpoint: &str,
    sessions: u32,
) -> Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let mut set = |key: &str, value: String| -> Result<()> {
        c.insert_json5(key, &value)
            .map_err(|e| anyhow!("{e}"))
            .with_context(|| format!("setting Zenoh option {key} = {value}"))
    };
    set("mode", format!("\"{mode}\""))?;
    set(endpoint_key, format!("[\"{endpoint}\"]"))?;
    set("scouting/multicast/enabled", "false".into())?;
    if sessions > 1000 {
        set("transport/unicast/max_sessions", sessions.to_string())?;
    }
    Ok(c)
}

/// The world's side of one echo run: its session, a publisher per agent, the replies as
/// they arrive, and the echo processes.
struct World {
    session: zenoh::Session,
    endpoint: String,
    run: String,
    frames: Vec<Publisher<'static>>,
    replies: mpsc::UnboundedReceiver<(u64, u32)>,
    _subscriber: Subscriber<()>,
    procs: Vec<Proc>,
    /// The last tick each agent answered.
    answered: Vec<Option<u64>>,
}

impl World {
    /// A router session on a free loopback port, subscribed to every reply, with a
    /// publisher (`express`) on each agent's key.
    async fn open(agents: u32) -> Result<Self> {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .context("finding a free port")?
            .port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let run = format!("bench-echo-{}-{agents}", std::process::id());
        let keys = EchoKeys::new(&run)?;
        let config = default_config("router", "listen/endpoints", &endpoint, agents + 16)?;
        let session = zenoh::open(config)
            .await
            .map_err(|e| anyhow!("{e}"))
            .context("opening the echo floor's router session")?;
        let (tx, replies) = mpsc::unbounded_channel();
        let subscriber = session
            .declare_subscriber(keys.replies())
            .callback(move |sample| {
                if let Some(h) = header(&sample.payload().to_bytes()) {
                    let _ = tx.send(h);
                }
            })
            .await
            .map_err(|e| anyhow!("subscribing to the echoes' replies: {e}"))?;
        let mut frames = Vec::with_capacity(agents as usize);
        for i in 0..agents {
            let p = session
                .declare_publisher(keys.frame(i))
                .express(true)
                .await
                .map_err(|e| anyhow!("declaring the frame publisher of echo {i}: {e}"))?;
            frames.push(p);
        }
        Ok(Self {
            session,
            endpoint,
            run,
            frames,
            replies,
            _subscriber: subscriber,
            procs: Vec::new(),
            answered: vec![None; agents as usize],
        })
    }

    /// Starts echo process `i`, logging to `logs/echo-<i>.log`.
    fn spawn(&mut self, i: u32, logs: &Path) -> Result<()> {
        let exe = std::env::current_exe().context("locating this executable")?;
        let args = [
            "bench".to_owned(),
            "echo-agent".to_owned(),
            flag("--connect", &self.endpoint),
            flag("--run", &self.run),
            flag("--agent", i),
        ];
        let proc = Proc::spawn(
            &exe,
            format!("echo agent {i}"),
            &args,
            logs.join(format!("echo-{i}.log")),
            Kind::Agent { nice: 0 },
            false,
        )?;
        self.procs.push(proc);
        Ok(())
    }

    /// Puts tick `tick`'s frame to agent `i`.
    async fn put(&self, i: u32, tick: u64) -> Result<()> {
        self.frames[i as usize]
            .put(message(FRAME_BYTES, tick, i))
            .await
            .map_err(|e| anyhow!("putting tick {tick}'s frame to echo {i}: {e}"))
    }

    /// Notes one reply; whether it answers `tick` (and was not counted yet).
    fn note(&mut self, (tick_of, agent): (u64, u32), tick: u64) -> bool {
        match self.answered.get_mut(agent as usize) {
            Some(last) if tick_of == tick && *last != Some(tick) => {
                *last = Some(tick);
                true
            }
            _ => false,
        }
    }

    /// What a missing answer reports: the first agent without one, whether its process
    /// still runs, and the end of its log.
    fn missing(&mut self, tick: u64, waited: Duration) -> anyhow::Error {
        let Some(i) = self.answered.iter().position(|a| *a != Some(tick)) else {
            return anyhow!("tick {tick}: no reply was missing");
        };
        let Some(p) = self.procs.get_mut(i) else {
            return anyhow!("echo agent {i} was never started");
        };
        let state = if p.exited() {
            "has exited"
        } else {
            "still runs"
        };
        anyhow!(
            "echo agent {i} did not answer tick {tick} within {:.1} s (its process {state}); last lines of {}:\n{}",
            waited.as_secs_f64(),
            p.log.display(),
            p.tail(15)
        )
    }

    /// Ends every echo (an empty frame), waits for them 5 s at most, kills the others.
    async fn close(mut self) {
        for p in &self.frames {
            let _ = p.put(Vec::<u8>::new()).await;
        }
        let by = Instant::now() + Duration::from_secs(5);
        for p in &mut self.procs {
            let left = by.saturating_duration_since(Instant::now());
            if tokio::time::timeout(left, p.child.wait()).await.is_err() {
                let _ = p.child.kill().await;
            }
        }
        let _ = self.session.close().await;
    }
}

/// Starts the echo processes, at most `LAUNCH_WINDOW` started and not yet answering
/// tick 0, which is put again every `JOIN_RETRY` to those that have not; done when all
/// answered. Fails when none more answered for `JOIN_STALL`.
async fn join(world: &mut World, logs: &Path) -> Result<()> {
    let n = world.frames.len() as u32;
    let (mut started, mut joined) = (0u32, 0u32);
    let mut progress = Instant::now();
    while joined < n {
        while started < n && ((started - joined) as usize) < LAUNCH_WINDOW {
            world.spawn(started, logs)?;
            started += 1;
        }
        for i in 0..started {
            if world.answered[i as usize] != Some(0) {
                world.put(i, 0).await?;
            }
        }
        let retry_at = Instant::now() + JOIN_RETRY;
        while let Ok(Some(reply)) = tokio::time::timeout_at(retry_at, world.replies.recv()).await {
            if world.note(reply, 0) {
                joined += 1;
                progress = Instant::now();
            }
        }
        if progress.elapsed() > JOIN_STALL {
            return Err(world.missing(0, JOIN_STALL).context(format!(
                "{joined} of {n} echo agents joined, none more for {} s",
                JOIN_STALL.as_secs()
            )));
        }
    }
    Ok(())
}

/// One lockstep tick: a frame to every agent, then every agent's reply to it; at most
/// 10 s plus 20 ms per agent.
async fn tick(world: &mut World, tick: u64) -> Result<()> {
    let n = world.frames.len() as u32;
    for i in 0..n {
        world.put(i, tick).await?;
    }
    let limit = Duration::from_secs(10) + Duration::from_millis(20) * n;
    let by = Instant::now() + limit;
    let mut answered = 0;
    while answered < n {
        match tokio::time::timeout_at(by, world.replies.recv()).await {
            Ok(Some(reply)) => answered += u32::from(world.note(reply, tick)),
            Ok(None) => bail!("the echo floor's reply subscriber closed at tick {tick}"),
            Err(_) => return Err(world.missing(tick, limit)),
        }
    }
    Ok(())
}

/// CPU time and context switches so far: this process as the world, the echo processes
/// summed as the agents.
fn usage(procs: &[Proc]) -> (PerClass, PerClass) {
    let of = |read: fn(u32) -> Option<f64>| PerClass {
        world: read(std::process::id()).unwrap_or(0.0),
        agents: procs.iter().filter_map(|p| read(p.pid)).sum(),
        ..PerClass::default()
    };
    (of(cpu_of), of(switches_of))
}

/// Runs the echo floor of `agents` agents for `ticks` ticks after the join, the echo
/// processes logging into `out/logs`.
pub(crate) async fn floor(agents: u32, ticks: u64, out: &Path) -> Result<EchoRun> {
    let logs = out.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    let mut world = World::open(agents).await?;
    let launched = Instant::now();
    let joined = join(&mut world, &logs).await;
    let join_s = launched.elapsed().as_secs_f64();
    let measured = match joined {
        Ok(()) => run_ticks(&mut world, ticks).await,
        Err(e) => Err(e),
    };
    world.close().await;
    let mut run = measured.with_context(|| format!("the echo floor at {agents} agents"))?;
    run.join_s = join_s;
    Ok(run)
}

/// Ticks 1 to `ticks`, the window and memory measured on the way.
async fn run_ticks(world: &mut World, ticks: u64) -> Result<EchoRun> {
    let (from, to) = (ticks / 4, ticks * 3 / 4);
    let mut us = Histogram::<u64>::new_with_bounds(1, 3_600_000_000, 3).expect("static bounds");
    let (mut open, mut close, mut pss) = (None, None, None);
    let mut last = Instant::now();
    for t in 1..=ticks {
        tick(world, t).await?;
        let now = Instant::now();
        if t > from && t <= to {
            let period = u64::try_from(now.duration_since(last).as_micros()).unwrap_or(u64::MAX);
            us.saturating_record(period.max(1));
        }
        last = now;
        if t == from {
            open = Some((now, usage(&world.procs)));
        }
        if t == to {
            close = Some((now, usage(&world.procs)));
        }
        if pss.is_none() && t * 2 >= ticks {
            pss = Some(memory(&world.procs));
        }
    }
    let (Some((t0, (cpu0, sw0))), Some((t1, (cpu1, sw1)))) = (open, close) else {
        bail!("{ticks} ticks leave no steady window");
    };
    let wall_s = t1.duration_since(t0).as_secs_f64();
    let (median, total) = pss.unwrap_or((None, None));
    Ok(EchoRun {
        agents: world.frames.len() as u32,
        ticks,
        join_s: 0.0,
        ticks_per_s: if wall_s > 0.0 {
            (to - from) as f64 / wall_s
        } else {
            0.0
        },
        tick_p50_ms: us.value_at_quantile(0.5) as f64 / 1000.0,
        tick_p99_ms: us.value_at_quantile(0.99) as f64 / 1000.0,
        cpu_s: cpu1.minus(cpu0),
        switches: sw1.minus(sw0),
        pss_kib_median: median,
        pss_kib_total: total,
    })
}

/// The median and the total PSS of the echo processes (`None` where none could be read).
fn memory(procs: &[Proc]) -> (Option<u64>, Option<u64>) {
    let mut kib: Vec<u64> = procs.iter().filter_map(|p| pss_kib_of(p.pid)).collect();
    if kib.is_empty() {
        return (None, None);
    }
    kib.sort_unstable();
    (Some(kib[kib.len() / 2]), Some(kib.iter().sum()))
}

/// Opens the echo's client session, trying again every 200 ms for 30 s: a client in
/// Zenoh's default configuration tries its router once.
async fn open_client(endpoint: &str) -> Result<zenoh::Session> {
    let by = Instant::now() + Duration::from_secs(30);
    loop {
        let config = default_config("client", "connect/endpoints", endpoint, 0)?;
        match zenoh::open(config).await {
            Ok(session) => return Ok(session),
            Err(e) if Instant::now() > by => {
                bail!("opening the echo's session on {endpoint} for 30 s: {e}")
            }
            Err(e) => warn!("opening the echo's session on {endpoint}: {e}; trying again"),
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// `nodswarm bench echo-agent`: answers every frame on its key with a `REPLY_BYTES`-byte
/// reply of the same tick, put from the subscriber's callback, until an empty frame.
pub(crate) async fn echo_agent(a: &EchoAgentArgs) -> Result<()> {
    let keys = EchoKeys::new(&a.run)?;
    let session = open_client(&a.connect).await?;
    let reply = session
        .declare_publisher(keys.reply(a.agent))
        .await
        .map_err(|e| anyhow!("declaring the reply publisher: {e}"))?;
    let (done, mut ended) = tokio::sync::watch::channel(false);
    let agent = a.agent;
    let _frames = session
        .declare_subscriber(keys.frame(a.agent))
        .callback(move |sample| {
            let frame = sample.payload().to_bytes();
            let Some((tick, _)) = header(&frame) else {
                done.send_replace(true);
                return;
            };
            if let Err(e) = reply.put(message(REPLY_BYTES, tick, agent)).wait() {
                warn!("putting the reply to tick {tick}: {e}");
            }
        })
        .await
        .map_err(|e| anyhow!("subscribing to the frames: {e}"))?;
    let _ = ended.wait_for(|d| *d).await;
    let _ = session.close().await;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_and_a_reply_carry_the_tick_and_the_agent_at_their_sizes() {
        let f = message(FRAME_BYTES, 7, 3);
        assert_eq!(f.len(), 120);
        assert_eq!(header(&f), Some((7, 3)));
        let r = message(REPLY_BYTES, u64::MAX, 999);
        assert_eq!(r.len(), 48);
        assert_eq!(header(&r), Some((u64::MAX, 999)));
        // An empty frame (the end) or a truncated one carries nothing.
        assert_eq!(header(&[]), None);
        assert_eq!(header(&f[..11]), None);
    }

    #[test]
    fn echo_keys_are_under_the_run_and_a_widening_run_name_is_refused() {
        let k = EchoKeys::new("bench-echo-1-4").expect("valid");
        assert_eq!(k.frame(2), "nodswarm-echo/bench-echo-1-4/2/frame");
        assert_eq!(k.reply(2), "nodswarm-echo/bench-echo-1-4/2/reply");
        assert_eq!(k.replies(), "nodswarm-echo/bench-echo-1-4/*/reply");
        assert!(EchoKeys::new("a/**").is_err());
    }
}
