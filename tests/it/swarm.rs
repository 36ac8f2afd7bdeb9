//! Whole swarms through `nodswarm run`: allocation, determinism, scale of process count.

use std::time::Duration;

use crate::harness::*;

const LIMIT: Duration = Duration::from_secs(240);

#[test]
fn eight_agent_processes_allocate_themselves_and_conserve_trash() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    let scenario = scenario("empty-start.toml");
    let mut args = vec![
        "--scenario",
        scenario.to_str().expect("utf-8"),
        "--agents",
        "8",
        "--duration",
        "30",
    ];
    // Every agent lives and answers every tick: it must, even on a loaded machine.
    args.extend(PATIENT);
    let r = run_swarm(&args, out, LIMIT);
    assert!(r.status.success(), "run failed: {}\n{}", r.stdout, r.stderr);
    let s = summary(out);
    assert_eq!(s["finished"], true);
    assert_eq!(u(&s, "ticks"), 600);
    assert_eq!(u(&s, "agents"), 8);

    // Eight distinct OS processes drove the eight robots.
    let mut pids: Vec<u64> = s["agent_pids"]
        .as_array()
        .expect("agent_pids")
        .iter()
        .map(|p| p.as_u64().expect("every robot had an agent"))
        .collect();
    pids.sort_unstable();
    pids.dedup();
    assert_eq!(
        pids.len(),
        8,
        "agent pids not distinct: {}",
        s["agent_pids"]
    );

    assert_trash_conserved(&s);
    assert!(u(&s, "trash_collected_total") > 0, "nothing collected");
    // Everyone starts in the empty patch 2; robots must find out and move to patch 1.
    assert!(u(&s, "switches_total") >= 1, "no robot switched patch");
    let rows = csv_rows(&out.join("timeseries.csv"));
    let both = rows
        .iter()
        .any(|r| r["agents_patch1"] != "0" && r["agents_patch2"] != "0");
    assert!(both, "never were agents in both patches at once");
    assert_eq!(
        u(&s, "missed_commands"),
        0,
        "a lockstep tick waited out its deadline"
    );
    // The summary table names the folder it wrote.
    assert!(
        r.stdout.contains(&out.display().to_string()),
        "{}",
        r.stdout
    );
    assert!(r.stdout.contains("collected"), "{}", r.stdout);
    // One log file per process.
    for name in ["world.log", "monitor.log", "agent-0.log", "agent-7.log"] {
        assert!(out.join("logs").join(name).exists(), "no {name}");
    }
}

#[test]
fn the_same_seed_gives_the_same_summary_and_another_seed_does_not() {
    let scenario = scenario("empty-start.toml");
    let scenario = scenario.to_str().expect("utf-8");
    let run = |seed: &str| {
        let dir = tempfile::tempdir().expect("tempdir");
        // A death or a missed tick would change the outcome: patient lease and deadline.
        let mut args = vec![
            "--scenario",
            scenario,
            "--agents",
            "6",
            "--duration",
            "30",
            "--seed",
            seed,
        ];
        args.extend(PATIENT);
        let r = run_swarm(&args, dir.path(), LIMIT);
        assert!(r.status.success(), "run failed: {}\n{}", r.stdout, r.stderr);
        comparable(summary(dir.path()))
    };
    let a = run("11");
    let b = run("11");
    assert_eq!(a, b, "two runs with seed 11 differ");
    let c = run("12");
    assert_ne!(a, c, "seed 12 gave the same summary as seed 11");
}

#[test]
fn a_realtime_run_paces_ticks_by_the_wall_clock() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    let r = run_swarm(
        &["--realtime", "--agents", "3", "--duration", "3"],
        out,
        LIMIT,
    );
    assert!(r.status.success(), "run failed: {}\n{}", r.stdout, r.stderr);
    let s = summary(out);
    assert_eq!(s["finished"], true);
    assert_eq!(u(&s, "ticks"), 60);
    assert_trash_conserved(&s);
    // 60 ticks of 50 ms cannot take less than 3 s of wall time (a lower bound only: a
    // loaded machine may take longer).
    let elapsed = s["wall"]["elapsed_s"].as_f64().expect("elapsed_s");
    assert!(elapsed >= 2.8, "60 realtime ticks took only {elapsed} s");
    // The world measured every tick's lateness against its schedule: 60 ticks, on time
    // within a quarter of 50 ms (12.5 ms), each tick in one bucket of the histogram.
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("realtime.json")).expect("realtime.json"),
    )
    .expect("realtime.json is JSON");
    assert_eq!(u(&report, "ticks"), 60);
    assert!(u(&report, "late_ticks") <= 60);
    assert!((report["on_time_ms"].as_f64().expect("on_time_ms") - 12.5).abs() < 1e-9);
    let p99 = report["lateness_p99_ms"].as_f64().expect("p99");
    assert!(p99 >= 0.0 && p99 <= report["lateness_max_ms"].as_f64().expect("max"));
    let in_buckets: u64 = report["histogram"]
        .as_array()
        .expect("histogram")
        .iter()
        .map(|b| u(b, "ticks"))
        .sum();
    assert_eq!(in_buckets, 60);
    // Agents' commands arrived and moved the robots.
    let agents = csv_rows(&out.join("agents.csv"));
    assert!(agents
        .iter()
        .all(|a| a["distance_m"].parse::<f64>().expect("f64") > 0.0));
}

#[test]
fn the_distributed_run_equals_the_one_process_reference() {
    run_equals_sim(&[]);
}

/// The same over the world's unix socket (`--transport unix`); the socket and Zenoh's
/// lock file beside it are gone once the run has ended.
#[test]
fn a_run_over_a_unix_socket_equals_the_one_process_reference() {
    let run = format!("unix-eq-sim-{}", std::process::id());
    run_equals_sim(&["--transport", "unix", "--run", &run]);
    let prefix = format!("nodswarm-{run}-");
    let left: Vec<_> = std::fs::read_dir(std::env::temp_dir())
        .expect("temp dir")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|name| name.starts_with(&prefix))
        .collect();
    assert!(left.is_empty(), "the run left {left:?} behind");
}

/// `run` with `run_flags` on six agents gives the same summary, trajectories and world
/// columns as `sim` of the same scenario.
fn run_equals_sim(run_flags: &[&str]) {
    let scenario = scenario("empty-start.toml");
    let scenario = scenario.to_str().expect("utf-8");
    let args = [
        "--scenario",
        scenario,
        "--agents",
        "6",
        "--duration",
        "30",
        "--seed",
        "5",
    ];
    let run_dir = tempfile::tempdir().expect("tempdir");
    // `sim` has no bus to lose an agent on or miss a tick: neither may `run`.
    let mut run_args = args.to_vec();
    run_args.extend(PATIENT);
    run_args.extend(run_flags);
    let r = run_swarm(&run_args, run_dir.path(), LIMIT);
    assert!(r.status.success(), "run failed: {}\n{}", r.stdout, r.stderr);
    // Lockstep measures no tick lateness: the run's files are the lockstep ones only.
    assert!(!run_dir.path().join("realtime.json").exists());
    let sim_dir = tempfile::tempdir().expect("tempdir");
    let mut cmd = nodswarm();
    cmd.arg("sim").args(args).arg("--out").arg(sim_dir.path());
    let child = spawn_logged(cmd, sim_dir.path(), "sim");
    let s = finish(child, sim_dir.path(), "sim", LIMIT);
    assert!(s.status.success(), "sim failed: {}", s.stderr);

    assert_eq!(
        comparable(summary(run_dir.path())),
        comparable(summary(sim_dir.path())),
        "summaries differ"
    );
    // Positions from the world and z, b, u, q, s from the agents, every 5 ticks: the
    // same bytes from six processes over Zenoh as from one loop.
    let read = |d: &std::path::Path, f: &str| std::fs::read_to_string(d.join(f)).expect(f);
    let (rt, st) = (
        read(run_dir.path(), "trajectories.csv"),
        read(sim_dir.path(), "trajectories.csv"),
    );
    assert_eq!(rt.lines().count(), 1 + 6 * (600 / 5 + 1));
    assert!(rt == st, "trajectories differ");
    // The world-derived columns of the time series too (the z-sign counts depend on
    // telemetry arriving before the state that follows it, which the bus does not order).
    let world_columns = |d: &std::path::Path| {
        csv_rows(&d.join("timeseries.csv"))
            .into_iter()
            .map(|mut r| {
                r.remove("z_positive");
                r.remove("z_negative");
                r
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(world_columns(run_dir.path()), world_columns(sim_dir.path()));
    // Both write the same report.
    for d in [run_dir.path(), sim_dir.path()] {
        for f in [
            "report.md",
            "opinions.png",
            "opinions.svg",
            "allocation.png",
            "arena-t0.png",
            "arena-t30.svg",
        ] {
            assert!(d.join(f).exists(), "{} has no {f}", d.display());
        }
    }
    // Every piece of trash is followed: those never picked up are the remaining ones.
    let trash = csv_rows(&run_dir.path().join("trash.csv"));
    let lying = trash.iter().filter(|r| r["picked_t_s"].is_empty()).count() as u64;
    assert_eq!(lying, u(&summary(run_dir.path()), "trash_remaining_total"));
}

/// Runs the shipped declustering scenario for 30 s over the bus, with the filter as given.
fn declustering(safety_on: bool) -> serde_json::Value {
    let text = std::fs::read_to_string(repo().join("deploy/scenarios/declustering.toml"))
        .expect("shipped scenario");
    let text = if safety_on {
        text
    } else {
        text.replace("enabled = true", "enabled = false")
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("declustering.toml");
    std::fs::write(&path, text).expect("write");
    let out = dir.path().join("out");
    let r = run_swarm(
        &[
            "--scenario",
            path.to_str().expect("utf-8"),
            "--duration",
            "30",
        ],
        &out,
        LIMIT,
    );
    assert!(r.status.success(), "run failed: {}\n{}", r.stdout, r.stderr);
    summary(&out)
}

#[test]
fn collision_avoidance_keeps_the_declustering_run_free_of_violations() {
    // Tolerance: 0.5 mm below the 0.15 m safety radius (the barrier condition is
    // continuous-time, applied over 20 ms ticks).
    let on = declustering(true);
    assert_eq!(u(&on, "ticks"), 1500);
    assert_eq!(u(&on, "safety_violations"), 0, "{on}");
    let min = on["min_pair_distance_m"]
        .as_f64()
        .expect("robots came within range");
    assert!(min >= 0.15 - 5e-4, "closest pair {min} m");
    assert_eq!(u(&on, "infeasible_solves"), 0);
    assert_trash_conserved(&on);
    // The same run without the filter collides: the check can fail.
    let off = declustering(false);
    assert!(u(&off, "safety_violations") > 0, "{off}");
    assert!(off["min_pair_distance_m"].as_f64().expect("min") < 0.15);
}
