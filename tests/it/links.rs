//! Lossy links and baseline policies over the bus: the world drops observations and
//! commands from the run's seed, in lockstep, so the distributed swarm loses exactly the
//! messages the one-process reference loses, and agents of every policy run as their own
//! processes. And an agent that misses observations (a hung agent of a realtime world)
//! keeps its opinion on simulated time.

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
        // Every tick in trajectories.csv, so that every answered one is checked.
        "--trajectory-every",
        "1",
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
    // Each policy ran as its robot's agent, and its rule is what moved it. Per robot, its
    // recorded opinions (the ticks whose observation arrived) with the q and s beside them.
    let rows = csv_rows(&run_dir.join("trajectories.csv"));
    let opinions = |agent: &str| -> Vec<(f64, f64, f64)> {
        rows.iter()
            .filter(|r| r["agent"] == agent && !r["z"].is_empty())
            .map(|r| {
                let f = |k: &str| r[k].parse::<f64>().expect(k);
                (f("z"), f("q"), f("s"))
            })
            .collect()
    };
    // The scenario's q_min (empty-start.toml): below it a robot's own efficiency says leave.
    let q_min = 1.5;
    // Whether a baseline robot was working in the patch it is committed to below q_min at
    // a recorded tick: the only state from which either rule may switch (over ticks whose
    // observation was lost the agent holds its last inputs, so nothing new can fire).
    let pressed = |&(z, q, s): &(f64, f64, f64)| q < q_min && s == z.signum();
    for (agent, policy) in [("1", "threshold"), ("2", "response-threshold")] {
        let o = opinions(agent);
        assert!(o.len() > 400, "{policy}: {} recorded ticks", o.len());
        assert!(
            o.iter().all(|(z, _, _)| z.abs() == 1.0),
            "{policy}: |z| != 1"
        );
        let switches: Vec<usize> = (1..o.len()).filter(|&i| o[i - 1].0 != o[i].0).collect();
        // Every robot starts in the empty patch 2, so its q falls below q_min within
        // seconds: both rules fire in 30 s (the response-threshold's at the rate
        // r T(S) ~ 0.2 /s of a strong stimulus; its draws are the seed's, the same in both
        // runs).
        assert!(!switches.is_empty(), "{policy}: never switched");
        for &i in &switches {
            assert!(pressed(&o[i - 1]), "{policy} switched from {:?}", o[i - 1]);
        }
        if policy == "threshold" {
            // The threshold rule fires at the first such tick, every time.
            for i in 1..o.len() {
                assert_eq!(
                    pressed(&o[i - 1]),
                    o[i - 1].0 != o[i].0,
                    "threshold at recorded tick {i}: {:?} then {:?}",
                    o[i - 1],
                    o[i]
                );
            }
        }
    }
    // NOD's opinion moves continuously, through many values.
    assert!(opinions("0").iter().any(|(z, _, _)| z.abs() != 1.0));
}

/// The pid `run` recorded for `agent` in its agents.csv.
fn agents_pid(run_dir: &Path, agent: &str) -> String {
    csv_rows(&run_dir.join("agents.csv"))
        .into_iter()
        .find(|r| r["agent"] == agent)
        .map(|r| r["pid"].clone())
        .expect("agent row")
}

#[test]
fn a_realtime_agent_that_misses_two_seconds_of_ticks_keeps_its_opinion_on_simulated_time() {
    // Robot 1 cannot move (speed limit 0) and stands between the patches (s = 0, so
    // b = 0), with an attention (u = 0.9) that lets its opinion drift slowly from -1 toward
    // 0 over the whole run: its inputs never change, so its z at tick k is a function of k
    // alone, the same bits whichever ticks its agent saw. Its process is stopped for 2 s
    // of a realtime run (a lease of 10 s: it stays a member), so it skips some 40 ticks and
    // then takes the newest observation; at every tick it answered, its opinion must be
    // the one-process reference's, where it saw every tick.
    let dir = tempfile::tempdir().expect("tempdir");
    let text = std::fs::read_to_string(scenario("empty-start.toml")).expect("scenario")
        + r#"
[[robots.overrides]]
id = 1
x_m = -0.2
y_m = 0.0
speed_max_mps = 0.0
u = 0.9
"#;
    let path = dir.path().join("stuck.toml");
    std::fs::write(&path, text).expect("write");
    let args = [
        "--scenario",
        path.to_str().expect("utf-8"),
        "--agents",
        "3",
        "--duration",
        "12",
        "--seed",
        "3",
        "--trajectory-every",
        "1",
    ];
    let run_dir = dir.path().join("run");
    let mut run_args = args.to_vec();
    run_args.extend(PATIENT);
    run_args.extend(["--realtime", "--chaos", "stop agent 1 at 3s, cont after 2s"]);
    let r = run_swarm(&run_args, &run_dir, LIMIT);
    assert!(r.status.success(), "run failed: {}\n{}", r.stdout, r.stderr);
    assert_eq!(
        summary(&run_dir)["deaths"].as_array().map(Vec::len),
        Some(0)
    );
    let sim_dir = dir.path().join("sim");
    let mut cmd = nodswarm();
    cmd.arg("sim").args(args).arg("--out").arg(&sim_dir);
    let child = spawn_logged(cmd, dir.path(), "sim");
    let s = finish(child, dir.path(), "sim", LIMIT);
    assert!(s.status.success(), "sim failed: {}", s.stderr);

    let opinions = |d: &Path| -> Vec<(u64, String)> {
        csv_rows(&d.join("trajectories.csv"))
            .into_iter()
            .filter(|r| r["agent"] == "1" && !r["z"].is_empty())
            .map(|r| (r["tick"].parse().expect("tick"), r["z"].clone()))
            .collect()
    };
    let reference: std::collections::BTreeMap<u64, String> =
        opinions(&sim_dir).into_iter().collect();
    assert_eq!(reference.len(), 240, "the reference sees every tick");
    let first: f64 = reference[&0].parse().expect("z");
    let last: f64 = reference[&239].parse().expect("z");
    assert!(last - first > 0.2, "z drifted only from {first} to {last}");
    let answered = opinions(&run_dir);
    // The hang took effect: a run of ticks without an answer, inside the span between the
    // stop and the cont the world logged. How many ticks the agent misses in 2 s depends
    // on how fast a loaded machine lets the realtime world tick (40 unloaded, 15 seen
    // under two parallel builds), and the logged span also holds the reports' delivery:
    // at least 8 ticks (0.4 s) is asked, enough for the opinion to be carried over a gap.
    let fault_tick = |prefix: &str| -> u64 {
        let t_s: f64 = csv_rows(&run_dir.join("events.csv"))
            .into_iter()
            .find(|r| r["event"] == "fault" && r["detail"].starts_with(prefix))
            .unwrap_or_else(|| panic!("no fault {prefix:?} in events.csv"))["t_s"]
            .parse()
            .expect("t_s");
        (t_s / 0.05).round() as u64 // the scenario's dt_s
    };
    let (stop, cont) = (fault_tick("stop agent 1"), fault_tick("cont agent 1"));
    let gap = answered
        .windows(2)
        .map(|w| (w[0].0, w[1].0))
        .max_by_key(|(a, b)| b - a)
        .expect("answers");
    assert!(
        gap.1 - gap.0 >= 8 && gap.1 >= stop && gap.0 <= cont,
        "no gap of the hang: the longest is ticks {gap:?}, the stop and cont were logged at \
         ticks {stop} and {cont}"
    );
    assert!(answered.len() > 100, "{} ticks answered", answered.len());
    for (tick, z) in &answered {
        assert_eq!(
            Some(z),
            reference.get(tick),
            "robot 1 at tick {tick}, after its gap over ticks {gap:?}"
        );
    }
}

#[test]
fn random_matched_to_nod_switches_as_often_as_nod_when_half_the_messages_are_lost() {
    // The sweep gives each `random` run the rate its NOD twin switched at (same scenario,
    // seed and links). Both rules must then keep simulated time under loss, or the match
    // breaks: a robot that integrates (or draws) only on the ticks whose observation
    // arrived runs at half the rate, and before the fix `random` made 11 switches here to
    // NOD's 49. Pooled over 10 seeds of the default scenario (some 50 switches each), two
    // Poisson counts of one rate differ by less than 3 standard deviations of their
    // difference, sqrt(n1 + n2).
    let dir = tempfile::tempdir().expect("tempdir");
    let spec = dir.path().join("spec.toml");
    std::fs::write(
        &spec,
        "seeds = 10\n[set]\n\"sweep.link_loss\" = 0.5\n[grid]\n\"model.policy\" = [\"nod\", \"random\"]\n",
    )
    .expect("write");
    let out = dir.path().join("out");
    let mut cmd = nodswarm();
    cmd.arg("sweep")
        .arg(&spec)
        .arg("--out")
        .arg(&out)
        .args(["--jobs", "2"]);
    let child = spawn_logged(cmd, dir.path(), "sweep");
    let s = finish(child, dir.path(), "sweep", LIMIT);
    assert!(s.status.success(), "sweep failed: {}", s.stderr);
    let rows = csv_rows(&out.join("runs.csv"));
    let switches = |policy: &str| -> f64 {
        rows.iter()
            .filter(|r| r["policy"] == policy)
            .map(|r| {
                let f = |k: &str| r[k].parse::<f64>().expect(k);
                f("opinion_switches_per_robot_min") * f("robot_minutes")
            })
            .sum::<f64>()
            .round()
    };
    let (nod, random) = (switches("nod"), switches("random"));
    assert!(nod > 20.0, "NOD switched only {nod} times");
    assert!(
        (random - nod).abs() < 3.0 * (random + nod).sqrt(),
        "random {random} switches against NOD's {nod}"
    );
}
