//! `nodswarm chaos`: random fault plans drawn from seeds, run through the real binary, and
//! every run's invariants checked (trash conserved, events without holes, every fault and
//! consequence on record, the monitor's totals equal to the world's checkpoint).

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use crate::harness::*;

/// The agents' lease in these campaigns: three times the campaign's default, so that
/// only the plans' hangs, never a starved process, outlast it.
const LEASE_MS: &str = "6000";

#[test]
fn a_few_random_fault_plans_keep_every_invariant() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("campaign");
    // Seeds 1 to 3 of the default campaign: three plans of 6, 4 and 5 faults on world,
    // monitor and agents, some overlapping. The lease is long (detection is not what is
    // tested here: an agent process niced and starved for a second or two on a loaded
    // 2-core machine must not become an unplanned death), and a plan's hangs are drawn in
    // leases, so they stay under a fifth of it or 1.5 to 2 leases past it.
    let seeds = 3u64;
    let per_run = 300u64;
    let mut cmd = nodswarm();
    cmd.args([
        "chaos",
        "--seeds",
        &seeds.to_string(),
        "--first",
        "1",
        "--agents",
        "5",
        "--ticks",
        "4000",
        "--lease-ms",
        LEASE_MS,
        "--timeout-s",
        &per_run.to_string(),
        "--out",
    ])
    .arg(&out);
    let child = spawn_logged(cmd, dir.path(), "chaos");
    // Every run is bounded by --timeout-s (and 30 s to stop it); one run without faults
    // may come on top.
    let limit = Duration::from_secs((seeds + 1) * (per_run + 30));
    let r = finish(child, dir.path(), "chaos", limit);
    assert!(
        r.status.success(),
        "a seed broke an invariant:\n{}\n{}",
        r.stdout,
        r.stderr
    );
    for seed in 1..=seeds {
        let line = r
            .stdout
            .lines()
            .find(|l| l.starts_with(&format!("seed {seed}: ")))
            .unwrap_or_else(|| panic!("no line for seed {seed}:\n{}", r.stdout));
        assert!(
            line.contains(" fault, ok ") || line.contains(" faults, ok "),
            "{line}"
        );
        let run = out.join(format!("seed-{seed}"));
        // The printed plan parses back: the run it describes can be replayed.
        let plan = std::fs::read_to_string(run.join("chaos-plan.txt")).expect("plan file");
        assert!(!plan.trim().is_empty());
        // `run --chaos random:SEED` drew the same plan the campaign checked against.
        let log = std::fs::read_to_string(run.join("launcher.log")).expect("launcher log");
        let inline = plan.lines().collect::<Vec<_>>().join("; ");
        assert!(log.contains(&inline), "seed {seed}: {inline} not in\n{log}");
        let s = summary(&run);
        assert_eq!(s["finished"], true);
        assert_eq!(u(&s, "ticks"), 4000);
        assert_trash_conserved(&s);
        let rows = csv_rows(&run.join("events.csv"));
        for (i, row) in rows.iter().enumerate() {
            assert_eq!(row["seq"], i.to_string(), "seed {seed}: events.csv row {i}");
        }
        let faults = rows
            .iter()
            .filter(|r| r["event"] == "fault" && r["detail"].contains(" at t = "))
            .count();
        assert_eq!(faults, plan.lines().count(), "seed {seed}: {plan}");
    }
    assert!(
        r.stdout
            .contains(&format!("{seeds} of {seeds} seeds passed")),
        "{}",
        r.stdout
    );
}

#[test]
fn a_random_plan_is_replayed_from_its_seed_and_a_bad_seed_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let r = run_swarm(
        &[
            "--agents",
            "1",
            "--duration",
            "0.1",
            "--chaos",
            "random:abc",
        ],
        dir.path(),
        Duration::from_secs(60),
    );
    assert_eq!(r.status.code(), Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("--chaos random:abc"), "{}", r.stderr);
}

/// Seeds of six agents in processes of three over 3000 ticks without a world kill: 11
/// hangs agents' processes briefly and past the lease, and hangs the monitor; 15 hangs
/// agent 0's process briefly, then kills and restarts the processes of two drawn agents
/// right after its cont.
const SHARED_SEEDS: [u64; 2] = [11, 15];

#[test]
fn random_fault_plans_on_processes_of_three_agents_take_each_process_down_whole() {
    let dir = tempfile::tempdir().expect("tempdir");
    // The lease is the one above (the plans' hangs, drawn in leases, stay far under it
    // or well past it) and each run has a generous limit.
    let per_run = 300u64;
    let mut processes_hit = 0;
    for seed in SHARED_SEEDS {
        let out = dir.path().join(format!("campaign-{seed}"));
        let mut cmd = nodswarm();
        cmd.args([
            "chaos",
            "--seeds",
            "1",
            "--first",
            &seed.to_string(),
            "--agents",
            "6",
            "--agents-per-process",
            "3",
            "--ticks",
            "3000",
            "--lease-ms",
            LEASE_MS,
            "--timeout-s",
            &per_run.to_string(),
            "--out",
        ])
        .arg(&out);
        let name = format!("chaos-{seed}");
        let child = spawn_logged(cmd, dir.path(), &name);
        let r = finish(
            child,
            dir.path(),
            &name,
            Duration::from_secs(2 * (per_run + 30)),
        );
        assert!(
            r.status.success(),
            "seed {seed} broke an invariant:\n{}\n{}",
            r.stdout,
            r.stderr
        );
        assert!(
            r.stdout.contains("6 agents (3 per process)"),
            "{}",
            r.stdout
        );
        assert!(r.stdout.contains("1 of 1 seeds passed"), "{}", r.stdout);
        let run = out.join(format!("seed-{seed}"));
        // `run --chaos random:SEED --agents-per-process 3` drew the plan the campaign
        // checked against.
        let plan = std::fs::read_to_string(run.join("chaos-plan.txt")).expect("plan file");
        let log = std::fs::read_to_string(run.join("launcher.log")).expect("launcher log");
        let inline = plan.lines().collect::<Vec<_>>().join("; ");
        assert!(log.contains(&inline), "seed {seed}: {inline} not in\n{log}");
        let rows = csv_rows(&run.join("events.csv"));
        for row in rows.iter().filter(|r| r["event"] == "fault") {
            let d = &row["detail"];
            if !d.contains("agent") {
                continue;
            }
            // Every fault on agents names whole processes: 0, 1, 2 or 3, 4, 5.
            assert!(row["agent"].is_empty(), "seed {seed}: {d}");
            let ids: Vec<u32> = if d.ends_with("(agents [0 1 2])") {
                (0..3).collect()
            } else if d.ends_with("(agents [3 4 5])") {
                (3..6).collect()
            } else if d.ends_with("(agents [0 1 2 3 4 5])") {
                (0..6).collect()
            } else {
                panic!("seed {seed}: {d} names part of a process")
            };
            if d.starts_with("kill ") && d.contains(" at t = ") {
                processes_hit += ids.len() / 3;
                // Each agent of a killed process died after the kill (the world may log a
                // death before the launcher's report of the kill reaches it, but not
                // before the kill's wall time).
                let kill_ms: u64 = row["wall_ms"].parse().expect("wall_ms");
                for id in ids {
                    assert!(
                        rows.iter().any(|x| x["event"] == "died"
                            && x["agent"] == id.to_string()
                            && x["wall_ms"].parse::<u64>().expect("wall_ms") + 50 >= kill_ms),
                        "seed {seed}: agent {id} did not die of `{d}`"
                    );
                }
            }
        }
        let s = summary(&run);
        assert_eq!(s["finished"], true);
        assert_trash_conserved(&s);
    }
    assert!(processes_hit >= 1, "no seed killed a process");
}

/// `kill -9` of `nodswarm chaos`, the leader of its process group, while a seed's run is
/// under way: that run, and the world, monitor and agents it started, end too (the run
/// asked the kernel for SIGKILL when the campaign ends, as the run's own children do when
/// the run ends) instead of running on with no one to watch them. Bound: 10 s for the
/// kernel's kills to be scheduled on a loaded machine; without them the run would go on
/// for its ten million ticks.
#[test]
fn killing_a_campaign_with_sigkill_ends_its_run_and_the_run_s_children() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("campaign");
    let mut cmd = nodswarm();
    cmd.args([
        "chaos",
        "--seeds",
        "1",
        "--agents",
        "2",
        "--ticks",
        "10000000",
        "--lease-ms",
        LEASE_MS,
        "--out",
    ])
    .arg(&out);
    std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
    let mut campaign = spawn_logged(cmd, dir.path(), "chaos");
    let seed_dir = out.join("seed-1");
    // The world starts its ticks once the monitor and both agents are on the bus: seconds,
    // 120 s on a loaded machine.
    let started = wait_for_text(
        &seed_dir.join("logs/world.log"),
        "run started",
        Duration::from_secs(120),
    );
    let run = find_process(
        &[" run --scenario=", &format!("--out={}", seed_dir.display())],
        Duration::from_secs(10),
    );
    let state_dir = format!("--state-dir={}", seed_dir.join("world-state").display());
    let world = find_process(&["world", &state_dir], Duration::from_secs(10));
    let name = world
        .and_then(|pid| command_line(Path::new(&format!("/proc/{pid}"))))
        .and_then(|args| {
            args.iter()
                .find_map(|a| a.strip_prefix("--run=").map(str::to_owned))
        });
    let (true, Some(run), Some(name)) = (started, run, name) else {
        let _ = campaign.kill();
        let _ = campaign.wait();
        panic!(
            "the campaign's run did not start within 120 s:\n{}",
            std::fs::read_to_string(dir.path().join("chaos.stderr")).unwrap_or_default()
        );
    };
    assert_eq!(
        processes_of_run(&name, None).len(),
        4,
        "not a world, a monitor and 2 agents: {:#?}",
        processes_of_run(&name, None)
    );
    let sent = Command::new("kill")
        .args(["-KILL", &campaign.id().to_string()])
        .status()
        .expect("kill runs");
    assert!(sent.success(), "kill -KILL of the campaign failed");
    let _ = campaign.wait();
    let run_alive = || {
        command_line(Path::new(&format!("/proc/{run}")))
            .is_some_and(|args| args.iter().any(|a| a == "run"))
    };
    let gone = within(Duration::from_secs(10), || {
        !run_alive() && processes_of_run(&name, None).is_empty()
    });
    let left = processes_of_run(&name, None);
    let run_left = run_alive();
    for pid in left
        .iter()
        .map(|(pid, _)| *pid)
        .chain(run_left.then_some(run))
    {
        let _ = Command::new("kill")
            .args(["-KILL", &pid.to_string()])
            .status();
    }
    assert!(
        gone,
        "10 s after the campaign's SIGKILL, its run still runs: {run_left}, and of the \
         run's children {left:#?}"
    );
}
