//! Several hosts on one machine: `deploy/multihost.sh` puts the world, the monitor and two
//! agent hosts in network namespaces of their own, joined by a bridge, and runs a swarm
//! across the links, in both topologies (agents connected to the world's router, or to a
//! stock Zenoh router on their own host). Needs root, as the script does; CI runs as root.
//!
//! Faults are on the wall clock (`--cut-at`, `--restart-world-at`), so those runs tick in
//! real time (`--realtime`): a lockstep run this small would end before the fault.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use crate::harness::*;

/// A run of a few tens of seconds beside other tests on two cores.
const LIMIT: Duration = Duration::from_secs(420);

/// The agents' lease in the fault runs, and how late beyond it a death may be noticed on a
/// loaded machine (the router checks a lease at a fraction of it, and the world reads the
/// token's end from its inbox).
const LEASE_MS: u64 = 3000;
const SLACK_MS: u64 = 3000;

const AGENTS: u64 = 8;

fn script() -> PathBuf {
    repo().join("deploy/multihost.sh")
}

/// The stock router for topology `routers`: `ZENOHD`, else `zenohd` on the PATH (`.ci/run`
/// installs the published one of the same Zenoh version).
fn zenohd() -> String {
    std::env::var("ZENOHD").unwrap_or_else(|_| "zenohd".into())
}

/// Runs the script with `args` into `out`; its one-line result, checked to be there.
fn multihost(args: &[&str], out: &Path) -> Finished {
    let mut cmd = Command::new("bash");
    cmd.arg(script())
        .args(["--bin", env!("CARGO_BIN_EXE_nodswarm")])
        .args(["--agents", &AGENTS.to_string()])
        .arg("--out")
        .arg(out)
        .args(args);
    let child = spawn_logged(cmd, out, "multihost");
    let r = finish(child, out, "multihost", LIMIT);
    assert!(
        r.status.success(),
        "multihost failed ({}):\n{}\n{}",
        r.status,
        r.stdout,
        r.stderr
    );
    assert!(
        r.stdout.starts_with("multihost "),
        "no one-line result: {}",
        r.stdout
    );
    r
}

/// The wall-clock time (ms) of each step the script's fault schedule took.
fn faults(out: &Path) -> Vec<(u64, String)> {
    std::fs::read_to_string(out.join("faults.log"))
        .expect("faults.log")
        .lines()
        .map(|l| {
            let (ms, what) = l.split_once(' ').expect("`ms what`");
            (ms.parse().expect("ms"), what.to_owned())
        })
        .collect()
}

fn at(steps: &[(u64, String)], what: &str) -> u64 {
    steps
        .iter()
        .find(|(_, w)| w == what)
        .unwrap_or_else(|| panic!("no `{what}` in {steps:?}"))
        .0
}

/// Every robot ran to the end with its agent, and the trash balances.
fn assert_whole(s: &serde_json::Value) {
    assert_eq!(s["finished"], true, "{s}");
    assert_eq!(u(s, "agents"), AGENTS, "{s}");
    assert_eq!(
        u(s, "agents_alive"),
        AGENTS,
        "every agent alive at the end: {s}"
    );
    assert_trash_conserved(s);
    assert!(u(s, "trash_collected_total") > 0, "nothing collected: {s}");
}

/// `seq` runs 0, 1, 2, ... without a hole or a repeat.
fn assert_seqs_whole(events: &[std::collections::BTreeMap<String, String>]) {
    for (i, e) in events.iter().enumerate() {
        assert_eq!(
            e["seq"],
            i.to_string(),
            "events.csv seq out of order at row {i}"
        );
    }
}

fn agent_of(e: &std::collections::BTreeMap<String, String>) -> Option<u64> {
    e["agent"].parse().ok()
}

fn wall(e: &std::collections::BTreeMap<String, String>) -> u64 {
    e["wall_ms"].parse().expect("wall_ms")
}

/// The pid of each robot's agent process, in robot order.
fn agent_pids(s: &serde_json::Value) -> Vec<u64> {
    s["agent_pids"]
        .as_array()
        .expect("agent_pids")
        .iter()
        .map(|p| p.as_u64().expect("a pid per robot"))
        .collect()
}

fn swarm_finishes_across_the_links(topology: &str) {
    let out = tempfile::tempdir().expect("tempdir");
    let mut args = vec!["--topology", topology, "--duration", "20"];
    let z = zenohd();
    if topology == "routers" {
        args.extend(["--zenohd", &z]);
    }
    args.extend(PATIENT);
    multihost(&args, out.path());
    let s = summary(out.path());
    assert_whole(&s);
    assert_eq!(
        s["deaths"].as_array().map(Vec::len),
        Some(0),
        "no death: {s}"
    );
    // One process per agent host: two pids, each shared by half the robots.
    let pids = agent_pids(&s);
    let half = (AGENTS / 2) as usize;
    assert!(pids[..half].iter().all(|p| *p == pids[0]), "{pids:?}");
    assert!(pids[half..].iter().all(|p| *p == pids[half]), "{pids:?}");
    assert_ne!(
        pids[0], pids[half],
        "the two agent hosts share a process: {pids:?}"
    );
}

#[test]
fn a_swarm_over_two_agent_hosts_connected_to_the_worlds_router_finishes() {
    swarm_finishes_across_the_links("direct");
}

#[test]
fn a_swarm_over_two_agent_hosts_each_behind_a_stock_zenoh_router_finishes() {
    swarm_finishes_across_the_links("routers");
}

/// The longest an agent on the uncut host may go unheard while the other host is cut, in
/// real time. What this guards against is a router stalled by the cut: closing a dead link
/// with Zenoh's 10 s `SO_LINGER` blocked one of its two receive threads for 10 s, so two
/// such closes silenced every other session for 10 s (docs/running.md, "Cut links"). Half
/// of that still fails such a stall, and leaves a loaded 2-core machine (agents niced,
/// other tests beside them) room for the second or two it may hold a process back.
const STALL_BOUND_MS: u64 = 5000;

/// Cut the first agent host's link for 8 s: its agents die within their lease of the cut,
/// the second host's neither die nor go unheard for `STALL_BOUND_MS`, and once the link is back
/// the cut host's agents rejoin and run to the end. Returns the run's output folder.
fn a_cut_link_kills_that_hosts_agents_and_they_rejoin(
    topology: &str,
    extra: &[&str],
) -> tempfile::TempDir {
    let out = tempfile::tempdir().expect("tempdir");
    let lease = LEASE_MS.to_string();
    let z = zenohd();
    let mut args = vec![
        "--topology",
        topology,
        "--realtime",
        "--duration",
        "30",
        "--lease-ms",
        &lease,
        "--cut-at",
        "8",
        "--cut-for",
        "8",
    ];
    if topology == "routers" {
        args.extend(["--zenohd", &z]);
    }
    args.extend(extra);
    multihost(&args, out.path());
    let s = summary(out.path());
    assert_whole(&s);
    let steps = faults(out.path());
    let (cut, restore) = (at(&steps, "cut"), at(&steps, "restore"));
    let events = csv_rows(&out.path().join("events.csv"));
    assert_seqs_whole(&events);
    let half = AGENTS / 2;
    for e in events.iter().filter(|e| e["event"] == "died") {
        let id = agent_of(e).expect("a death names its agent");
        assert!(
            id < half,
            "agent {id}, on the host whose link stayed up, died"
        );
        assert!(
            wall(e) >= cut,
            "agent {id} died before the cut ({} < {cut})",
            wall(e)
        );
    }
    for id in 0..half {
        let died = events
            .iter()
            .find(|e| e["event"] == "died" && agent_of(e) == Some(id))
            .unwrap_or_else(|| panic!("agent {id} behind the cut link never died"));
        // Behind a router on its own host the agent's session stays up: its token goes
        // when that router's link to the world expires, which the script gives the
        // agents' lease too.
        assert!(
            wall(died) <= cut + LEASE_MS + SLACK_MS,
            "agent {id} died {} ms after the cut, beyond {LEASE_MS} ms + {SLACK_MS} ms",
            wall(died) - cut
        );
        let back = events
            .iter()
            .find(|e| {
                (e["event"] == "joined" || e["event"] == "rejoined")
                    && agent_of(e) == Some(id)
                    && wall(e) >= restore
            })
            .unwrap_or_else(|| panic!("agent {id} did not rejoin after the link came back"));
        assert!(wall(back) > wall(died));
    }
    let rows = csv_rows(&out.path().join("trajectories.csv"));
    let dt_ms = dt_ms(&rows);
    for id in half..AGENTS {
        let longest = longest_silence(&rows, id);
        assert!(
            longest as f64 * dt_ms <= STALL_BOUND_MS as f64,
            "agent {id}, whose link stayed up, sent nothing for {longest} ticks of {dt_ms} ms \
             while the other host was cut: beyond {STALL_BOUND_MS} ms"
        );
    }
    out
}

/// The tick length of a run, from the first trajectory row after tick 0.
fn dt_ms(rows: &[std::collections::BTreeMap<String, String>]) -> f64 {
    let r = rows
        .iter()
        .find(|r| r["tick"] != "0")
        .expect("trajectories.csv has a row after tick 0");
    let t: f64 = r["t_s"].parse().expect("t_s");
    let tick: f64 = r["tick"].parse().expect("tick");
    t / tick * 1000.0
}

/// The longest stretch, in ticks, in which agent `id` was alive but the world had nothing
/// from it: between two trajectory rows (every few ticks) with its telemetry (sent with
/// each command; `z` empty without it), less the rows' spacing.
fn longest_silence(rows: &[std::collections::BTreeMap<String, String>], id: u64) -> u64 {
    let tick = |r: &std::collections::BTreeMap<String, String>| -> u64 {
        r["tick"].parse().expect("tick")
    };
    let mine: Vec<_> = rows
        .iter()
        .filter(|r| r["agent"] == id.to_string())
        .collect();
    let spacing = mine.get(1).map_or(1, |r| tick(r));
    let heard: Vec<u64> = mine
        .iter()
        .filter(|r| r["alive"] != "true" || !r["z"].is_empty())
        .map(|r| tick(r))
        .collect();
    heard
        .windows(2)
        .map(|w| w[1] - w[0] - spacing)
        .max()
        .unwrap_or(0)
}

/// Agent `id`'s opinion in the last tick before `before` and in the first from `from` on
/// that the world has it for.
fn opinion_around(
    rows: &[std::collections::BTreeMap<String, String>],
    id: u64,
    before: u64,
    from: u64,
) -> (f64, f64) {
    let tick = |r: &std::collections::BTreeMap<String, String>| -> u64 {
        r["tick"].parse().expect("tick")
    };
    let mine: Vec<_> = rows
        .iter()
        .filter(|r| r["agent"] == id.to_string() && !r["z"].is_empty())
        .map(|r| (tick(r), r["z"].parse::<f64>().expect("z")))
        .collect();
    let last = mine.iter().rev().find(|(t, _)| *t < before);
    let next = mine.iter().find(|(t, _)| *t >= from);
    match (last, next) {
        (Some((_, a)), Some((_, b))) => (*a, *b),
        _ => panic!("agent {id} has no opinion before tick {before} or from tick {from}"),
    }
}

#[test]
fn cutting_an_agent_hosts_link_kills_its_agents_within_their_lease_and_they_rejoin() {
    a_cut_link_kills_that_hosts_agents_and_they_rejoin("direct", &[]);
}

#[test]
fn cutting_a_router_hosts_link_kills_its_agents_and_they_rejoin_when_it_returns() {
    a_cut_link_kills_that_hosts_agents_and_they_rejoin("routers", &[]);
}

/// One process (one session) per robot: each cut session is closed at its own lease
/// expiry, and those closes must not stall the world's router for the host still up.
#[test]
fn cutting_a_host_of_one_process_per_agent_stalls_no_other_host() {
    a_cut_link_kills_that_hosts_agents_and_they_rejoin("direct", &["--process-per-agent"]);
}

/// The secure bus (TLS, a user per agent process, access control) across a cut link, with
/// `--agent-state`: the cut agents come back with the opinion they had, not afresh.
#[test]
fn a_secure_swarm_survives_a_cut_link_and_its_agents_resume_their_opinions() {
    let out = a_cut_link_kills_that_hosts_agents_and_they_rejoin(
        "direct",
        &["--secure", "--agent-state"],
    );
    let events = csv_rows(&out.path().join("events.csv"));
    let rows = csv_rows(&out.path().join("trajectories.csv"));
    let tick_of = |what: &str, id: u64| -> u64 {
        events
            .iter()
            .rev()
            .find(|e| e["event"] == what && agent_of(e) == Some(id))
            .map(|e| e["tick"].parse().expect("tick"))
            .unwrap_or_else(|| panic!("agent {id}: no `{what}`"))
    };
    // A fresh start has |z| = z0, every robot's opinion at tick 0.
    let z0 = opinion_around(&rows, 0, u64::MAX, 0).1.abs();
    let mut told_apart = 0;
    for id in 0..AGENTS / 2 {
        let (cut, back) = (tick_of("died", id), tick_of("rejoined", id));
        let (before, after) = opinion_around(&rows, id, cut, back);
        let fresh = z0.copysign(after);
        if (before - fresh).abs() < 0.02 {
            continue; // its opinion was where a fresh one starts: nothing to tell apart
        }
        told_apart += 1;
        assert!(
            (after - before).abs() * 2.0 < (after - fresh).abs(),
            "agent {id} came back with z = {after}: not its z = {before} from before the \
             cut but a fresh start ({fresh})"
        );
    }
    assert!(told_apart > 0, "no cut agent's opinion had left z0 = {z0}");
}

/// Kill the world host's world and start it again with the same command line (it resumes
/// from its state folder): the run resumes and ends with every agent, the trash balances
/// and the event log has no hole. Returns the run's summary.
fn a_restarted_world_resumes_the_swarm(extra: &[&str]) -> serde_json::Value {
    let out = tempfile::tempdir().expect("tempdir");
    let mut args = vec![
        "--realtime",
        "--duration",
        "30",
        "--restart-world-at",
        "8",
        // Generous: the agents' sessions drop with the world; what is tested is the resume.
        "--lease-ms",
        "10000",
    ];
    args.extend(extra);
    multihost(&args, out.path());
    let s = summary(out.path());
    assert_whole(&s);
    let events = csv_rows(&out.path().join("events.csv"));
    assert_seqs_whole(&events);
    let kill = at(&faults(out.path()), "kill-world");
    let resumed: Vec<_> = events.iter().filter(|e| e["event"] == "resumed").collect();
    assert_eq!(resumed.len(), 1, "one resume in the log");
    assert!(wall(resumed[0]) > kill, "the resume follows the kill");
    s
}

#[test]
fn the_world_host_restarted_mid_run_resumes_the_swarm() {
    a_restarted_world_resumes_the_swarm(&[]);
}

#[test]
fn a_world_restarted_behind_stock_routers_resumes_the_swarm() {
    let z = zenohd();
    a_restarted_world_resumes_the_swarm(&["--topology", "routers", "--zenohd", &z]);
}

/// The secure bus across the links: TLS, one user per agent process (so one process per
/// robot), access control; the world restarted mid-run takes every agent back.
#[test]
fn a_secure_swarm_across_the_links_resumes_after_a_world_restart() {
    let s = a_restarted_world_resumes_the_swarm(&["--secure"]);
    let mut pids = agent_pids(&s);
    pids.sort_unstable();
    pids.dedup();
    assert_eq!(pids.len() as u64, AGENTS, "one process per robot: {s}");
}

#[test]
fn the_script_names_a_bad_argument() {
    let refused = |args: &[&str]| -> String {
        let out = Command::new("bash")
            .arg(script())
            .args(args)
            .output()
            .expect("bash runs");
        assert_eq!(out.status.code(), Some(2), "{args:?} accepted");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let err = refused(&["--agents", "3"]);
    assert!(err.contains("--agents: an even number"), "{err}");
    let err = refused(&["--topology", "mesh"]);
    assert!(err.contains("--topology"), "{err}");
}
