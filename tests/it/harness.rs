//! Starting the binary with a bounded wait, and reading what a run wrote.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

pub fn nodswarm() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_nodswarm"));
    c.stdin(Stdio::null());
    c
}

/// The repository's root: the `nodswarm` package lives in `deploy/`, one level down.
pub fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the nodswarm package sits in a folder of the repository")
}

pub fn scenario(name: &str) -> PathBuf {
    repo().join("tests/scenarios").join(name)
}

/// What a finished command printed, and how it ended.
#[derive(Debug)]
pub struct Finished {
    pub status: ExitStatus,
    pub stdout: String,
    pub stderr: String,
}

/// Spawns `cmd` with stdout and stderr in files under `dir` (so that a chatty child can
/// never block on a full pipe).
pub fn spawn_logged(mut cmd: Command, dir: &Path, name: &str) -> Child {
    std::fs::create_dir_all(dir).expect("create the log folder");
    let out = std::fs::File::create(dir.join(format!("{name}.stdout"))).expect("stdout file");
    let err = std::fs::File::create(dir.join(format!("{name}.stderr"))).expect("stderr file");
    cmd.stdout(out).stderr(err).spawn().expect("start nodswarm")
}

/// Waits for `child` at most `limit`, killing it if it runs over (then panics).
pub fn wait_bounded(child: &mut Child, limit: Duration, what: &str) -> ExitStatus {
    let until = Instant::now() + limit;
    loop {
        if let Some(status) = child.try_wait().expect("poll child") {
            return status;
        }
        if Instant::now() > until {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what} did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

pub fn finish(mut child: Child, dir: &Path, name: &str, limit: Duration) -> Finished {
    let status = wait_bounded(&mut child, limit, name);
    let read =
        |ext: &str| std::fs::read_to_string(dir.join(format!("{name}.{ext}"))).unwrap_or_default();
    Finished {
        status,
        stdout: read("stdout"),
        stderr: read("stderr"),
    }
}

/// Runs `nodswarm run ARGS --out DIR --quiet` to completion.
pub fn run_swarm(args: &[&str], out: &Path, limit: Duration) -> Finished {
    let mut cmd = nodswarm();
    cmd.arg("run")
        .args(args)
        .arg("--out")
        .arg(out)
        .arg("--quiet");
    let child = spawn_logged(cmd, out, "launcher");
    finish(child, out, "launcher", limit)
}

pub fn summary(out: &Path) -> Value {
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json exists");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

pub fn u(v: &Value, key: &str) -> u64 {
    v[key]
        .as_u64()
        .unwrap_or_else(|| panic!("{key} is not an unsigned integer in {v}"))
}

/// initial + added = collected + remaining, in total and per patch.
pub fn assert_trash_conserved(s: &Value) {
    assert_eq!(
        u(s, "trash_initial_total") + u(s, "trash_added_total"),
        u(s, "trash_collected_total") + u(s, "trash_remaining_total"),
        "trash not conserved: {s}"
    );
    for p in s["patches"].as_array().expect("patches") {
        assert_eq!(
            u(p, "initial") + u(p, "added"),
            u(p, "collected") + u(p, "remaining"),
            "patch {p} does not balance"
        );
    }
}

/// Rows of a CSV file as maps from column name to value.
pub fn csv_rows(path: &Path) -> Vec<std::collections::BTreeMap<String, String>> {
    let text = std::fs::read_to_string(path).expect("csv exists");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    lines
        .map(|l| {
            header
                .iter()
                .zip(l.split(','))
                .map(|(h, v)| (h.to_string(), v.to_string()))
                .collect()
        })
        .collect()
}

/// Flags for a run in which no agent is meant to hang or miss a tick: an agents' lease and
/// a lockstep deadline long enough that on a loaded machine (other tests run beside this
/// one on the same cores) an agent starved of CPU for a few seconds is neither declared
/// dead nor skipped for a tick. Neither costs time: an agent that is killed is noticed at
/// once by its closed connection, not by its lease, and a tick ends as soon as every
/// command is in. Tests of hang detection set their own lease and derive their bounds
/// from it.
pub const PATIENT: [&str; 4] = ["--lease-ms", "10000", "--deadline-ms", "10000"];

/// The ports `free_port` hands out: below the kernel's ephemeral range (32768 up on Linux),
/// so that no other process's `bind(0)` or outgoing connection takes one of them.
const PORTS: std::ops::Range<u16> = 20_000..32_000;

/// A loopback port nobody listens on right now, never the same twice in this process.
/// Ports come from a per-process counter over `PORTS`, started at an offset derived from
/// the pid so that test processes running side by side start far apart; each is checked
/// free (bound and released) when it is handed out. Another process can still take it
/// before our child binds it: `spawn_world` starts the world again on another port then.
pub fn free_port() -> u16 {
    static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(u32::MAX);
    use std::sync::atomic::Ordering;
    let span = u32::from(PORTS.end - PORTS.start);
    let start = std::process::id().wrapping_mul(2_654_435_761) % span;
    let _ = NEXT.compare_exchange(u32::MAX, start, Ordering::SeqCst, Ordering::SeqCst);
    for _ in 0..span {
        let i = NEXT.fetch_add(1, Ordering::SeqCst) % span;
        let port = PORTS.start + i as u16;
        if std::net::TcpListener::bind(("127.0.0.1", port)).is_ok() {
            return port;
        }
    }
    panic!("no free loopback port in {PORTS:?}");
}

/// Starts a world with `command(endpoint)` (logged as `name` under `dir`) on a loopback
/// endpoint from `free_port`, and waits until it is up: its Zenoh session is open, so its
/// listener is bound. A world that lost its port to another process exits with "Address
/// already in use"; it is started again on another port, five times in all. Returns the
/// world and its endpoint.
pub fn spawn_world(
    dir: &Path,
    name: &str,
    mut command: impl FnMut(&str) -> Command,
) -> (Child, String) {
    let log = dir.join(format!("{name}.stderr"));
    for attempt in 1..=5 {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let mut child = spawn_logged(command(&endpoint), dir, name);
        let until = Instant::now() + Duration::from_secs(60);
        loop {
            let text = std::fs::read_to_string(&log).unwrap_or_default();
            if text.contains("world up") {
                return (child, endpoint);
            }
            if let Some(status) = child.try_wait().expect("poll the world") {
                let text = std::fs::read_to_string(&log).unwrap_or_default();
                if text.contains("Address already in use") && attempt < 5 {
                    break;
                }
                panic!("the world on {endpoint} exited ({status}) before it was up:\n{text}");
            }
            if Instant::now() > until {
                let _ = child.kill();
                let _ = child.wait();
                panic!("the world on {endpoint} was not up within 60 s:\n{text}");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    unreachable!("the last attempt returns or panics")
}

/// The arguments of the process whose `/proc` folder is `proc_dir`, if it is still there.
pub fn command_line(proc_dir: &Path) -> Option<Vec<String>> {
    let cmdline = std::fs::read(proc_dir.join("cmdline")).ok()?;
    Some(
        cmdline
            .split(|b| *b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect(),
    )
}

/// The pid of the process whose command line contains every one of `needles`.
pub fn find_process(needles: &[&str], limit: Duration) -> Option<u32> {
    let until = Instant::now() + limit;
    while Instant::now() < until {
        for entry in std::fs::read_dir("/proc").ok()?.flatten() {
            let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
                continue;
            };
            let Some(args) = command_line(&entry.path()) else {
                continue;
            };
            let joined = args.join(" ");
            if needles.iter().all(|n| joined.contains(n)) {
                return Some(pid);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

/// Waits until `path` contains `needle`.
pub fn wait_for_text(path: &Path, needle: &str, limit: Duration) -> bool {
    let until = Instant::now() + limit;
    while Instant::now() < until {
        if std::fs::read_to_string(path).is_ok_and(|t| t.contains(needle)) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

/// `nodswarm sim ARGS` into a new folder, which it returns; the sim must succeed (at most
/// 300 s, for a loaded machine).
pub fn sim(args: &[&str]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut cmd = nodswarm();
    cmd.arg("sim").args(args).arg("--out").arg(dir.path());
    let r = finish(
        spawn_logged(cmd, dir.path(), "sim"),
        dir.path(),
        "sim",
        Duration::from_secs(300),
    );
    assert!(r.status.success(), "sim failed: {}", r.stderr);
    dir
}

/// The summary without the fields that legitimately differ between identical runs: the
/// agents' OS pids and the wall-clock figures.
pub fn comparable(mut s: Value) -> Value {
    let o = s.as_object_mut().expect("object");
    o.remove("agent_pids");
    o.remove("wall");
    s
}

/// `nodswarm ARGS --<endpoint_flag> ENDPOINT --run RUN`: one role started by hand, as on
/// several machines.
pub fn role(args: &[&str], endpoint_flag: &str, endpoint: &str, run: &str) -> Command {
    let mut c = nodswarm();
    c.args(args).args([endpoint_flag, endpoint, "--run", run]);
    c
}

/// The roles of one run started by hand, each logged under the run's folder as
/// `world.stderr`, `monitor.stderr`, `agent-N.stderr`.
pub struct ByHand {
    pub world: Child,
    pub endpoint: String,
    pub monitor: Option<Child>,
    pub agents: Vec<Child>,
}

/// Starts `world WORLD_ARGS` on a free loopback port (`spawn_world`), a monitor writing to
/// `dir` if `with_monitor`, and agents `0..agents`, each with `AGENT_ARGS`.
pub fn start_by_hand(
    dir: &Path,
    run: &str,
    world_args: &[&str],
    with_monitor: bool,
    agents: u32,
    agent_args: &[&str],
) -> ByHand {
    let (world, endpoint) = spawn_world(dir, "world", |endpoint| {
        let mut c = role(&["world"], "--listen", endpoint, run);
        c.args(world_args);
        c
    });
    let out = dir.to_str().expect("a UTF-8 folder");
    let monitor = with_monitor.then(|| {
        let monitor = role(&["monitor", "--out", out], "--connect", &endpoint, run);
        spawn_logged(monitor, dir, "monitor")
    });
    let agents = (0..agents)
        .map(|id| {
            let mut agent = role(
                &["agent", "--id", &id.to_string()],
                "--connect",
                &endpoint,
                run,
            );
            agent.args(agent_args);
            spawn_logged(agent, dir, &format!("agent-{id}"))
        })
        .collect();
    ByHand {
        world,
        endpoint,
        monitor,
        agents,
    }
}

/// A plain Zenoh client on `endpoint` (multicast scouting off, retrying until the router
/// is up, at most 60 s): another program on the same bus, one that never joined.
pub async fn plain_client(endpoint: &str) -> zenoh::Session {
    let mut config = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"client\"".to_owned()),
        ("connect/endpoints", format!("[\"{endpoint}\"]")),
        ("scouting/multicast/enabled", "false".into()),
        ("connect/timeout_ms", "-1".into()),
    ] {
        config.insert_json5(k, &v).expect("config");
    }
    tokio::time::timeout(Duration::from_secs(60), zenoh::open(config))
        .await
        .expect("connect in time")
        .expect("session")
}

/// Waits for every role of a run started by hand to end (the world within 180 s, then the
/// monitor and each agent within 60 s) and asserts that each ended well; the agents' ends,
/// in id order.
pub fn all_end_well(
    mut world: Child,
    monitor: Option<Child>,
    agents: Vec<Child>,
    dir: &Path,
) -> Vec<Finished> {
    let status = wait_bounded(&mut world, Duration::from_secs(180), "world");
    assert!(status.success(), "world failed");
    if let Some(monitor) = monitor {
        let m = finish(monitor, dir, "monitor", Duration::from_secs(60));
        assert!(m.status.success(), "monitor failed: {}", m.stderr);
    }
    agents
        .into_iter()
        .enumerate()
        .map(|(id, a)| {
            let f = finish(a, dir, &format!("agent-{id}"), Duration::from_secs(60));
            assert!(f.status.success(), "agent {id} failed: {}", f.stderr);
            f
        })
        .collect()
}

/// `GET path` on `127.0.0.1:port`: the status and body, or None if nothing answers within
/// 5 s. The body is read to its `Content-Length`, or to the end of the connection.
pub fn http_get(port: u16, path: &str) -> Option<(u16, String)> {
    use std::io::{Read, Write};
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], port));
    let mut s = std::net::TcpStream::connect_timeout(&addr, Duration::from_secs(5)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut bytes = Vec::new();
    let mut buf = [0u8; 64 * 1024];
    loop {
        let n = s.read(&mut buf).ok()?;
        if n == 0 {
            break;
        }
        bytes.extend_from_slice(&buf[..n]);
        let text = String::from_utf8_lossy(&bytes);
        if let Some((head, body)) = text.split_once("\r\n\r\n") {
            let length = head.lines().find_map(|l| {
                let (k, v) = l.split_once(':')?;
                k.eq_ignore_ascii_case("content-length")
                    .then(|| v.trim().parse::<usize>().ok())?
            });
            if length.is_some_and(|len| body.len() >= len) {
                break;
            }
        }
    }
    let text = String::from_utf8_lossy(&bytes).into_owned();
    let (head, body) = text.split_once("\r\n\r\n")?;
    let status = head.split_whitespace().nth(1)?.parse().ok()?;
    Some((status, body.to_owned()))
}

/// Polls `probe` every 100 ms until it gives a value, for at most `limit`.
pub fn poll<T>(limit: Duration, mut probe: impl FnMut() -> Option<T>) -> Option<T> {
    let until = Instant::now() + limit;
    loop {
        if let Some(v) = probe() {
            return Some(v);
        }
        if Instant::now() >= until {
            return None;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Percent-encodes a URL query value.
pub fn query_escape(v: &str) -> String {
    v.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'~' => {
                (b as char).to_string()
            }
            _ => format!("%{b:02X}"),
        })
        .collect()
}

/// The live (not zombie) processes whose command line holds `--run NAME`, but for `not`:
/// a run's world, monitor and agents (the launcher too, unless it is `not`).
pub fn processes_of_run(name: &str, not: Option<u32>) -> Vec<(u32, String)> {
    let mut found = Vec::new();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return found;
    };
    for entry in entries.flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if Some(pid) == not {
            continue;
        }
        // A zombie has ended; only its parent's wait is missing (init's, for an orphan).
        let stat = std::fs::read_to_string(entry.path().join("stat")).unwrap_or_default();
        let state = stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().next());
        if matches!(state, None | Some("Z" | "X")) {
            continue;
        }
        let Some(args) = command_line(&entry.path()) else {
            continue;
        };
        // The launcher joins each value to its flag (`--run=NAME`); by hand it may follow.
        let run_flag = format!("--run={name}");
        if args.contains(&run_flag) || args.windows(2).any(|w| w[0] == "--run" && w[1] == name) {
            found.push((pid, args.join(" ")));
        }
    }
    found
}

/// Waits until `probe` holds, at most `limit`; whether it did.
pub fn within(limit: Duration, mut probe: impl FnMut() -> bool) -> bool {
    let until = Instant::now() + limit;
    loop {
        if probe() {
            return true;
        }
        if Instant::now() >= until {
            return false;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}
