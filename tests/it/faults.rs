//! Faults injected into a running swarm.

use std::path::Path;
use std::process::Child;
use std::time::Duration;

use crate::harness::*;

/// A `nodswarm run` whose agent `victim` was SIGKILLed mid-run.
struct KilledRun {
    launcher: Child,
    /// The killed agent's pid and command line (to start it again the same way).
    victim_pid: u32,
    victim_args: Vec<String>,
}

/// The agents' lease in these runs: long, so that on a loaded machine no agent starved of
/// CPU is declared dead besides the victim; and far longer than it takes to notice a
/// SIGKILL (the closed connection tells the world at once), so that a detection that
/// waited for the lease shows (see `missed_commands` below).
const LEASE_MS: u64 = 10_000;

/// The lockstep deadline (the default): how long a tick waits for a live agent's command.
const DEADLINE_MS: u64 = 2_000;

/// The ticks that would wait out the deadline for a killed agent if the world noticed the
/// kill only by its lease, at least 3/4 of a lease after it.
const LEASE_TICKS: u64 = 3 * LEASE_MS / 4 / DEADLINE_MS;
const _: () = assert!(
    LEASE_TICKS > 2,
    "the lease must tell the two detections apart"
);

/// Starts `nodswarm run --agents N --duration S` into `out`, waits until the world has
/// started ticking, then kills agent `victim` with SIGKILL.
fn run_and_kill(out: &Path, tag: &str, agents: u32, duration_s: u32, victim: u32) -> KilledRun {
    let run_name = format!("{tag}-{}", std::process::id());
    let mut cmd = nodswarm();
    cmd.args(["run", "--run", &run_name, "--quiet"])
        .args([
            "--agents",
            &agents.to_string(),
            "--duration",
            &duration_s.to_string(),
            "--lease-ms",
            &LEASE_MS.to_string(),
            "--deadline-ms",
            &DEADLINE_MS.to_string(),
        ])
        .arg("--out")
        .arg(out);
    let launcher = spawn_logged(cmd, out, "launcher");
    let id_flag = format!("--id={victim} ");
    let victim_pid = find_process(&["agent", &id_flag, &run_name], Duration::from_secs(60))
        .unwrap_or_else(|| panic!("agent {victim} process not found"));
    assert!(
        wait_for_text(
            &out.join("logs/world.log"),
            "run started",
            Duration::from_secs(120)
        ),
        "the world never started"
    );
    std::thread::sleep(Duration::from_millis(300));
    // Read now, not when found: an agent is started through `nice`, which becomes the
    // agent in the same process, and until then the line is nice's.
    let victim_args = cmdline(victim_pid);
    assert!(
        victim_args[0].ends_with("nodswarm"),
        "agent {victim}'s process runs {victim_args:?}"
    );
    let status = std::process::Command::new("kill")
        .args(["-9", &victim_pid.to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success(), "kill -9 {victim_pid} failed");
    KilledRun {
        launcher,
        victim_pid,
        victim_args,
    }
}

/// The command line of a running process, as its arguments.
fn cmdline(pid: u32) -> Vec<String> {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .expect("process exists")
        .split(|b| *b == 0)
        .filter(|a| !a.is_empty())
        .map(|a| String::from_utf8_lossy(a).into_owned())
        .collect()
}

#[test]
fn a_killed_agent_is_noticed_and_the_run_goes_on_without_waiting_for_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    // Long enough in simulated time that the kill lands mid-run.
    let killed = run_and_kill(out, "kill", 8, 600, 3);
    let r = finish(killed.launcher, out, "launcher", Duration::from_secs(600));
    assert!(r.status.success(), "run failed: {}\n{}", r.stdout, r.stderr);
    let s = summary(out);
    assert_eq!(s["finished"], true);
    assert_eq!(u(&s, "ticks"), 12_000);
    let deaths = s["deaths"].as_array().expect("deaths");
    assert_eq!(deaths.len(), 1, "deaths: {deaths:?}");
    assert_eq!(u(&deaths[0], "agent"), 3);
    let t = deaths[0]["t_s"].as_f64().expect("t_s");
    assert!(t > 0.0 && t < 600.0, "death at {t}");
    assert_eq!(u(&s, "agents_alive"), 7);
    // Liveliness told the world at once: at most the tick of the kill waited out the
    // deadline for the dead agent. Had the world waited for the lease (at least 3/4 of
    // it: the last keep-alive is at most a quarter lease old), every tick until then would
    // have waited out the deadline: `LEASE_TICKS`, more than 1.
    assert!(
        u(&s, "missed_commands") <= 1,
        "missed {} (a detection by the lease misses {LEASE_TICKS} or more)",
        u(&s, "missed_commands")
    );
    assert_trash_conserved(&s);
    // The dead robot stood still: everyone else travelled on after the death.
    let agents = csv_rows(&out.join("agents.csv"));
    let dist = |i: usize| agents[i]["distance_m"].parse::<f64>().expect("distance");
    assert!(agents[3]["alive"] == "false");
    let others_min = (0..8)
        .filter(|i| *i != 3)
        .map(dist)
        .fold(f64::INFINITY, f64::min);
    assert!(
        dist(3) < others_min,
        "dead robot 3 travelled {} m, others at least {others_min}",
        dist(3)
    );
}

#[test]
fn an_agent_restarted_after_a_kill_rejoins_and_drives_its_robot_again() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    let killed = run_and_kill(out, "rejoin", 4, 900, 2);
    assert!(
        wait_for_text(
            &out.join("logs/world.log"),
            "Died { agent: 2 }",
            Duration::from_secs(30)
        ),
        "the world did not notice the death"
    );
    let mut again = nodswarm();
    again.args(&killed.victim_args[1..]);
    let restarted = spawn_logged(again, out, "agent-2-restarted");

    let r = finish(killed.launcher, out, "launcher", Duration::from_secs(600));
    assert!(r.status.success(), "run failed: {}\n{}", r.stdout, r.stderr);
    let a = finish(restarted, out, "agent-2-restarted", Duration::from_secs(30));
    assert!(a.status.success(), "restarted agent failed: {}", a.stderr);
    let s = summary(out);
    assert_eq!(s["finished"], true);
    assert_eq!(s["deaths"].as_array().expect("deaths").len(), 1);
    assert_eq!(u(&s, "rejoins"), 1);
    assert_eq!(
        u(&s, "agents_alive"),
        4,
        "the restarted agent is not live at the end"
    );
    let pid = s["agent_pids"][2].as_u64().expect("pid");
    assert_ne!(
        pid,
        u64::from(killed.victim_pid),
        "robot 2 still attributed to the killed process"
    );
    // The new process answered every tick after it joined (lockstep would otherwise have
    // waited out the deadline on each of thousands of ticks).
    assert!(
        u(&s, "missed_commands") <= 2,
        "missed {}",
        u(&s, "missed_commands")
    );
    assert_trash_conserved(&s);
}

/// SIGTERM while the launcher is still starting its agent processes: every process it
/// started is stopped, none left running in its own process group.
#[test]
fn terminating_the_launcher_while_it_starts_agents_leaves_no_process_behind() {
    const AGENTS: usize = 600;
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    let run_name = format!("sigterm-start-{}", std::process::id());
    let mut cmd = nodswarm();
    cmd.args([
        "run",
        "--agents",
        &AGENTS.to_string(),
        "--duration",
        "1",
        "--quiet",
    ])
    .args(["--run", &run_name])
    .arg("--out")
    .arg(out);
    let launcher = spawn_logged(cmd, out, "launcher");
    // The first agent's log appears when its process is spawned; the other 599 follow in
    // batches of 50 with a pause between them.
    let first = out.join("logs/agent-0.log");
    let until = std::time::Instant::now() + Duration::from_secs(120);
    while !first.exists() && std::time::Instant::now() < until {
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(first.exists(), "the launcher never started an agent");
    let pid = launcher.id().to_string();
    assert!(std::process::Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .expect("kill runs")
        .success());
    let r = finish(launcher, out, "launcher", Duration::from_secs(120));
    assert!(!r.status.success(), "a terminated run reported success");
    assert!(r.stderr.contains("interrupted"), "{}", r.stderr);
    let started = std::fs::read_dir(out.join("logs"))
        .expect("logs")
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("agent-"))
        .count();
    eprintln!("{started} of {AGENTS} agent processes had been started");
    assert_eq!(
        find_process(&[&run_name], Duration::from_millis(200)),
        None,
        "a process of the terminated run is still running"
    );
}

#[test]
fn interrupting_the_launcher_stops_every_child_and_keeps_the_partial_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    let run_name = format!("sigint-{}", std::process::id());
    let mut cmd = nodswarm();
    cmd.args([
        "run",
        "--agents",
        "4",
        "--duration",
        "100000",
        "--run",
        &run_name,
        "--quiet",
    ])
    .arg("--out")
    .arg(out);
    let launcher = spawn_logged(cmd, out, "launcher");
    assert!(
        wait_for_text(
            &out.join("logs/world.log"),
            "run started",
            Duration::from_secs(120)
        ),
        "the world never started"
    );
    // Interrupted once the swarm has ticked and the monitor has written a row of it (on a
    // loaded machine the first tick may come seconds after the world's start).
    let until = std::time::Instant::now() + Duration::from_secs(120);
    while std::fs::read_to_string(out.join("timeseries.csv")).map_or(0, |t| t.lines().count()) < 2 {
        assert!(std::time::Instant::now() < until, "the swarm never ticked");
        std::thread::sleep(Duration::from_millis(50));
    }
    let pid = launcher.id().to_string();
    assert!(std::process::Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .expect("kill runs")
        .success());
    let r = finish(launcher, out, "launcher", Duration::from_secs(60));
    assert!(!r.status.success(), "an interrupted run reported success");
    assert!(r.stderr.contains("interrupted"), "{}", r.stderr);
    // No process of this run is left behind.
    assert_eq!(
        find_process(&[&run_name], Duration::from_millis(200)),
        None,
        "a child of the interrupted run is still running"
    );
    // The monitor wrote what it had, marked unfinished, and the totals still balance.
    let s = summary(out);
    assert_eq!(s["finished"], false);
    assert!(u(&s, "ticks") > 0);
    assert_trash_conserved(&s);
}

/// The agents' lease in the world-hang runs: long enough that on a loaded machine no
/// agent starved of CPU is declared dead (the launcher's default), and the world's hang
/// twice as long, so that the router finds every agent's link expired as it wakes.
const HANG_LEASE_MS: u64 = 3_000;
const WORLD_HANG_S: u64 = 2 * HANG_LEASE_MS / 1000;
const _: () = assert!(
    WORLD_HANG_S * 1000 > HANG_LEASE_MS,
    "the hang must outlast the lease"
);

/// A row of a CSV file, by column name.
type Row = std::collections::BTreeMap<String, String>;

/// `nodswarm run --agents 3 --duration 6 --chaos PLAN` with the hang lease and a patient
/// deadline; it must end well. Returns the rows of `events.csv` and the fault rows of the
/// world's stop and cont.
fn run_world_hang(out: &Path, plan: &str) -> (Vec<Row>, Row, Row) {
    let lease = HANG_LEASE_MS.to_string();
    let args = [
        "--agents",
        "3",
        "--duration",
        "6",
        "--lease-ms",
        &lease,
        "--deadline-ms",
        "10000",
        "--chaos",
        plan,
    ];
    let r = run_swarm(&args, out, Duration::from_secs(300));
    assert!(r.status.success(), "run failed: {}\n{}", r.stdout, r.stderr);
    let rows = csv_rows(&out.join("events.csv"));
    let fault = |what: &str| {
        rows.iter()
            .find(|r| r["event"] == "fault" && r["detail"].starts_with(what))
            .unwrap_or_else(|| panic!("no fault row for {what}: {rows:#?}"))
            .clone()
    };
    let (stop, cont) = (fault("stop world"), fault("cont world"));
    let wall = |r: &Row| -> u64 { r["wall_ms"].parse().expect("wall_ms") };
    assert!(
        wall(&cont) - wall(&stop) > HANG_LEASE_MS,
        "the world's hang did not outlast the lease: {stop:?} {cont:?}"
    );
    (rows, stop, cont)
}

/// Agent `id` reported an opinion (telemetry joined to its trajectory) at a tick after
/// `tick`, and its robot moved after it.
fn decided_after(out: &Path, id: u32, tick: u64) -> bool {
    let rows: Vec<_> = csv_rows(&out.join("trajectories.csv"))
        .into_iter()
        .filter(|r| r["agent"] == id.to_string())
        .filter(|r| r["tick"].parse::<u64>().expect("a tick") > tick)
        .collect();
    let opinions = rows.iter().filter(|r| !r["z"].is_empty()).count();
    let at = |r: &Row| (r["x"].clone(), r["y"].clone());
    let moved = rows.first().map(at) != rows.last().map(at);
    opinions > 1 && moved
}

/// The command: the world hung for twice the agents' lease. The router, waking,
/// expires every agent's link before reading the keep-alives that waited in it, and the
/// world used to mark all three dead right after the cont and finish the run without
/// them. Now the world knows it stood still itself: the tokens come back with the agents'
/// reconnect, no one dies, and every agent decides and moves after the cont.
#[test]
fn a_world_hung_longer_than_the_lease_loses_no_agent() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    let plan = format!("stop world at 1s, cont after {WORLD_HANG_S}s");
    let (rows, _, cont) = run_world_hang(out, &plan);
    let died: Vec<_> = rows.iter().filter(|r| r["event"] == "died").collect();
    assert!(
        died.is_empty(),
        "agents declared dead for the world's hang: {died:#?}"
    );
    let s = summary(out);
    assert_eq!(s["finished"], true);
    assert_eq!(u(&s, "agents_alive"), 3, "{s}");
    assert_trash_conserved(&s);
    let cont_tick: u64 = cont["tick"].parse().expect("a tick");
    for id in 0..3 {
        assert!(
            decided_after(out, id, cont_tick),
            "agent {id} neither decided nor moved after the cont (tick {cont_tick})"
        );
    }
    // The allocation goes on: every sample after the cont counts three live agents, each
    // with an opinion.
    let after: Vec<_> = csv_rows(&out.join("timeseries.csv"))
        .into_iter()
        .filter(|r| r["tick"].parse::<u64>().expect("a tick") > cont_tick)
        .collect();
    assert!(!after.is_empty(), "no sample after the cont");
    for r in &after {
        let n = |k: &str| r[k].parse::<u32>().expect("a count");
        assert_eq!(n("alive"), 3, "{r:?}");
        assert_eq!(n("z_positive") + n("z_negative"), 3, "{r:?}");
    }
}

/// An agent killed while the world hangs is still found dead, and it only: its token does
/// not come back after the world's stall, while the two others' do. Its death is logged
/// after the fault that caused it.
#[test]
fn an_agent_killed_during_a_world_hang_is_the_only_one_found_dead() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    let plan = format!("stop world at 1s, cont after {WORLD_HANG_S}s; kill agent 1 at 1s");
    let (rows, _, cont) = run_world_hang(out, &plan);
    let died: Vec<_> = rows.iter().filter(|r| r["event"] == "died").collect();
    assert_eq!(died.len(), 1, "deaths: {died:#?}");
    assert_eq!(died[0]["agent"], "1", "{died:#?}");
    let seq = |r: &Row| -> u64 { r["seq"].parse().expect("a seq") };
    let kill = rows
        .iter()
        .find(|r| r["event"] == "fault" && r["detail"].starts_with("kill agent 1"))
        .expect("the kill is on record");
    assert!(
        seq(died[0]) > seq(kill),
        "the death is logged before its fault: {rows:#?}"
    );
    let s = summary(out);
    assert_eq!(s["finished"], true);
    assert_eq!(u(&s, "agents_alive"), 2, "{s}");
    let cont_tick: u64 = cont["tick"].parse().expect("a tick");
    for id in [0, 2] {
        assert!(
            decided_after(out, id, cont_tick),
            "agent {id} neither decided nor moved after the cont (tick {cont_tick})"
        );
    }
}

/// The bytes of `path` up to its last line end, without the rows of a last tick that has
/// fewer than `per_tick` of them: the rows a killed writer had completed.
fn complete_rows(path: &Path, per_tick: usize) -> Vec<u8> {
    let mut bytes = std::fs::read(path).expect("file exists");
    let end = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    bytes.truncate(end);
    let text = String::from_utf8(bytes).expect("UTF-8");
    let lines: Vec<&str> = text.lines().collect();
    let tick = |l: &str| l.split(',').nth(1).map(str::to_owned);
    let last = lines.last().and_then(|l| tick(l));
    let in_last = lines.iter().rev().take_while(|l| tick(l) == last).count();
    let keep = if in_last < per_tick {
        lines.len() - in_last
    } else {
        lines.len()
    };
    lines[..keep]
        .iter()
        .flat_map(|l| [l.as_bytes(), b"\n"].concat())
        .collect()
}

#[test]
fn a_monitor_resumed_without_a_usable_snapshot_keeps_every_row_on_disk() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    let run = format!("noresume-{}", std::process::id());
    let world_args = ["--agents", "3", "--duration", "120", "--wait-monitor"];
    let mut roles = start_by_hand(out, &run, &world_args, true, 3, &[]);
    // Mid-run: some rows streamed.
    let rows_streamed = poll(Duration::from_secs(120), || {
        let text = std::fs::read_to_string(out.join("trajectories.csv")).ok()?;
        (text.lines().count() > 300).then_some(())
    });
    assert!(rows_streamed.is_some(), "the monitor streamed no rows");
    let mut monitor = roles.monitor.take().expect("a monitor");
    monitor.kill().expect("SIGKILL the monitor");
    let _ = monitor.wait();
    // Both snapshots garbage (a torn disk, or a kill before the first one was written).
    for slot in ["monitor-a.snap", "monitor-b.snap"] {
        std::fs::write(out.join(slot), b"not a snapshot").expect("garbage written");
    }
    let before: Vec<(&str, Vec<u8>)> = [("timeseries.csv", 1), ("trajectories.csv", 3)]
        .into_iter()
        .map(|(f, per_tick)| (f, complete_rows(&out.join(f), per_tick)))
        .collect();
    let resumed = role(
        &["monitor", "--out", out.to_str().expect("UTF-8"), "--resume"],
        "--connect",
        &roles.endpoint,
        &run,
    );
    let resumed = spawn_logged(resumed, out, "monitor");
    all_end_well(roles.world, Some(resumed), roles.agents, out);
    for (file, rows) in &before {
        let after = std::fs::read(out.join(file)).expect("file exists");
        assert!(
            after.len() > rows.len() && after.starts_with(rows),
            "{file}: the {} bytes written before the restart are not kept as they were",
            rows.len()
        );
    }
    // Nothing repeated and nothing missing: the world waited for the monitor, and the
    // resumed one took the ticks after the rows on disk from the world's ring.
    let sim_dir = sim(&["--agents", "3", "--duration", "120"]);
    let ticks = |d: &Path, f: &str| -> Vec<(String, String)> {
        csv_rows(&d.join(f))
            .into_iter()
            .map(|r| {
                (
                    r["tick"].clone(),
                    r.get("agent").cloned().unwrap_or_default(),
                )
            })
            .collect()
    };
    for file in ["timeseries.csv", "trajectories.csv"] {
        assert_eq!(
            ticks(out, file),
            ticks(sim_dir.path(), file),
            "{file}: the rows' ticks differ from the run without the kill"
        );
    }
}
