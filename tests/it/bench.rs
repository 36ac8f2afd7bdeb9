//! `nodswarm bench scale --quick --transport tcp,unix` and `nodswarm bench realtime
//! --quick`: the benchmarks keep working end to end (no figure is asserted: machines are
//! shared and noisy). Every variant runs at
//! every size, over loopback TCP and over the world's unix socket, each run
//! is a whole swarm that finishes with every agent joined (the echo floor's included),
//! and the table's figures are consistent with one another and with the runs' own files.

use std::time::Duration;

use serde_json::Value;

use crate::harness::*;

#[test]
fn the_quick_scale_bench_runs_every_variant_and_writes_its_table() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("bench");
    let mut cmd = nodswarm();
    cmd.args([
        "bench",
        "scale",
        "--quick",
        "--transport",
        "tcp,unix",
        "--out",
    ])
    .arg(&out);
    let r = finish(
        spawn_logged(cmd, dir.path(), "bench"),
        dir.path(),
        "bench",
        Duration::from_secs(600),
    );
    assert!(r.status.success(), "{}\n{}", r.stdout, r.stderr);
    let bench: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("bench.json")).expect("bench.json"))
            .expect("bench.json is JSON");
    let bus = &bench["bus"];
    assert!(bus["p50_us"].as_f64().expect("p50") > 0.0);
    assert!(bus["p99_us"].as_f64() >= bus["p50_us"].as_f64());
    assert_eq!(bus["rounds"], 100);
    assert!(bench["machine"]["cores"].as_u64().expect("cores") >= 1);
    assert!(bench["machine"]["zenoh"]
        .as_str()
        .expect("zenoh")
        .starts_with("v1."));

    let rows = bench["rows"].as_array().expect("rows");
    let variants: Vec<(String, u64, u64)> = rows
        .iter()
        .map(|r| {
            (
                r["variant"].as_str().expect("variant").to_owned(),
                r["agents"].as_u64().expect("agents"),
                r["processes"].as_u64().expect("processes"),
            )
        })
        .collect();
    let want = [
        ("sim", 1, 0),
        ("echo", 1, 1),
        ("null", 1, 1),
        ("nodswarm", 1, 1),
        ("null/unix", 1, 1),
        ("nodswarm/unix", 1, 1),
        ("sim", 4, 0),
        ("echo", 4, 4),
        ("null", 4, 4),
        ("nodswarm", 4, 4),
        ("null/unix", 4, 4),
        ("nodswarm/unix", 4, 4),
        ("null-k2", 4, 2),
        ("nodswarm-k2", 4, 2),
        ("null-k2/unix", 4, 2),
        ("nodswarm-k2/unix", 4, 2),
    ];
    assert_eq!(
        variants,
        want.map(|(v, n, p)| (v.to_owned(), n, p)).to_vec(),
        "one row per variant and size, with its processes"
    );
    for r in rows {
        let what = format!("{} at {}", r["variant"], r["agents"]);
        let ticks_per_s = r["ticks_per_s"].as_f64().expect("ticks/s");
        assert!(ticks_per_s > 0.0, "{what}");
        let steps = r["agent_steps_per_s"].as_f64().expect("agent-steps/s");
        let agents = r["agents"].as_f64().expect("agents");
        assert!(
            (steps - ticks_per_s * agents).abs() < 1e-6 * steps,
            "{what}"
        );
        assert_eq!(r["ticks"], 100, "{what}");
        if r["variant"] == "sim" {
            continue;
        }
        // A real swarm: everyone joined before the first tick, nobody died or rejoined.
        assert_eq!(r["all_joined"], true, "{what}");
        assert_eq!(r["deaths"], 0, "{what}");
        assert!(r["startup_s"].as_f64().expect("startup") > 0.0, "{what}");
        assert!(
            r["tick_p99_ms"].as_f64() >= r["tick_p50_ms"].as_f64(),
            "{what}"
        );
        assert!(
            r["pss_kib_per_process"].as_u64().expect("PSS") > 0,
            "{what}"
        );
        let cpu = &r["cpu_us_per_agent_step"];
        for class in ["world", "monitor", "agents", "launcher"] {
            assert!(cpu[class].as_f64().expect(class) >= 0.0, "{what}: {class}");
        }
        if r["variant"] == "echo" {
            // The echo floor is no `run`: it has no summary, only its processes' logs.
            let logs = out.join("runs").join(format!("echo-{}", r["agents"]));
            for i in 0..r["agents"].as_u64().expect("agents") {
                assert!(
                    logs.join(format!("logs/echo-{i}.log")).exists(),
                    "{what}: {i}"
                );
            }
            continue;
        }
        // The run's own folder holds the monitor's summary of the same run.
        // `null/unix` runs in `runs/null-unix-N`.
        let run = out.join("runs").join(format!(
            "{}-{}",
            r["variant"].as_str().expect("variant").replace('/', "-"),
            r["agents"]
        ));
        let s = summary(&run);
        assert_eq!(s["finished"], true, "{what}");
        assert_eq!(s["ticks"], r["ticks"], "{what}");
        assert_trash_conserved(&s);
    }
    // `null` and `nodswarm` (one agent per process) are set against the echo of their
    // size: their ticks/s divided by its; no other row is.
    let find = |variant: &str, agents: u64| {
        rows.iter()
            .find(|r| r["variant"] == variant && r["agents"] == agents)
            .expect(variant)
    };
    for agents in [1, 4] {
        let echo = find("echo", agents)["ticks_per_s"].as_f64().expect("echo");
        for variant in ["null", "nodswarm", "null/unix", "nodswarm/unix"] {
            let r = find(variant, agents);
            let ratio = r["vs_echo"].as_f64().expect("vs_echo");
            let want = r["ticks_per_s"].as_f64().expect("ticks/s") / echo;
            assert!((ratio - want).abs() < 1e-9 * want, "{variant} at {agents}");
        }
    }
    for variant in ["sim", "echo", "null-k2", "nodswarm-k2"] {
        assert!(find(variant, 4)["vs_echo"].is_null(), "{variant}");
    }
    // Null agents hold still: no robot ever changes patch.
    for null in [
        "null-1",
        "null-4",
        "null-k2-4",
        "null-unix-1",
        "null-unix-4",
        "null-k2-unix-4",
    ] {
        assert_eq!(
            summary(&out.join("runs").join(null))["switches_total"],
            0,
            "{null}"
        );
    }

    let targets = bench["targets"].as_array().expect("targets");
    assert!(targets
        .iter()
        .any(|t| t["what"] == "1 agent against the bare bus" && t["met"].is_boolean()));
    // Nothing at 1 000 or 10 000 agents ran: those targets say so rather than guess.
    for t in targets {
        if t["what"].as_str().expect("what").contains("000 agent") {
            assert!(t["met"].is_null(), "{t}");
        }
    }
    assert!(out.join("scale.png").exists() && out.join("scale.svg").exists());
}

/// A probe's figures pass by the bench's rule: at most 0.1 % of its ticks late, no
/// command missed, no agent dead, and the run finished.
fn passes_by_the_rule(probe: &Value) -> bool {
    let ticks = probe["ticks"].as_u64().expect("ticks");
    let late = probe["late_ticks"].as_u64().expect("late_ticks");
    ticks > 0
        && late * 1000 <= ticks
        && probe["missed_commands"] == 0
        && probe["deaths"] == 0
        && probe["finished"] == true
}

/// `nodswarm bench realtime --quick`: for each layout at 10 Hz, a search from 1 to 8
/// agents of 3 s realtime runs. No capacity is asserted (machines are shared and noisy):
/// only that every row is there, that the size found passed by the rule with the
/// figures of its own run, that a failing probe failed by it, and that the table names
/// its columns.
#[test]
fn the_quick_realtime_bench_finds_a_passing_size_per_layout_and_rate() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("bench");
    let mut cmd = nodswarm();
    cmd.args(["bench", "realtime", "--quick", "--out"])
        .arg(&out);
    let r = finish(
        spawn_logged(cmd, dir.path(), "bench"),
        dir.path(),
        "bench",
        Duration::from_secs(600),
    );
    assert!(r.status.success(), "{}\n{}", r.stdout, r.stderr);
    for column in [
        "layout",
        "Hz",
        "N found",
        "ticks",
        "late ticks",
        "p99 lateness ms",
        "missed commands",
        "deaths",
        "CPU cores w/m/a/l",
    ] {
        assert!(
            r.stdout.contains(column),
            "no column {column}:\n{}",
            r.stdout
        );
    }
    let bench: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("bench.json")).expect("bench.json"))
            .expect("bench.json is JSON");
    assert_eq!(bench["method"]["seconds"], 3.0);
    let rows = bench["rows"].as_array().expect("rows");
    let layouts: Vec<(&str, u64)> = rows
        .iter()
        .map(|r| {
            (
                r["layout"].as_str().expect("layout"),
                r["hz"].as_u64().expect("hz"),
            )
        })
        .collect();
    assert_eq!(
        layouts,
        [("single", 10), ("k100", 10)],
        "a row per layout and rate"
    );
    for row in rows {
        let what = format!("{} at {} Hz", row["layout"], row["hz"]);
        let probes = row["probes"].as_array().expect("probes");
        let smallest = probes
            .iter()
            .map(|p| p["agents"].as_u64().expect("agents"))
            .min()
            .expect("a probe");
        // The search starts at 1 agent, at most 8.
        assert_eq!(smallest, 1, "{what}");
        let found = row["agents"].as_u64().expect("agents");
        assert!((smallest..=8).contains(&found), "{what}: found {found}");
        let probe = &row["found"];
        assert_eq!(probe["agents"].as_u64(), Some(found), "{what}");
        assert!(passes_by_the_rule(probe), "{what}: {probe}");
        assert_eq!(probe["passed"], true, "{what}");
        // 3 s at 10 Hz: 30 realtime ticks, as the world's own report of that run says.
        assert_eq!(probe["ticks"], 30, "{what}");
        let run = out.join("runs").join(format!(
            "{}-10hz-{found}",
            row["layout"].as_str().expect("layout")
        ));
        let report: Value = serde_json::from_str(
            &std::fs::read_to_string(run.join("realtime.json")).expect("realtime.json"),
        )
        .expect("realtime.json is JSON");
        assert_eq!(report["ticks"], probe["ticks"], "{what}");
        assert_eq!(report["late_ticks"], probe["late_ticks"], "{what}");
        let s = summary(&run);
        assert_eq!(s["finished"], true, "{what}");
        assert_eq!(s["missed_commands"], probe["missed_commands"], "{what}");
        // Every probe's verdict is the rule's, and the smallest failing one failed by it.
        for p in probes {
            assert_eq!(p["passed"], passes_by_the_rule(p), "{what}: {p}");
        }
        if let Some(failing) = row["smallest_failing"].as_u64() {
            assert!(failing > found, "{what}");
            let p = probes
                .iter()
                .find(|p| p["agents"] == failing)
                .expect("the failing probe");
            assert!(!passes_by_the_rule(p), "{what}: {p}");
        } else {
            // No failure: the search reached the most agents and passed there.
            assert_eq!(
                (found, row["at_max_agents"].as_bool()),
                (8, Some(true)),
                "{what}"
            );
        }
    }
    assert!(out.join("realtime.png").exists() && out.join("realtime.svg").exists());
}

/// Whether process `pid` still runs (a zombie has ended; only its parent's wait is
/// missing).
fn running(pid: u32) -> bool {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let state = stat
        .rsplit_once(')')
        .and_then(|(_, rest)| rest.split_whitespace().next());
    !matches!(state, None | Some("Z" | "X"))
}

/// `kill -9` of `bench scale` while it times the bare bus: its echo process ends too, as
/// a child of `run` does, since it asked the kernel for SIGKILL when the benchmark ends.
/// It once stayed, waiting for frames from a router that was gone. Bound: 10 s for the
/// kernel's kill to be scheduled on a loaded machine; the rounds asked for would keep the
/// echo busy for hours.
#[test]
fn killing_the_bench_with_sigkill_ends_its_echo_process() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("bench");
    let mut cmd = nodswarm();
    cmd.args(["bench", "scale", "--agents", "1", "--rounds", "100000000"])
        .arg("--out")
        .arg(&out);
    let mut bench = spawn_logged(cmd, dir.path(), "bench");
    let run = format!("bench-bus-{}", bench.id());
    let Some(echo) = find_process(&["bench", "echo", &run], Duration::from_secs(120)) else {
        let _ = bench.kill();
        let _ = bench.wait();
        panic!(
            "no echo process within 120 s:\n{}",
            std::fs::read_to_string(dir.path().join("bench.stderr")).unwrap_or_default()
        );
    };
    let _ = bench.kill();
    let _ = bench.wait();
    let mut left = true;
    let until = std::time::Instant::now() + Duration::from_secs(10);
    while std::time::Instant::now() < until {
        left = running(echo);
        if !left {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    if left {
        let _ = std::process::Command::new("kill")
            .args(["-KILL", &echo.to_string()])
            .status();
    }
    assert!(
        !left,
        "the echo process of a benchmark killed with SIGKILL still runs 10 s later"
    );
}
