//! The checks of every command group's flags, through clap as a user gives them.

use clap::Parser as _;

use anyhow::Result;
use nodswarm_lab::input::{read_bounded, UsageError};
use nodswarm_world_core::Scenario;

use crate::chaos::{self};

use nodswarm_lab::input::MAX_INPUT_BYTES;

use super::shared::{run_name, split_ids};
use super::*;
use nodswarm_lab::sweep::check_jobs;

use crate::cli::{Cli, Command, Transport};

fn run_config(flags: &[&str]) -> Result<RunConfig> {
    let argv = ["nodswarm", "run"].iter().chain(flags);
    let Command::Run(args) = Cli::try_parse_from(argv).expect("flags parse").command else {
        panic!("not a run");
    };
    RunConfig::from_args(args)
}

fn usage_message(e: anyhow::Error) -> String {
    assert!(
        e.downcast_ref::<UsageError>().is_some(),
        "not a usage error: {e:#}"
    );
    e.to_string()
}

#[test]
fn a_run_name_is_derived_from_the_scenario_unless_given() {
    let mut s = Scenario::default_scenario();
    s.name = "fig 5/a*".into();
    let name = run_name(None, &s, 42).expect("a valid name");
    assert!(name.as_str().starts_with("fig-5-a--"), "{name}");
    assert!(name.as_str().ends_with("-42"), "{name}");
    assert_eq!(
        run_name(Some("mine".into()), &s, 42)
            .expect("valid")
            .as_str(),
        "mine"
    );
    let e = run_name(Some("a/b".into()), &s, 42).expect_err("a slash accepted");
    assert!(usage_message(e).starts_with("--run: "));
}

#[test]
fn a_bad_value_from_a_flag_names_the_flag_and_the_field() {
    let e = run_config(&["--agents", "0"]).expect_err("no agents accepted");
    let m = usage_message(e);
    assert!(
        m.contains("robots.count") && m.ends_with("(from --agents)"),
        "{m}"
    );
    let e = run_config(&["--lease-ms", "99"]).expect_err("short lease accepted");
    assert_eq!(usage_message(e), "--lease-ms 99: must be 100 to 600000");
    let e = run_config(&["--resume-grace-s", "0"]).expect_err("no grace accepted");
    assert_eq!(
        usage_message(e),
        "--resume-grace-s 0: must be a number in (0, 3600]"
    );
    let e = run_config(&["--deadline-ms", "0"]).expect_err("no deadline accepted");
    assert_eq!(usage_message(e), "--deadline-ms 0: must be 1 to 600000");
}

#[test]
fn a_missing_plan_file_is_named_and_an_endless_scenario_is_refused_unread() {
    let e = run_config(&["--chaos", "/no/such/plan.txt"]).expect_err("a missing file");
    let m = usage_message(e);
    assert!(
        m.starts_with("--chaos /no/such/plan.txt: cannot read /no/such/plan.txt"),
        "{m}"
    );
    // An inline plan is still a plan.
    let cfg = run_config(&["--duration", "30", "--chaos", "kill agent 1 at 5s"]).expect("valid");
    assert_eq!(cfg.faults.len(), 1);
    // A device that never ends is refused unread.
    let e = run_config(&["--scenario", "/dev/zero"]).expect_err("an endless file");
    let m = usage_message(e);
    assert!(m.contains("/dev/zero is not a regular file"), "{m}");
    let dir = tempfile::tempdir().expect("tempdir");
    let big = dir.path().join("big.toml");
    std::fs::write(&big, vec![b'#'; (MAX_INPUT_BYTES + 1) as usize]).expect("write");
    let e = run_config(&["--chaos", big.to_str().expect("utf-8")]).expect_err("a big plan");
    assert!(usage_message(e).contains("longer than"));
}

#[test]
fn sweep_jobs_are_capped_at_a_stated_multiple_of_the_cores() {
    assert_eq!(check_jobs(None, 2).expect("default"), 2);
    assert_eq!(check_jobs(Some(8), 2).expect("4 per core"), 8);
    let e = check_jobs(Some(100_000), 2).expect_err("100000 threads");
    assert_eq!(
        usage_message(e),
        "--jobs: value 100000 must be at most 8, 4 runs at once per core of the 2 this \
         machine has"
    );
    let e = check_jobs(Some(0), 2).expect_err("no thread");
    assert_eq!(usage_message(e), "--jobs: value 0 must be at least 1");
}

#[test]
fn every_file_a_command_reads_is_a_regular_file_read_up_to_its_bound() {
    let dir = tempfile::tempdir().expect("tempdir");
    let fifo = dir.path().join("fifo.toml");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .expect("mkfifo runs");
    assert!(made.success());
    // Sparse: as long as it says, without the disk.
    let huge = dir.path().join("huge.toml");
    std::fs::File::create(&huge)
        .and_then(|f| f.set_len(MAX_INPUT_BYTES + 1))
        .expect("a sparse file");
    let fifo_s = fifo.to_str().expect("utf-8");
    let huge_s = huge.to_str().expect("utf-8");
    for (path, why) in [
        ("/dev/zero", "/dev/zero is not a regular file"),
        (fifo_s, &format!("{fifo_s} is not a regular file") as &str),
        (
            huge_s,
            &format!("{huge_s} is longer than 1048576 bytes") as &str,
        ),
    ] {
        for flags in [["--scenario", path], ["--chaos", path]] {
            let m = usage_message(run_config(&flags).expect_err(path));
            assert!(m.contains(why), "{flags:?}: {m}");
        }
    }
    // Exactly at the bound is still read.
    let full = dir.path().join("full.txt");
    std::fs::write(&full, vec![b'#'; MAX_INPUT_BYTES as usize]).expect("write");
    assert_eq!(
        read_bounded(&full).expect("at the bound").len() as u64,
        MAX_INPUT_BYTES
    );
}

#[test]
fn a_random_plan_is_drawn_for_the_run_s_agents_and_duration() {
    let flags = ["--agents", "4", "--duration", "30", "--chaos", "random:7"];
    let cfg = run_config(&flags).expect("valid");
    let bounds = chaos::random::Bounds {
        agents: 4,
        agents_per_process: 1,
        duration_s: 30.0,
        lease_ms: 3000,
    };
    assert_eq!(cfg.faults, chaos::random::draw(7, bounds));
    assert!(!cfg.faults.is_empty());
    // With several agents per process, the plan is drawn for its processes.
    let shared = [&flags[..], &["--agents-per-process", "3"]].concat();
    let cfg = run_config(&shared).expect("valid");
    let bounds = chaos::random::Bounds {
        agents_per_process: 3,
        ..bounds
    };
    assert_eq!(cfg.faults, chaos::random::draw(7, bounds));
    let e = run_config(&["--chaos", "random:x"]).expect_err("a bad seed accepted");
    assert!(usage_message(e).starts_with("--chaos random:x: "));
}

#[test]
fn the_agents_are_split_into_consecutive_ranges_the_last_one_shorter() {
    assert_eq!(split_ids(6, 4), vec![0..4, 4..6]);
    assert_eq!(split_ids(8, 4), vec![0..4, 4..8]);
    assert_eq!(split_ids(3, 1), vec![0..1, 1..2, 2..3]);
    assert_eq!(split_ids(3, 10), vec![0..3]);
    assert_eq!(split_ids(10_000, 100).len(), 100);
    let near_the_top = split_ids(u32::MAX, u32::MAX / 2);
    assert_eq!(near_the_top.len(), 3);
    assert_eq!(near_the_top.last(), Some(&(u32::MAX - 1..u32::MAX)));
    for (agents, per) in [(1, 1), (7, 3), (100, 7), (5, 5)] {
        let hosts = split_ids(agents, per);
        assert_eq!(hosts.len() as u32, agents.div_ceil(per));
        let ids: Vec<u32> = hosts.iter().cloned().flatten().collect();
        assert_eq!(ids, (0..agents).collect::<Vec<_>>(), "{agents} by {per}");
        assert!(hosts.iter().all(|h| !h.is_empty() && h.len() as u32 <= per));
    }
    let cfg = run_config(&["--agents", "6", "--agents-per-process", "4"]).expect("valid");
    assert_eq!(cfg.agent_hosts(), vec![0..4, 4..6]);
    assert_eq!(run_config(&[]).expect("valid").agents_per_process, 1);
    let e = run_config(&["--agents-per-process", "0"]).expect_err("0 accepted");
    assert_eq!(
        usage_message(e),
        "--agents-per-process 0: must be 1 or more"
    );
    let flags = ["--agents-per-process", "2", "--secure", "no/such/folder"];
    let e = run_config(&flags).expect_err("several agents per secure process accepted");
    assert!(usage_message(e)
        .starts_with("--agents-per-process: above 1 is not supported with --secure"),);
}

#[test]
fn a_unix_socket_is_refused_with_secure_whose_links_are_tls() {
    let flags = ["--transport", "unix", "--secure", "no/such/folder"];
    let e = run_config(&flags).expect_err("--transport unix accepted with --secure");
    assert!(usage_message(e)
        .starts_with("--transport unix: not supported with --secure, whose links are TLS"));
    let cfg = run_config(&["--transport", "unix", "--run", "r1"]).expect("valid");
    // nodswarm-r1-7447.sock in the system's temporary folder.
    assert_eq!(
        cfg.socket_path(7447),
        std::env::temp_dir().join("nodswarm-r1-7447.sock")
    );
    assert_eq!(run_config(&[]).expect("valid").transport, Transport::Tcp);
}

#[test]
fn trajectory_rows_fall_on_ticks_with_telemetry() {
    // The default scenario's agents report every 5th tick.
    assert!(run_config(&["--trajectory-every", "10"]).is_ok());
    let e = run_config(&["--trajectory-every", "3"]).expect_err("3 is not a multiple of 5");
    assert_eq!(
        usage_message(e),
        "--trajectory-every 3: must be a multiple of the scenario's telemetry_every (5), \
         the ticks on which agents report their opinion"
    );
}

fn agent_config(flags: &[&str]) -> Result<AgentConfig> {
    let argv = ["nodswarm", "agent"].iter().chain(flags);
    let Command::Agent(args) = Cli::try_parse_from(argv).expect("flags parse").command else {
        panic!("not an agent");
    };
    AgentConfig::from_args(args)
}

#[test]
fn an_agent_process_hosts_one_robot_or_a_half_open_range_of_them() {
    assert_eq!(agent_config(&["--id", "7"]).expect("valid").ids, 7..8);
    assert_eq!(
        agent_config(&["--ids", "0..1000"]).expect("valid").ids,
        0..1000
    );
    assert_eq!(
        agent_config(&["--ids", " 4 .. 6 "]).expect("valid").ids,
        4..6
    );
    let top = format!("0..{}", u32::MAX);
    assert_eq!(
        agent_config(&["--ids", &top]).expect("valid").ids.len(),
        u32::MAX as usize
    );
    for (ids, why) in [
        ("5..5", "the range is empty"),
        ("6..2", "the range is empty"),
        ("3", "no `..`"),
        ("1..=3", "`..=` is not taken"),
        ("a..3", "start `a`"),
        ("0..4294967296", "end `4294967296`"),
        ("..3", "start ``"),
    ] {
        let e = agent_config(&["--ids", ids]).expect_err(ids);
        let m = usage_message(e);
        assert!(m.starts_with(&format!("--ids {ids}: {why}")), "{m}");
    }
    let e = agent_config(&["--id", &u32::MAX.to_string()]).expect_err("u32::MAX accepted");
    assert!(usage_message(e).starts_with("--id 4294967295: "));
    // --id and --ids exclude each other, and one of them is needed.
    let parse = |flags: &[&str]| Cli::try_parse_from(["nodswarm", "agent"].iter().chain(flags));
    assert!(parse(&["--id", "1", "--ids", "0..2"]).is_err());
    assert!(parse(&[]).is_err());
}

#[test]
fn keep_density_grows_the_layout_with_agents_and_needs_them() {
    let base = Scenario::default_scenario();
    let cfg = run_config(&["--agents", "1200", "--keep-density"]).expect("valid");
    assert_eq!(cfg.scenario, base.at_density(1200).expect("valid"));
    assert_eq!(
        cfg.scenario.arena.half_width_m,
        base.arena.half_width_m * 10.0
    );
    // Without the flag only the count changes; at the scenario's own count, nothing.
    let plain = run_config(&["--agents", "1200"]).expect("valid");
    assert_eq!(plain.scenario.arena, base.arena);
    let same = run_config(&["--agents", "12", "--keep-density"]).expect("valid");
    assert_eq!(same.scenario, base);
    let e = run_config(&["--agents", "20000", "--keep-density"]).expect_err("too many");
    assert!(usage_message(e).ends_with("(from --agents --keep-density)"));
    let argv = ["nodswarm", "run", "--keep-density"];
    assert!(Cli::try_parse_from(argv).is_err(), "--keep-density alone");
}

fn chaos_config(flags: &[&str]) -> Result<ChaosConfig> {
    let argv = ["nodswarm", "chaos"].iter().chain(flags);
    let Command::Chaos(args) = Cli::try_parse_from(argv).expect("flags parse").command else {
        panic!("not chaos");
    };
    ChaosConfig::from_args(args)
}

#[test]
fn a_campaign_s_runs_last_its_ticks_and_bad_flags_are_named() {
    let cfg = chaos_config(&["--ticks", "600", "--agents", "3"]).expect("valid");
    assert_eq!(cfg.scenario.ticks(), 600);
    assert_eq!(cfg.scenario.robots.count, 3);
    assert_eq!((cfg.first, cfg.seeds), (1, 3));
    for (flags, flag) in [
        (&["--seeds", "0"][..], "--seeds 0: "),
        (&["--ticks", "10"][..], "--ticks 10: "),
        (&["--timeout-s", "0"][..], "--timeout-s 0: "),
        (&["--lease-ms", "5"][..], "--lease-ms 5: "),
        (&["--first", &u64::MAX.to_string()][..], "--first "),
    ] {
        let e = chaos_config(flags).expect_err("accepted");
        assert!(usage_message(e).starts_with(flag), "{flags:?}");
    }
    let e = chaos_config(&["--agents", "0"]).expect_err("no agents accepted");
    assert!(usage_message(e).ends_with("(from --agents)"));
    assert_eq!(cfg.agents_per_process, 1);
    let cfg = chaos_config(&["--agents-per-process", "3"]).expect("valid");
    assert_eq!(cfg.agents_per_process, 3);
    let e = chaos_config(&["--agents-per-process", "0"]).expect_err("0 accepted");
    assert_eq!(
        usage_message(e),
        "--agents-per-process 0: must be 1 or more"
    );
}

#[test]
fn a_plan_that_kills_the_world_needs_its_checkpoint_and_nothing_is_written() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run");
    let out_flag = out.to_str().expect("utf-8");
    let plan = "kill world at 1s, restart after 1s";
    let e = run_config(&["--out", out_flag, "--no-checkpoint", "--chaos", plan])
        .expect_err("killing a world without checkpoint accepted");
    assert!(usage_message(e).contains("drop --no-checkpoint"));
    assert!(!out.exists(), "a refused run left its folder behind");
    let cfg = run_config(&["--out", out_flag, "--chaos", plan]).expect("valid");
    assert_eq!(cfg.faults.len(), 1);
    assert_eq!(cfg.world_state(), Some(out.join("world-state")));
    assert_eq!(cfg.agent_state_dir(), None);
}
