//! Handles on the run's child processes: start one with its own log file and process
//! group, signal it, stop it (SIGTERM, then SIGKILL after a grace), and stop them all in
//! order. Every child is forked by one thread that lasts as long as the launcher and is
//! told the launcher's pid, so that it ends with the launcher however the launcher ends
//! (`roles::end_with_launcher`). It knows nothing of the children's flags or of the chaos
//! plan.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::Duration;

use anyhow::{Context, Result};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use tokio::process::{Child, Command};
use tokio::time::Instant;
use tracing::warn;

use crate::chaos::Process;

/// Agents hand Zenoh's internal runtimes over to one small one: about half the threads,
/// and more lockstep throughput on two cores (measured: `docs/performance.md`).
pub(crate) const AGENT_ZENOH_RUNTIME: &str =
    "(rx:(handover:app),tx:(handover:app),net:(handover:app),acc:(handover:app),app:(worker_threads:1))";

/// What a child is, for how it is started.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    /// The world or the monitor: the default priority.
    Role,
    /// An agent process, its niceness raised by `nice` (`--agent-nice`): thousands of
    /// agents waking at once on two cores starved the world's router of the CPU it needs
    /// to read their links, until their sessions expired.
    Agent { nice: i32 },
}

/// One child process of the launcher.
pub(crate) struct Proc {
    pub name: String,
    pub child: Child,
    pub pid: u32,
    pub log: PathBuf,
    /// The world's and the monitor's stdout, where a failing role writes the error it
    /// ends with (`roles::last_words`), read as it comes.
    last_words: Option<LastWords>,
}

/// What a child writes on a socket, the last `LAST_WORDS_BYTES` of it, read by a thread
/// of its own until the child closes it (it exits).
#[derive(Clone, Default)]
struct LastWords(std::sync::Arc<Heard>);

#[derive(Default)]
struct Heard {
    /// The bytes, and whether the child has closed its end.
    bytes: std::sync::Mutex<(Vec<u8>, bool)>,
    closed: std::sync::Condvar,
}

const LAST_WORDS_BYTES: usize = 4096;

impl LastWords {
    /// The child's end (for its stdout) and the words as they are read from ours. A
    /// socket pair, which std opens close-on-exec: no other child inherits an end.
    fn pair() -> std::io::Result<(std::os::unix::net::UnixStream, Self)> {
        use std::io::Read as _;
        let (theirs, mut ours) = std::os::unix::net::UnixStream::pair()?;
        let words = LastWords::default();
        let filled = words.clone();
        std::thread::Builder::new()
            .name("nodswarm-last-words".into())
            .spawn(move || {
                let mut chunk = [0u8; 1024];
                loop {
                    let n = ours.read(&mut chunk).unwrap_or(0);
                    let heard = &filled.0;
                    let mut held = heard.bytes.lock().unwrap_or_else(|p| p.into_inner());
                    if n == 0 {
                        held.1 = true;
                        heard.closed.notify_all();
                        return;
                    }
                    held.0.extend_from_slice(&chunk[..n]);
                    let over = held.0.len().saturating_sub(LAST_WORDS_BYTES);
                    held.0.drain(..over);
                }
            })?;
        Ok((theirs, words))
    }

    /// What the child wrote, once it closed its end or `within` passed.
    fn text(&self, within: Duration) -> String {
        let heard = &self.0;
        let held = heard.bytes.lock().unwrap_or_else(|p| p.into_inner());
        let (held, _) = heard
            .closed
            .wait_timeout_while(held, within, |(_, closed)| !*closed)
            .unwrap_or_else(|p| p.into_inner());
        String::from_utf8_lossy(&held.0).trim().to_owned()
    }
}

impl Proc {
    /// Starts `exe args`; its output goes to `log`, appended to when `append` (a restart).
    pub fn spawn(
        exe: &Path,
        name: String,
        args: &[String],
        log: PathBuf,
        kind: Kind,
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
        // The world's and the monitor's stdout carries only their last words; an agent
        // process's goes to its log (thousands of sockets and threads would be too many).
        let (stdout, last_words) = match kind {
            Kind::Role => {
                let (theirs, words) =
                    LastWords::pair().context("making a socket for the child's stdout")?;
                (Stdio::from(std::os::fd::OwnedFd::from(theirs)), Some(words))
            }
            Kind::Agent { .. } => (Stdio::from(file), None),
        };
        // An agent with a niceness runs under `nice`, which sets it and execs the
        // agent in its place (same pid): every thread the agent makes inherits it.
        let mut cmd = match kind {
            Kind::Agent { nice } if nice != 0 => {
                let mut cmd = Command::new("nice");
                cmd.arg("-n").arg(nice.to_string()).arg(exe);
                cmd
            }
            _ => Command::new(exe),
        };
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(stdout)
            .stderr(err)
            // Own process group: a terminal's Ctrl-C reaches only the launcher, which then
            // stops the children in order.
            .process_group(0)
            .kill_on_drop(true);
        if matches!(kind, Kind::Agent { .. }) && std::env::var_os("ZENOH_RUNTIME").is_none() {
            cmd.env("ZENOH_RUNTIME", AGENT_ZENOH_RUNTIME);
        }
        cmd.env(
            crate::roles::LAUNCHER_PID_ENV,
            std::process::id().to_string(),
        );
        let child = spawn_from_lasting_thread(cmd)
            .with_context(|| format!("starting {name} ({})", exe.display()))?;
        let pid = child.id().unwrap_or(0);
        Ok(Self {
            name,
            child,
            pid,
            log,
            last_words,
        })
    }

    /// Sends `signal`, unless the child was reaped already (its pid may then belong to
    /// another process); whether it was delivered.
    pub fn signal(&self, signal: Signal) -> bool {
        match self.child.id().map(i32::try_from) {
            Some(Ok(pid)) => kill(Pid::from_raw(pid), signal).is_ok(),
            _ => false,
        }
    }

    /// Whether the child has exited (reaping it if so).
    pub fn exited(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(Some(_)))
    }

    fn terminate(&self) {
        self.signal(Signal::SIGTERM);
    }

    /// The process of `who` among the run's children, if there is one: for an agent, the
    /// process hosting it.
    pub(super) fn of(procs: &mut Procs, who: Process) -> Option<&mut Proc> {
        match who {
            Process::World => Some(&mut procs.world),
            Process::Monitor => Some(&mut procs.monitor),
            Process::Agent(id) => {
                let host = procs.host_of(id)?;
                procs.agents.get_mut(host)
            }
        }
    }

    /// SIGTERM, then SIGKILL after `grace`.
    pub async fn stop(&mut self, grace: Duration) {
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

    /// Waits until a socket listens on loopback `port` (the world's router), or this
    /// process ends, at most `within`. It looks at the kernel's socket table instead of
    /// connecting: a connection that never speaks would be a failed handshake in the
    /// world's log (with `--secure`, a TLS one, logged as a warning).
    pub async fn listening(&mut self, port: u16, within: Duration) -> bool {
        let up_by = Instant::now() + within;
        while Instant::now() < up_by {
            if listens_on_loopback(port) {
                return true;
            }
            if let Ok(Some(status)) = self.child.try_wait() {
                warn!(%status, "world exited before listening");
                return false;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        false
    }

    /// The last lines of this process's log, to show with a failure, and the error it
    /// ended with if the log lacks it (a log on a full disk holds nothing).
    pub fn tail(&self, lines: usize) -> String {
        let log = tail(&self.log, lines);
        let words = self
            .last_words
            .as_ref()
            .map(|w| w.text(Duration::from_secs(1)))
            .unwrap_or_default();
        with_last_words(log, &words)
    }
}

/// Whether a TCP socket of this host listens on `port` at 127.0.0.1 or the IPv4
/// wildcard (Linux's `/proc/net/tcp`: `sl local_address rem_address st ...`, addresses
/// as hex `ADDR:PORT` with the address in the host's byte order, state `0A` listening).
fn listens_on_loopback(port: u16) -> bool {
    let Ok(table) = std::fs::read_to_string("/proc/net/tcp") else {
        return false;
    };
    let loopback = format!("{:08X}", u32::from_ne_bytes([127, 0, 0, 1]));
    table.lines().skip(1).any(|line| {
        let mut fields = line.split_whitespace().skip(1);
        let (Some(local), Some(_remote), Some(state)) =
            (fields.next(), fields.next(), fields.next())
        else {
            return false;
        };
        let Some((addr, p)) = local.split_once(':') else {
            return false;
        };
        state == "0A"
            && u16::from_str_radix(p, 16) == Ok(port)
            && (addr == loopback || addr == "00000000")
    })
}

/// A request to the forking thread: the command, the runtime whose process driver reaps
/// the child, and where to send the child.
type SpawnRequest = (
    Command,
    tokio::runtime::Handle,
    std::sync::mpsc::SyncSender<std::io::Result<Child>>,
);

/// Starts `cmd` from the launcher's forking thread, which is started on first use and never
/// ends. A child asks the kernel for SIGKILL when its parent ends, and the kernel sends it
/// when the *thread* that forked it ends, not the process: a child forked by one of
/// tokio's threads could be killed while the launcher runs on (a blocking-pool thread ends
/// after 10 s idle, and a worker that runs `block_in_place`, as Zenoh's blocking calls do,
/// may join that pool).
fn spawn_from_lasting_thread(cmd: Command) -> std::io::Result<Child> {
    static FORKER: std::sync::OnceLock<std::io::Result<std::sync::mpsc::Sender<SpawnRequest>>> =
        std::sync::OnceLock::new();
    let forker = FORKER.get_or_init(|| {
        let (tx, rx) = std::sync::mpsc::channel::<SpawnRequest>();
        std::thread::Builder::new()
            .name("nodswarm-forker".into())
            .spawn(move || {
                for (mut cmd, runtime, reply) in rx {
                    let _in_runtime = runtime.enter();
                    let _ = reply.send(cmd.spawn());
                }
            })
            .map(|_| tx)
    });
    let forker = match forker {
        Ok(forker) => forker,
        Err(e) => {
            return Err(std::io::Error::new(
                e.kind(),
                format!("the forking thread: {e}"),
            ))
        }
    };
    let (reply, child) = std::sync::mpsc::sync_channel(1);
    let gone = || std::io::Error::other("the forking thread is gone");
    forker
        .send((cmd, tokio::runtime::Handle::current(), reply))
        .map_err(|_| gone())?;
    child.recv().map_err(|_| gone())?
}

/// `log` and then `words` unless `log` holds them; "(nothing)" for neither.
fn with_last_words(log: String, words: &str) -> String {
    match (log.is_empty(), words.is_empty() || log.contains(words)) {
        (true, true) => "(nothing)".into(),
        (true, false) => words.to_owned(),
        (false, true) => log,
        (false, false) => format!("{log}\n{words}"),
    }
}

fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// The index of the range of `hosts` (consecutive ranges in id order) that holds `id`.
pub(super) fn host_index(hosts: &[Range<u32>], id: u32) -> Option<usize> {
    let i = hosts.partition_point(|h| h.end <= id);
    hosts.get(i).filter(|h| h.contains(&id)).map(|_| i)
}

/// Every child of one run.
pub(super) struct Procs {
    pub world: Proc,
    pub monitor: Proc,
    /// The agent processes, in the order of `hosts`.
    pub agents: Vec<Proc>,
    /// The robots each agent process hosts: consecutive ranges in id order.
    pub hosts: Vec<Range<u32>>,
}

impl Procs {
    /// The index (in `agents` and `hosts`) of the process hosting agent `id`.
    pub fn host_of(&self, id: u32) -> Option<usize> {
        host_index(&self.hosts, id)
    }

    /// Stops every child: agents first (they only hold still without a world), then the
    /// world, then the monitor, which writes its files on SIGTERM.
    pub async fn stop_all(&mut self) {
        stop_all(&mut self.world, &mut self.monitor, &mut self.agents).await;
    }
}

impl Procs {
    /// Stops a run interrupted by a signal so that it records where it stood: the world
    /// first (on SIGTERM it stands at its tick, logs `interrupted` and serves its state and
    /// log until the monitor has them, at most 10 s), then the monitor, which ends by
    /// itself once it has them and writes its files (SIGTERM after 10 s if it does not),
    /// then the agents, which the world no longer judges: none of them is recorded dead
    /// for the stop.
    pub async fn stop_interrupted(&mut self) {
        for p in self.agents.iter().chain([&self.world, &self.monitor]) {
            let _ = p.signal(Signal::SIGCONT);
        }
        self.world.stop(Duration::from_secs(15)).await;
        if tokio::time::timeout(Duration::from_secs(10), self.monitor.child.wait())
            .await
            .is_err()
        {
            warn!("the monitor did not end after the world's stop; stopping it");
            self.monitor.stop(Duration::from_secs(10)).await;
        }
        stop_agents(&mut self.agents).await;
    }
}

/// SIGTERM to every agent process, SIGKILL to those still there 5 s later.
async fn stop_agents(agents: &mut [Proc]) {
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
}

pub(super) async fn stop_all(world: &mut Proc, monitor: &mut Proc, agents: &mut [Proc]) {
    // A stopped (SIGSTOP) process cannot act on SIGTERM: continue everyone first.
    for p in agents.iter().chain([&*world, &*monitor]) {
        let _ = p.signal(Signal::SIGCONT);
    }
    stop_agents(agents).await;
    world.stop(Duration::from_secs(5)).await;
    monitor.stop(Duration::from_secs(10)).await;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_agent_s_host_is_the_range_that_holds_it() {
        let hosts = [0..4, 4..6];
        let found: Vec<Option<usize>> = (0..7).map(|id| host_index(&hosts, id)).collect();
        assert_eq!(
            found,
            [Some(0), Some(0), Some(0), Some(0), Some(1), Some(1), None]
        );
        assert_eq!(host_index(&[], 0), None);
    }

    #[test]
    fn the_tail_of_a_log_is_its_last_lines() {
        let dir = tempfile::tempdir().expect("tempdir");
        let log = dir.path().join("x.log");
        std::fs::write(&log, "a\nb\nc\nd\n").expect("write");
        assert_eq!(tail(&log, 2), "c\nd");
        assert_eq!(tail(&log, 10), "a\nb\nc\nd");
        assert_eq!(tail(&dir.path().join("missing.log"), 3), "");
        let words = "nodswarm: cannot write x: No space left on device (os error 28)";
        assert_eq!(with_last_words(String::new(), words), words);
        assert_eq!(with_last_words(String::new(), ""), "(nothing)");
        assert_eq!(
            with_last_words(format!("a\n{words}"), words),
            format!("a\n{words}")
        );
        assert_eq!(with_last_words("a".into(), words), format!("a\n{words}"));
    }
}
