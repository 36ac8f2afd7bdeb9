//! Lossy links and baseline policies over the bus: the world drops observations and
//! commands from the run's seed, in lockstep, so the distributed swarm loses exactly the
//! messages the one-process reference loses, and agents of every policy run as their own
//! processes.

use std::path::Path;
use std::time::Duration;

use crate::harness::*;

const LIMIT: Duration = Duration::from_secs(240);

/// `empty-start.toml` with lossy links both ways, a delay, and two robots on baseline
/// policies.
fn lossy_scenario(dir: &Path) -> std::path::PathBuf {
    let text = std::fs::read_to_string(scenario("empty-start.toml")).expect("scenario");
    let text = text
        + r#"
[[robots.overrides]]
id = 1
policy = "threshold"

[[robots.overrides]]
id = 2
policy = "response-threshold"

[links]
delay_ticks = 2

[links.observations]
model = "bernoulli"
loss = 0.2

[links.commands]
model = "gilbert-elliott"
p_good_to_bad = 0.05
p_bad_to_good = 0.25
loss_good = 0.0
loss_bad = 0.9
"#;
    let path = dir.join("lossy.toml");
    std::fs::write(&path, text).expect("write");
    path
}

#[test]
fn lossy_links_drop_the_same_messages_in_the_distributed_run_as_in_the_reference() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = lossy_scenario(dir.path());
    let args = [
        "--scenario",
        path.to_str().expect("utf-8"),
        "--agents",
        "6",
        "--duration",
        "30",
        "--seed",
        "5",
    ];
    let run_dir = dir.path().join("run");
    let mut run_args = args.to_vec();
    run_args.extend(PATIENT);
    let r = run_swarm(&run_args, &run_dir, LIMIT);
    assert!(r.status.success(), "run failed: {}\n{}", r.stdout, r.stderr);
    let sim_dir = dir.path().join("sim");
    let mut cmd = nodswarm();
    cmd.arg("sim").args(args).arg("--out").arg(&sim_dir);
    let child = spawn_logged(cmd, dir.path(), "sim");
    let s = finish(child, dir.path(), "sim", LIMIT);
    assert!(s.status.success(), "sim failed: {}", s.stderr);

    let (run, sim) = (summary(&run_dir), summary(&sim_dir));
    assert_eq!(comparable(run.clone()), comparable(sim));
    // 6 robots x 600 ticks, a fifth of the observations lost: 720 expected, with a
    // standard deviation of 24 (binomial); the bursty commands lose 0.9 x 1/6 of the rest.
    let obs_lost = u(&run, "observations_lost_total");
    assert!(
        (620..=820).contains(&obs_lost),
        "{obs_lost} observations lost"
    );
    let cmd_lost = u(&run, "commands_lost_total");
    assert!((200..=1000).contains(&cmd_lost), "{cmd_lost} commands lost");
    // No agent missed a deadline: the world does not wait for one it sent nothing to.
    assert_eq!(u(&run, "missed_commands"), 0);
    let read = |d: &Path, f: &str| std::fs::read_to_string(d.join(f)).expect(f);
    assert!(
        read(&run_dir, "trajectories.csv") == read(&sim_dir, "trajectories.csv"),
        "trajectories differ"
    );
    // Per robot, the same counts, which add up to the totals.
    let agents = csv_rows(&run_dir.join("agents.csv"));
    assert_eq!(
        agents,
        csv_rows(&sim_dir.join("agents.csv"))
            .into_iter()
            .map(|mut r| {
                // The one-process reference has no agent processes.
                r.insert("pid".into(), agents_pid(&run_dir, &r["agent"]));
                r
            })
            .collect::<Vec<_>>()
    );
    let total: u64 = agents
        .iter()
        .map(|a| a["observations_lost"].parse::<u64>().expect("count"))
        .sum();
    assert_eq!(total, obs_lost);
    assert!(agents.iter().all(|a| a["observations_lost"] != "0"));
    // The threshold robot's opinion takes only the values +-|z(0)|, NOD's many.
    let opinions = |agent: &str| -> Vec<f64> {
        csv_rows(&run_dir.join("trajectories.csv"))
            .into_iter()
            .filter(|r| r["agent"] == agent && !r["z"].is_empty())
            .map(|r| r["z"].parse().expect("z"))
            .collect()
    };
    assert!(opinions("1").iter().all(|z: &f64| z.abs() == 1.0));
    assert!(opinions("0").iter().any(|z: &f64| z.abs() != 1.0));
}

/// The pid `run` recorded for `agent` in its agents.csv.
fn agents_pid(run_dir: &Path, agent: &str) -> String {
    csv_rows(&run_dir.join("agents.csv"))
        .into_iter()
        .find(|r| r["agent"] == agent)
        .map(|r| r["pid"].clone())
        .expect("agent row")
}
