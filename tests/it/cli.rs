//! Bad input from the user: a clear one-line error naming what was wrong, exit code 2.

use std::time::Duration;

use crate::harness::*;

fn run_bad(args: &[&str]) -> Finished {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut cmd = nodswarm();
    cmd.args(args);
    let child = spawn_logged(cmd, dir.path(), "bad");
    finish(child, dir.path(), "bad", Duration::from_secs(30))
}

#[test]
fn an_out_of_range_scenario_value_is_refused_with_its_field() {
    let dir = tempfile::tempdir().expect("tempdir");
    let text = std::fs::read_to_string(scenario("empty-start.toml")).expect("scenario");
    let bad = text.replace("sigma = 0.1", "sigma = -0.1");
    assert_ne!(bad, text);
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, bad).expect("write");
    let r = run_bad(&["run", "--scenario", path.to_str().expect("utf-8")]);
    assert_eq!(r.status.code(), Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("model.sigma"), "{}", r.stderr);
    assert_eq!(
        r.stderr.trim().lines().count(),
        1,
        "not one line: {}",
        r.stderr
    );
}

#[test]
fn bad_flags_are_refused_with_exit_code_2() {
    let r = run_bad(&["run", "--agents", "0"]);
    assert_eq!(r.status.code(), Some(2));
    assert!(
        r.stderr.contains("robots.count") && r.stderr.contains("--agents"),
        "{}",
        r.stderr
    );
    let r = run_bad(&["run", "--duration=-5"]);
    assert_eq!(r.status.code(), Some(2));
    assert!(r.stderr.contains("duration"), "{}", r.stderr);
    let r = run_bad(&["agent", "--id", "1", "--run", "a/b"]);
    assert_eq!(r.status.code(), Some(2));
    assert!(r.stderr.contains("--run"), "{}", r.stderr);
    let r = run_bad(&["run", "--scenario", "/nonexistent/x.toml"]);
    assert_eq!(r.status.code(), Some(2));
    assert!(r.stderr.contains("/nonexistent/x.toml"), "{}", r.stderr);
}

#[test]
fn a_chaos_plan_that_does_not_parse_or_fit_the_run_is_refused_before_anything_starts() {
    let r = run_bad(&[
        "run",
        "--chaos",
        "kill world at 8s, restart after 1s; kill agnet 3 at 30s",
    ]);
    assert_eq!(r.status.code(), Some(2), "{}", r.stderr);
    assert!(
        r.stderr.contains("chaos fault 2") && r.stderr.contains("`agnet`"),
        "{}",
        r.stderr
    );
    let r = run_bad(&["run", "--agents", "4", "--chaos", "kill agent 4 at 1s"]);
    assert_eq!(r.status.code(), Some(2));
    assert!(r.stderr.contains("no agent 4"), "{}", r.stderr);
    let r = run_bad(&["run", "--chaos", "kill monitor at 5s"]);
    assert_eq!(r.status.code(), Some(2));
    assert!(r.stderr.contains("restart after"), "{}", r.stderr);
    let r = run_bad(&["world", "--resume", "/nonexistent/state"]);
    assert_eq!(r.status.code(), Some(2));
    assert!(r.stderr.contains("--resume"), "{}", r.stderr);
}

#[test]
fn the_safety_filter_can_be_checked_scene_by_scene() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = dir.path().join("scene.json");
    std::fs::write(
        &scene,
        r#"{"safety_radius_m": 0.15, "barrier_gain": 100, "robots": [
            {"p": [0, 0], "v_cmd": [0.2, 0.0], "speed_max_mps": 0.2},
            {"p": [0.17, 0.0], "v_cmd": [-0.2, 0.0], "speed_max_mps": 0.2},
            {"p": [1, 1], "v_cmd": [0.05, 0.01], "speed_max_mps": 0.2}]}"#,
    )
    .expect("write");
    let mut cmd = nodswarm();
    cmd.args(["analyze", "safety-filter", "--json", "--scene"])
        .arg(&scene);
    let child = spawn_logged(cmd, dir.path(), "filter");
    let r = finish(child, dir.path(), "filter", Duration::from_secs(30));
    assert!(r.status.success(), "{}", r.stderr);
    let v: serde_json::Value = serde_json::from_str(r.stdout.trim()).expect("one JSON object");
    assert_eq!(v["infeasible"], 0);
    let safe = v["v_safe"].as_array().expect("v_safe");
    assert_eq!(safe.len(), 3);
    let x = |i: usize, k: usize| safe[i][k].as_f64().expect("number");
    // The head-on pair: dh/dt = 2 d . (v0 - v1) >= -gamma h^3 with d = p0 - p1.
    let h = 0.17f64.powi(2) - 0.15f64.powi(2);
    let dh = 2.0 * (-0.17) * (x(0, 0) - x(1, 0));
    assert!(dh >= -100.0 * h.powi(3) - 1e-12, "dh/dt = {dh}");
    // The free robot keeps its command.
    assert_eq!((x(2, 0), x(2, 1)), (0.05, 0.01));
    // A scene with a bad value names it.
    std::fs::write(
        &scene,
        r#"{"safety_radius_m": -1, "barrier_gain": 1, "robots": []}"#,
    )
    .expect("write");
    let mut cmd = nodswarm();
    cmd.args(["analyze", "safety-filter", "--scene"])
        .arg(&scene);
    let child = spawn_logged(cmd, dir.path(), "bad-scene");
    let r = finish(child, dir.path(), "bad-scene", Duration::from_secs(30));
    assert_eq!(r.status.code(), Some(2));
    assert!(r.stderr.contains("safety_radius_m"), "{}", r.stderr);
}

#[test]
fn flags_with_bad_values_are_refused_naming_the_flag_the_value_and_what_is_allowed() {
    let dir = tempfile::tempdir().expect("tempdir");
    let spec = dir.path().join("ok.toml");
    std::fs::write(&spec, "seeds = 1\n[set]\nduration_s = 5.0\n").expect("write");
    let spec = spec.to_str().expect("utf-8");
    // A folder that passes --measure's check (it has a summary.json).
    let run_dir = dir.path().join("run");
    std::fs::create_dir_all(&run_dir).expect("mkdir");
    std::fs::write(run_dir.join("summary.json"), "{}").expect("write");
    let run_dir = run_dir.to_str().expect("utf-8");
    for (args, needles) in [
        (vec!["run", "--agents", "many"], vec!["--agents", "'many'"]),
        (
            vec!["run", "--lease-ms", "5"],
            vec!["--lease-ms 5: must be 100 to 600000"],
        ),
        (
            vec!["run", "--deadline-ms", "0"],
            vec!["--deadline-ms 0: must be 1 to 600000"],
        ),
        (
            vec!["run", "--join-timeout-s=-3"],
            vec!["--join-timeout-s -3: must be a number > 0"],
        ),
        (
            vec!["run", "--resume-grace-s", "7200"],
            vec!["--resume-grace-s 7200: must be a number in (0, 3600]"],
        ),
        (
            vec!["run", "--agents-per-process", "0"],
            vec!["--agents-per-process 0: must be 1 or more"],
        ),
        (
            vec!["run", "--transport", "unix", "--secure", "no/such/folder"],
            vec!["--transport unix: not supported with --secure, whose links are TLS over TCP"],
        ),
        (
            vec!["run", "--transport", "udp"],
            vec!["--transport", "'udp'", "tcp, unix"],
        ),
        (
            vec!["chaos", "--seeds", "0"],
            vec!["--seeds 0: must be 1 to 100000"],
        ),
        (
            vec!["chaos", "--ticks", "5"],
            vec!["--ticks 5: must be 100 to 10000000"],
        ),
        (
            vec!["sim", "--trajectory-every", "0"],
            vec!["--trajectory-every", "'0'", "1.."],
        ),
        (
            vec!["sim", "--duration", "soon"],
            vec!["--duration", "'soon'"],
        ),
        (
            vec!["sweep", spec, "--jobs", "0"],
            vec!["--jobs: value 0 must be at least 1"],
        ),
        (
            vec!["sweep", spec, "--shard", "3/3"],
            vec!["--shard: value \"3/3\" is not a part I/N, I from 0 to N-1 of N parts"],
        ),
        (
            vec!["sweep", spec, "--shard", "half"],
            vec!["--shard: value \"half\" is not a part I/N"],
        ),
        (
            vec!["sweep", "--measure", run_dir, "--kill-at=-1"],
            vec!["--kill-at: value -1 must be a time in seconds of the run, >= 0"],
        ),
        (
            vec!["sweep", "--measure", run_dir, "--kill-at", "soon"],
            vec!["--kill-at", "'soon'"],
        ),
        (
            vec!["sweep", spec, "--kill-at", "5"],
            vec!["--kill-at: value 5 is a time for --measure RUN_DIR, which is not given"],
        ),
    ] {
        let r = run_bad(&args);
        assert_eq!(r.status.code(), Some(2), "{args:?}: {}", r.stderr);
        for needle in needles {
            assert!(
                r.stderr.contains(needle),
                "{args:?}: wants {needle:?} in {}",
                r.stderr
            );
        }
    }
}

fn run_in(dir: &std::path::Path, name: &str, args: &[&str]) -> Finished {
    let mut cmd = nodswarm();
    cmd.args(args);
    let child = spawn_logged(cmd, dir, name);
    finish(child, dir, name, Duration::from_secs(300))
}

/// The one rule for results folders, across `sim`, `run` and `sweep`: a folder holding
/// another run's results is refused (exit 2, naming the folder, what it holds and
/// `--replace`) and left as it was; `--replace` removes the old results, pictures
/// included, and nothing else.
#[test]
fn a_folder_holding_another_run_s_results_is_refused_unless_replaced() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let out = d.join("out");
    let o = out.to_str().expect("utf-8");
    let sim = |name: &str, extra: &[&str]| {
        let mut args = vec!["sim", "--duration", "5", "--out", o];
        args.extend_from_slice(extra);
        run_in(d, name, &args)
    };
    let r = sim("first", &["--seed", "1"]);
    assert!(r.status.success(), "{}", r.stderr);
    let before = std::fs::read(out.join("summary.json")).expect("summary.json");
    let refused = |r: &Finished, what: &str| {
        assert_eq!(r.status.code(), Some(2), "{what}: {}", r.stderr);
        assert!(
            r.stderr
                .contains(&format!("--out {o}: holds another run's results ("))
                && r.stderr.contains("summary.json")
                && r.stderr.contains("--replace"),
            "{what}: {}",
            r.stderr
        );
        assert_eq!(
            std::fs::read(out.join("summary.json")).expect("summary.json"),
            before,
            "{what} changed the old results"
        );
    };
    refused(&sim("again", &["--seed", "2"]), "sim");
    let r = run_in(
        d,
        "run",
        &[
            "run",
            "--agents",
            "2",
            "--duration",
            "1",
            "--quiet",
            "--out",
            o,
        ],
    );
    refused(&r, "run");
    assert!(!out.join("logs").exists(), "the refused run started");
    let spec = d.join("spec.toml");
    std::fs::write(
        &spec,
        "seeds = [1]\n[set]\nduration_s = 2.0\n\"robots.count\" = 2\n",
    )
    .expect("write");
    let r = run_in(
        d,
        "sweep",
        &["sweep", spec.to_str().expect("utf-8"), "--out", o],
    );
    refused(&r, "sweep");
    assert!(!out.join("runs.csv").exists());
    // An old picture goes with --replace; a file nodswarm does not write stays.
    std::fs::write(out.join("arena-t999.png"), "old").expect("write");
    std::fs::write(out.join("notes.txt"), "mine").expect("write");
    let r = sim("replaced", &["--seed", "2", "--replace"]);
    assert!(r.status.success(), "{}", r.stderr);
    assert!(
        !out.join("arena-t999.png").exists(),
        "an old picture is left"
    );
    assert_eq!(
        std::fs::read_to_string(out.join("notes.txt")).expect("notes"),
        "mine"
    );
    let scenario = std::fs::read_to_string(out.join("scenario.toml")).expect("scenario");
    assert!(scenario.contains("seed = 2"), "{scenario}");
}

/// A world state folder with an event log but empty checkpoints is an earlier run's: a
/// fresh world and `--resume-if-any` refuse it and leave its log as it was; `--replace`
/// starts afresh in it.
#[test]
fn a_world_state_folder_without_a_checkpoint_is_refused_not_overwritten() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let state = d.join("state");
    std::fs::create_dir_all(&state).expect("mkdir");
    let old_log = b"an earlier run's events".to_vec();
    std::fs::write(state.join("events.log"), &old_log).expect("write");
    std::fs::write(state.join("world-a.snap"), b"").expect("write");
    let s = state.to_str().expect("utf-8");
    let port = free_port().to_string();
    let listen = format!("tcp/127.0.0.1:{port}");
    for (name, extra) in [("fresh", &[][..]), ("if-any", &["--resume-if-any"][..])] {
        let mut args = vec!["world", "--listen", &listen, "--state-dir", s];
        args.extend_from_slice(extra);
        args.extend(["--duration", "1", "--join-timeout-s", "1", "--run", name]);
        let r = run_in(d, name, &args);
        assert_eq!(r.status.code(), Some(2), "{name}: {}", r.stderr);
        assert!(
            r.stderr
                .contains(&format!("--state-dir {s}: holds another run's results"))
                && r.stderr.contains("events.log")
                && r.stderr.contains("--replace"),
            "{name}: {}",
            r.stderr
        );
        assert_eq!(
            std::fs::read(state.join("events.log")).expect("log"),
            old_log,
            "{name}"
        );
    }
    let if_any = std::fs::read_to_string(d.join("if-any.stderr")).expect("stderr");
    assert!(
        if_any.contains("but no checkpoint to resume from"),
        "{if_any}"
    );
    let (world, _) = spawn_world(d, "replaced", |endpoint| {
        let mut c = role(&["world"], "--listen", endpoint, "replaced");
        c.args(["--state-dir", s, "--replace"])
            .args(["--duration", "1", "--join-timeout-s", "1"]);
        c
    });
    let r = finish(world, d, "replaced", Duration::from_secs(120));
    assert!(r.status.success(), "{}", r.stderr);
    let log = std::fs::read(state.join("events.log")).expect("log");
    assert!(log.starts_with(b"NSWLOG01"), "not a new log");
}

/// The three kinds of file no command may read whole: a device that never ends, a FIFO
/// (whose opening waits for a writer) and a regular file past the bound (sparse: long
/// without the disk). Made in `dir`, named `name`; `huge_bytes` is the bound plus one.
fn unreadable_files(dir: &std::path::Path, name: &str, huge_bytes: u64) -> Vec<std::path::PathBuf> {
    std::fs::create_dir_all(dir).expect("mkdir");
    let device = dir.join(format!("device-{name}"));
    std::os::unix::fs::symlink("/dev/zero", &device).expect("symlink");
    let fifo = dir.join(format!("fifo-{name}"));
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .expect("mkfifo runs");
    assert!(made.success());
    let huge = dir.join(format!("huge-{name}"));
    std::fs::File::create(&huge)
        .and_then(|f| f.set_len(huge_bytes))
        .expect("a sparse file");
    vec![device, fifo, huge]
}

#[test]
fn every_command_refuses_a_device_a_fifo_and_a_huge_file_unread() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port().to_string();
    let listen = format!("tcp/127.0.0.1:{port}");
    // Inputs of at most 1 MiB: scenarios, chaos plans, sweep specs, Zenoh configurations.
    for file in unreadable_files(&dir.path().join("small"), "x.toml", (1 << 20) + 1) {
        let f = file.to_str().expect("utf-8");
        let spec = dir.path().join(format!(
            "spec-{}.toml",
            file.file_name().expect("name").to_string_lossy()
        ));
        std::fs::write(&spec, format!("seeds = 1\nscenario = \"{f}\"\n")).expect("write");
        let spec = spec.to_str().expect("utf-8");
        for args in [
            vec!["sim", "--scenario", f],
            vec!["run", "--scenario", f],
            vec!["world", "--scenario", f, "--listen", &listen],
            vec!["run", "--chaos", f],
            vec!["sweep", f, "--plan"],
            vec!["sweep", spec, "--plan"],
            vec!["agent", "--id", "0", "--config", f],
            vec!["experiment", "fig5", "--scenario", f],
        ] {
            let r = run_bad(&args);
            assert_eq!(r.status.code(), Some(2), "{args:?}: {}", r.stderr);
            assert!(r.stderr.contains(f), "{args:?}: {}", r.stderr);
            assert!(
                r.stderr.contains("is not a regular file") || r.stderr.contains("is longer than"),
                "{args:?}: {}",
                r.stderr
            );
        }
    }
    // A run's own files, read back by `view` and `sweep --measure`: at most 1 GiB each.
    let run = dir.path().join("run");
    let mut sim = nodswarm();
    sim.args(["sim", "--duration", "5", "--out"]).arg(&run);
    let done = finish(
        spawn_logged(sim, dir.path(), "sim"),
        dir.path(),
        "sim",
        Duration::from_secs(120),
    );
    assert!(done.status.success(), "{}", done.stderr);
    let table = run.join("trajectories.csv");
    let kept = dir.path().join("trajectories.csv");
    std::fs::rename(&table, &kept).expect("move the table aside");
    for bad in unreadable_files(&dir.path().join("tables"), "t.csv", (1 << 30) + 1) {
        let _ = std::fs::remove_file(&table);
        std::fs::rename(&bad, &table).expect("put the bad table in place");
        let run_s = run.to_str().expect("utf-8");
        for args in [
            vec!["view", run_s, "--http", "127.0.0.1:0"],
            vec!["sweep", "--measure", run_s],
        ] {
            let r = run_bad(&args);
            assert_eq!(r.status.code(), Some(2), "{args:?}: {}", r.stderr);
            assert!(
                r.stderr.contains("trajectories.csv"),
                "{args:?}: {}",
                r.stderr
            );
            assert!(
                r.stderr.contains("not a regular file") || r.stderr.contains("longer than"),
                "{args:?}: {}",
                r.stderr
            );
        }
    }
}

/// `sweep --plan | head -1`: a reader that closes the pipe early ends the plan's printing as
/// it ends any Unix filter, without a panic. 1 000 cases print about 70 KB, more than a
/// pipe holds, so the writer is still writing when the reader has gone.
#[test]
fn a_plan_piped_into_a_reader_that_stops_early_ends_without_a_panic() {
    use std::io::{BufRead, BufReader};
    use std::os::unix::process::ExitStatusExt;
    use std::process::Stdio;

    let dir = tempfile::tempdir().expect("tempdir");
    let cases: String = (0..1000)
        .map(|i| format!("[[case]]\nname = \"case-number-{i}\"\n"))
        .collect();
    let spec = dir.path().join("many.toml");
    std::fs::write(&spec, format!("seeds = 1\n{cases}")).expect("spec");
    let mut child = nodswarm()
        .args(["sweep", spec.to_str().expect("utf-8"), "--plan"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let mut first = String::new();
    BufReader::new(child.stdout.take().expect("stdout"))
        .read_line(&mut first)
        .expect("the plan's first line");
    assert!(first.starts_with("sweep "), "{first}");
    // The reader is dropped here: the pipe is closed with most of the plan unwritten.
    let mut stderr = child.stderr.take().expect("stderr");
    let status = wait_bounded(&mut child, Duration::from_secs(60), "sweep --plan");
    let mut said = String::new();
    std::io::Read::read_to_string(&mut stderr, &mut said).expect("stderr");
    assert!(!said.contains("panicked"), "{said}");
    // SIGPIPE is signal 13 on Linux.
    assert_eq!(status.signal(), Some(13), "{status:?}: {said}");
}
