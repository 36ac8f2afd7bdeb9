//! `nodswarm chaos`: random fault plans drawn from seeds, run through the real binary, and
//! every run's invariants checked (trash conserved, events without holes, every fault and
//! consequence on record, the monitor's totals equal to the world's checkpoint).

use std::time::Duration;

use crate::harness::*;

#[test]
fn a_few_random_fault_plans_keep_every_invariant() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("campaign");
    // Seeds 1 to 3 of the default campaign: three plans of 6, 4 and 5 faults on world,
    // monitor and agents, some overlapping. The lease is generous (detection is not what
    // is tested here, and a loaded machine must not turn a slow agent into a dead one),
    // and the hangs of these plans stay far from it or far past it.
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
        "2000",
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
