//! The processes of a run as an operator sees them: every child of `nodswarm run` ends
//! with its launcher however the launcher ends, a closed terminal (SIGHUP) stops a run as
//! Ctrl-C does, a role that cannot reach its router says so and still stops on a signal,
//! and a clean run prints no error. The children of a run are found by walking `/proc`
//! for this run's unique name on their command line (other tests run beside these).

use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use crate::harness::*;

fn signal(pid: u32, name: &str) {
    let sent = Command::new("kill")
        .args([&format!("-{name}"), &pid.to_string()])
        .status()
        .expect("kill runs");
    assert!(sent.success(), "kill -{name} {pid} failed");
}

/// How many agents the long runs here start, each in its own process under `nice` (the
/// launcher's default `--agent-nice`).
const AGENTS: usize = 3;

/// Starts `nodswarm run` for `--duration 600` simulated seconds in real time, which no test
/// waits for: only the launcher's end, or a signal, can end its children in time. The
/// launcher leads its own process group, as a shell's job does. Returns once the world,
/// the monitor and every agent process are running and the world ticks.
fn start_long_run(out: &Path, name: &str) -> Child {
    start_run(out, name, &["--realtime", "--duration", "600"])
}

/// `start_long_run` with the clock and duration flags `clock`.
fn start_run(out: &Path, name: &str, clock: &[&str]) -> Child {
    let mut cmd = nodswarm();
    cmd.args(["run", "--quiet"])
        .args(clock)
        .args(["--agents", &AGENTS.to_string(), "--run", name])
        .args(PATIENT)
        .arg("--out")
        .arg(out);
    std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
    let mut launcher = spawn_logged(cmd, out, "launcher");
    let log = out.join("launcher.stderr");
    // The world starts its ticks once the monitor and every agent are on the bus. That
    // takes seconds; 120 s on a loaded machine.
    let started = within(Duration::from_secs(120), || {
        std::fs::read_to_string(out.join("logs/world.log")).is_ok_and(|t| t.contains("run started"))
    });
    if !started {
        let _ = launcher.kill();
        let _ = launcher.wait();
        panic!(
            "the run did not start within 120 s:\n{}",
            std::fs::read_to_string(&log).unwrap_or_default()
        );
    }
    let children = processes_of_run(name, Some(launcher.id()));
    assert_eq!(
        children.len(),
        AGENTS + 2,
        "not a world, a monitor and {AGENTS} agents: {children:#?}"
    );
    launcher
}

/// `kill -9` of the launcher, the leader of its process group, and of it only: the
/// children (each in a process group of its own, out of reach of a signal to the
/// launcher's group) end too, at once, since each asked the kernel for SIGKILL when its
/// launcher ends. Bound: 10 s for the kernel's kills to be scheduled on a loaded machine;
/// without them the children would run for the rest of the run's 600 s.
#[test]
fn killing_the_launcher_with_sigkill_ends_every_child() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    let name = format!("lifecycle-kill-{}", std::process::id());
    let mut launcher = start_long_run(out, &name);
    signal(launcher.id(), "KILL");
    let _ = launcher.wait();
    let gone = within(Duration::from_secs(10), || {
        processes_of_run(&name, None).is_empty()
    });
    let left = processes_of_run(&name, None);
    for (pid, _) in &left {
        signal(*pid, "KILL");
    }
    assert!(
        gone,
        "children of a launcher killed with SIGKILL still run 10 s later: {left:#?}"
    );
}

/// SIGHUP, what a closed terminal or a dropped ssh session sends: the launcher stops every
/// child in order, as on Ctrl-C, says so, and the monitor writes what it had. Bound: the
/// launcher's own stop grace (5 s for the agents, 5 s for the world, 10 s for the
/// monitor), doubled for a loaded machine, plus 20 s.
#[test]
fn a_hangup_stops_a_run_like_ctrl_c_and_says_so() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    let name = format!("lifecycle-hup-{}", std::process::id());
    let mut launcher = start_long_run(out, &name);
    signal(launcher.id(), "HUP");
    let status = wait_bounded(
        &mut launcher,
        Duration::from_secs(60),
        "the hung-up launcher",
    );
    let stderr = std::fs::read_to_string(out.join("launcher.stderr")).unwrap_or_default();
    let left = processes_of_run(&name, None);
    for (pid, _) in &left {
        signal(*pid, "KILL");
    }
    assert!(left.is_empty(), "children left after SIGHUP: {left:#?}");
    assert!(!status.success(), "a hung-up run reported success");
    assert!(
        stderr.contains("interrupted by SIGHUP: stopped every process"),
        "the launcher did not say it was stopped: {stderr}"
    );
    assert_eq!(summary(out)["finished"], false, "no partial summary");
}

/// A role started with a launcher's pid that is not its parent's (the launcher died
/// between starting it and its first instruction) does not start: it would be an orphan
/// from its first instruction.
#[test]
fn a_child_whose_launcher_is_gone_does_not_start() {
    let dir = tempfile::tempdir().expect("tempdir");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut cmd = role(&["agent", "--id", "0"], "--connect", &endpoint, "orphan");
    // Pid 1 is never this test's own pid, the agent's parent.
    cmd.env("NODSWARM_LAUNCHER_PID", "1");
    let agent = spawn_logged(cmd, dir.path(), "agent");
    let r = finish(agent, dir.path(), "agent", Duration::from_secs(30));
    assert!(!r.status.success(), "an orphan agent ran: {}", r.stderr);
    assert!(r.stderr.contains("launcher"), "{}", r.stderr);
}

/// Starts `args` connecting to a loopback port nobody listens on, waits until it says it
/// cannot reach a router there (`also`, when given, must follow), sends `sig` and asserts
/// it ends within 10 s: a stop is one cancelled wait, and 10 s covers a loaded machine.
fn stops_while_connecting(args: &[&str], sig: &str, also: Option<&str>) {
    let dir = tempfile::tempdir().expect("tempdir");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let name = args[0];
    let cmd = role(args, "--connect", &endpoint, "nobody-listens");
    let mut child = spawn_logged(cmd, dir.path(), name);
    let log = dir.path().join(format!("{name}.stderr"));
    let said = |needle: &str| std::fs::read_to_string(&log).is_ok_and(|t| t.contains(needle));
    // The first report comes after 1 s of trying, the next 2 s later.
    let reported = within(Duration::from_secs(30), || {
        said(&format!("no router answers at [\"{endpoint}\"]")) && also.is_none_or(&said)
    });
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    if !reported {
        let _ = child.kill();
        let _ = child.wait();
        panic!("{name} did not say it cannot reach {endpoint} within 30 s:\n{text}");
    }
    signal(child.id(), sig);
    let stopped_by = Instant::now() + Duration::from_secs(10);
    let status = loop {
        if let Some(status) = child.try_wait().expect("poll") {
            break status;
        }
        if Instant::now() > stopped_by {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{name} ignored SIG{sig} while connecting to {endpoint}:\n{text}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    assert!(
        status.success(),
        "{name} stopped by SIG{sig}: {status}\n{text}"
    );
    assert!(
        text.contains("stopped before the Zenoh session opened"),
        "{text}"
    );
}

#[test]
fn an_agent_with_no_router_says_so_and_stops_on_sigint_and_sigterm() {
    let agent = ["agent", "--id", "0"];
    stops_while_connecting(&agent, "INT", None);
    // The second report, 2 s after the first, says how long it has tried.
    stops_while_connecting(&agent, "TERM", Some("still no router at"));
}

#[test]
fn a_monitor_with_no_router_says_so_and_stops_on_sigint_and_sigterm() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().to_str().expect("a UTF-8 folder");
    let monitor = ["monitor", "--out", out];
    stops_while_connecting(&monitor, "INT", None);
    stops_while_connecting(&monitor, "TERM", None);
}

/// Starts a world by hand with `args` under run name `run`, waits (at most `ready_for`)
/// until its log says `ready`, sends it `sig` and asserts that it ends within 10 s (one
/// cancelled wait or one tick's work; 10 s covers a loaded machine). `what` describes the
/// world in the failure messages. Returns the world's log.
fn world_stops_on(
    sig: &str,
    run: &str,
    args: &[&str],
    ready: &str,
    ready_for: Duration,
    what: &str,
) -> String {
    let dir = tempfile::tempdir().expect("tempdir");
    let (mut world, _) = spawn_world(dir.path(), "world", |endpoint| {
        let mut c = role(&["world"], "--listen", endpoint, run);
        c.args(args);
        c
    });
    let log = dir.path().join("world.stderr");
    let said = within(ready_for, || {
        std::fs::read_to_string(&log).is_ok_and(|t| t.contains(ready))
    });
    if !said {
        let _ = world.kill();
        let _ = world.wait();
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        panic!("the world {what} did not log `{ready}` within {ready_for:?}:\n{text}");
    }
    signal(world.id(), sig);
    let ended = within(Duration::from_secs(10), || {
        world.try_wait().expect("poll").is_some()
    });
    if !ended {
        let _ = world.kill();
        let _ = world.wait();
    }
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    assert!(ended, "the world {what} ignored SIG{sig}:\n{text}");
    text
}

/// A world that listens for its clients but whose `--connect` reaches nothing says so
/// (it serves its own clients meanwhile) and stops on SIGINT and on SIGTERM.
#[test]
fn a_world_whose_router_does_not_answer_says_so_and_stops_on_sigint_and_sigterm() {
    for sig in ["INT", "TERM"] {
        let away = format!("tcp/127.0.0.1:{}", free_port());
        let _ = world_stops_on(
            sig,
            "unlinked",
            &["--connect", &away],
            &format!("no router answers at [\"{away}\"]"),
            Duration::from_secs(30),
            "whose router does not answer",
        );
    }
}

/// A world whose agents are all gone (here: none ever joined, and the join timeout
/// started the run without them) steps ticks that wait for nothing; it still stops on
/// SIGINT and on SIGTERM, not after the two million ticks left.
#[test]
fn a_world_without_live_agents_stops_on_sigint_and_sigterm() {
    for sig in ["INT", "TERM"] {
        let log = world_stops_on(
            sig,
            "agentless",
            &[
                "--agents",
                "1",
                "--join-timeout-s",
                "1",
                "--duration",
                "100000",
            ],
            "run started agents=0",
            Duration::from_secs(60),
            "without agents",
        );
        assert!(log.contains("interrupted before the run finished"), "{log}");
    }
}

/// A run that goes well prints no ERROR line on the terminal (stdout and stderr of `run`).
/// The launcher's own Zenoh session logged `ERROR ... Unknown interest` when it dropped a
/// subscription before the router's answer to it came: a race, which 12 of 16 runs of one
/// agent, four side by side, lost. So sixteen runs, four at a time (a run of one agent
/// takes about a second).
#[test]
fn a_clean_run_prints_no_error() {
    for batch in 0..4 {
        let runs: Vec<_> = (0..4)
            .map(|i| {
                std::thread::spawn(move || {
                    let dir = tempfile::tempdir().expect("tempdir");
                    let r = run_swarm(
                        &["--agents", "1", "--duration", "20"],
                        dir.path(),
                        Duration::from_secs(300),
                    );
                    (batch * 4 + i, r)
                })
            })
            .collect();
        for run in runs {
            let (n, r) = run.join().expect("a run's thread");
            assert!(r.status.success(), "run {n} failed: {}", r.stderr);
            let errors: Vec<&str> = r
                .stdout
                .lines()
                .chain(r.stderr.lines())
                .filter(|l| l.contains("ERROR"))
                .collect();
            assert!(errors.is_empty(), "run {n} printed {errors:#?}");
        }
    }
}

/// The signal numbers of the stop signals the tests send, for the exit codes 128 + n.
fn signal_number(name: &str) -> i32 {
    match name {
        "INT" => 2,
        "TERM" => 15,
        "HUP" => 1,
        other => panic!("no number for SIG{other}"),
    }
}

/// What a run (or a world and its monitor) stopped by a signal must have left in `out`: an
/// `events.csv` that ends with exactly one `interrupted` event, at the tick the world
/// stood at, and no death (no agent died of anything but the stop, and the stop is not a
/// death); a summary saying interrupted at that tick, not finished, with every agent
/// alive; a time series whose rows, at most one sample interval (the monitor's default,
/// 1 s) apart, run to that tick. Returns the tick.
fn assert_stopped_where_it_stood(out: &Path, agents: u64, what: &str) -> u64 {
    let events = csv_rows(&out.join("events.csv"));
    let last = events.last().expect("events.csv has rows");
    assert_eq!(
        last["event"], "interrupted",
        "{what}: the last event: {last:?}"
    );
    let tick: u64 = last["tick"].parse().expect("a tick");
    let interrupted = events
        .iter()
        .filter(|e| e["event"] == "interrupted")
        .count();
    assert_eq!(interrupted, 1, "{what}: interrupted events: {events:#?}");
    let died: Vec<_> = events.iter().filter(|e| e["event"] == "died").collect();
    assert!(
        died.is_empty(),
        "{what}: deaths recorded for the stop: {died:#?}"
    );
    assert!(
        !events.iter().any(|e| e["event"] == "finished"),
        "{what}: a finished event"
    );
    let s = summary(out);
    assert_eq!(s["finished"], false, "{what}");
    assert_eq!(s["interrupted_at_tick"], tick, "{what}: {s}");
    assert_eq!(
        u(&s, "ticks"),
        tick,
        "{what}: the summary's state is not the stop's"
    );
    assert_eq!(u(&s, "agents_alive"), agents, "{what}");
    assert_trash_conserved(&s);
    let series = csv_rows(&out.join("timeseries.csv"));
    let ticks: Vec<u64> = series
        .iter()
        .map(|r| r["tick"].parse().expect("a tick"))
        .collect();
    let times: Vec<f64> = series
        .iter()
        .map(|r| r["t_s"].parse().expect("a time"))
        .collect();
    assert_eq!(
        ticks.last(),
        Some(&tick),
        "{what}: the series stops short of the stop"
    );
    assert!(
        times
            .windows(2)
            .all(|w| w[1] > w[0] && w[1] - w[0] <= 1.0 + 1e-6),
        "{what}: the series has a hole: {times:?}"
    );
    tick
}

/// SIGINT and SIGTERM to a running `run` stop the world first, at its tick: the run
/// records one `interrupted` event there and no death, the summary and the report say
/// "interrupted at tick N", the tables run to that tick, no child is left, and the
/// launcher exits with 128 + the signal's number. In lockstep (the world could otherwise
/// race to its end once its agents are stopped) and in real time. Bounds: the world's
/// start as `start_run`; the stop as `a_hangup_stops_a_run_like_ctrl_c_and_says_so`.
#[test]
fn an_interrupted_run_stops_at_its_tick_records_it_and_says_so() {
    let clocks: [(&str, &[&str]); 2] = [
        ("lockstep", &["--duration", "100000"]),
        ("realtime", &["--realtime", "--duration", "600"]),
    ];
    for (clock, flags) in clocks {
        for sig in ["INT", "TERM"] {
            let what = format!("{clock}, SIG{sig}");
            let dir = tempfile::tempdir().expect("tempdir");
            let out = dir.path();
            let name = format!("lifecycle-stop-{clock}-{sig}-{}", std::process::id());
            let mut launcher = start_run(out, &name, flags);
            // A few ticks into the run.
            let ticking = within(Duration::from_secs(60), || {
                csv_rows_if_any(&out.join("timeseries.csv")) > 1
            });
            assert!(
                ticking,
                "{what}: no second row of the time series within 60 s"
            );
            signal(launcher.id(), sig);
            let status = wait_bounded(&mut launcher, Duration::from_secs(60), &what);
            let left = processes_of_run(&name, None);
            for (pid, _) in &left {
                signal(*pid, "KILL");
            }
            assert!(left.is_empty(), "{what}: children left: {left:#?}");
            let stderr = std::fs::read_to_string(out.join("launcher.stderr")).unwrap_or_default();
            let stdout = std::fs::read_to_string(out.join("launcher.stdout")).unwrap_or_default();
            assert_eq!(
                status.code(),
                Some(128 + signal_number(sig)),
                "{what}: exit status {status}: {stderr}"
            );
            let tick = assert_stopped_where_it_stood(out, AGENTS as u64, &what);
            let said = format!(
                "interrupted by SIG{sig}: stopped every process; the run stands at tick {tick}"
            );
            assert!(
                stderr.contains(&said),
                "{what}: not said `{said}`: {stderr}"
            );
            assert!(
                stdout.contains(&format!("NOT FINISHED: interrupted at tick {tick}")),
                "{what}: the printed summary: {stdout}"
            );
            let report = std::fs::read_to_string(out.join("report.md")).expect("report.md");
            assert!(
                report.contains(&format!("interrupted at tick {tick}")),
                "{what}: report.md: {report}"
            );
        }
    }
}

/// How many rows `path` (a CSV file with a header) has, 0 if it does not exist yet.
fn csv_rows_if_any(path: &Path) -> usize {
    std::fs::read_to_string(path).map_or(0, |t| t.lines().count().saturating_sub(1))
}

/// A world started by hand (with a monitor and an agent, as on several machines) and
/// stopped by SIGINT or SIGTERM records the same as `run`: one `interrupted` event at its
/// tick, no death, the monitor's summary saying so; the world exits with 128 + the
/// signal's number, and the monitor and the agent end by themselves, well (the agent is
/// told the run is over when it next asks). Bounds: 120 s to start on a loaded machine;
/// the world's stop waits at most 10 s for the monitor, doubled, plus 20 s; the agent asks
/// after 1 s without an observation.
#[test]
fn a_world_started_by_hand_and_stopped_by_a_signal_records_where_it_stood() {
    for sig in ["INT", "TERM"] {
        let dir = tempfile::tempdir().expect("tempdir");
        let out = dir.path();
        let run = format!("byhand-stop-{sig}-{}", std::process::id());
        let by_hand = start_by_hand(
            out,
            &run,
            &[
                "--agents",
                "1",
                "--duration",
                "100000",
                "--deadline-ms",
                "10000",
            ],
            true,
            1,
            &["--lease-ms", "10000"],
        );
        let ByHand {
            mut world,
            monitor,
            agents,
            ..
        } = by_hand;
        let mut monitor = monitor.expect("a monitor");
        let ticking = within(Duration::from_secs(120), || {
            csv_rows_if_any(&out.join("timeseries.csv")) > 1
        });
        if !ticking {
            for c in [&mut world, &mut monitor] {
                let _ = c.kill();
            }
            panic!(
                "SIG{sig}: the run did not tick within 120 s:\n{}",
                std::fs::read_to_string(out.join("world.stderr")).unwrap_or_default()
            );
        }
        signal(world.id(), sig);
        let status = wait_bounded(&mut world, Duration::from_secs(40), "the stopped world");
        let log = std::fs::read_to_string(out.join("world.stderr")).unwrap_or_default();
        assert_eq!(
            status.code(),
            Some(128 + signal_number(sig)),
            "SIG{sig}: the world's exit status {status}: {log}"
        );
        assert!(log.contains("interrupted before the run finished"), "{log}");
        let monitor_status = wait_bounded(&mut monitor, Duration::from_secs(40), "the monitor");
        assert!(monitor_status.success(), "SIG{sig}: the monitor failed");
        for (id, mut agent) in agents.into_iter().enumerate() {
            let status = wait_bounded(&mut agent, Duration::from_secs(40), "the agent");
            assert!(status.success(), "SIG{sig}: agent {id} ended with {status}");
        }
        assert_stopped_where_it_stood(out, 1, &format!("by hand, SIG{sig}"));
    }
}
