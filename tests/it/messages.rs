//! What the binary says: refusals that name the user's field, file and line (and no
//! place in a dependency's source), numbers written readably, addresses it picked, and
//! the files it writes for the times it was given.

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::harness::*;

fn run_in(dir: &Path, args: &[&str], name: &str) -> Finished {
    let mut cmd = nodswarm();
    cmd.current_dir(dir).args(args);
    finish(
        spawn_logged(cmd, dir, name),
        dir,
        name,
        Duration::from_secs(300),
    )
}

fn default_scenario() -> String {
    std::fs::read_to_string(repo().join("deploy/scenarios/default.toml"))
        .expect("the default scenario")
}

/// The default scenario with `from` replaced by `to` (which must be in it), saved as
/// `name` in `dir`.
fn edited(dir: &Path, name: &str, from: &str, to: &str) -> PathBuf {
    let text = default_scenario();
    assert!(text.contains(from), "the default scenario has no {from:?}");
    let path = dir.join(name);
    std::fs::write(&path, text.replacen(from, to, 1)).expect("write");
    path
}

/// The 1-based line of `needle` in `path`.
fn line_of(path: &Path, needle: &str) -> usize {
    let text = std::fs::read_to_string(path).expect("read");
    text.lines()
        .position(|l| l.contains(needle))
        .expect("present")
        + 1
}

#[test]
fn a_scenario_value_serde_refuses_is_named_by_its_field_file_and_line() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    for (from, to, field, at) in [
        // An unknown choice, an unknown field, a negative count, a missing field (at the
        // section that misses it).
        (
            "[model]\n",
            "[model]\npolicy = \"greedy\"\n",
            "model.policy",
            "greedy",
        ),
        (
            "[model]\n",
            "[model]\nsigmaa = 0.1\n",
            "model.sigmaa",
            "sigmaa",
        ),
        ("count = 12", "count = -3", "robots.count", "-3"),
        (
            "[robots]\n",
            "[links.observations]\nloss = 0.1\n\n[robots]\n",
            "links.observations.model",
            "[links.observations]",
        ),
    ] {
        let path = edited(d, "bad.toml", from, to);
        let line = line_of(&path, at);
        let r = run_in(d, &["sim", "--scenario", "bad.toml", "--out", "out"], "bad");
        assert_eq!(r.status.code(), Some(2), "{}", r.stderr);
        let message = r.stderr.trim();
        assert!(
            message.starts_with(&format!("nodswarm: scenario: {field}: ")),
            "{field}: {message}"
        );
        assert!(
            message.contains(&format!("bad.toml, line {line}")),
            "{field}: not its line {line}: {message}"
        );
        assert!(!message.contains("TOML parse error"), "{message}");
        assert_eq!(message.lines().count(), 1, "{message}");
    }
    // Text that is not TOML at all names the file and the line too.
    let path = edited(d, "broken.toml", "[model]\n", "[model\n");
    let r = run_in(d, &["sim", "--scenario", "broken.toml"], "broken");
    assert_eq!(r.status.code(), Some(2), "{}", r.stderr);
    let line = line_of(&path, "[model");
    assert!(
        r.stderr.contains("broken.toml is not valid TOML")
            && r.stderr.contains(&format!("line {line}")),
        "{}",
        r.stderr
    );
}

#[test]
fn times_after_the_end_of_the_run_are_refused_naming_the_field_unless_a_flag_shortens_the_run() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    for (from, to, field) in [
        (
            "duration_s = 120.0",
            "duration_s = 50.0",
            "trash.events[0].t_s",
        ),
        (
            "[robots]\n",
            "[report]\nsnapshot_times_s = [0.0, 130.0]\n\n[robots]\n",
            "report.snapshot_times_s[1]",
        ),
    ] {
        edited(d, "late.toml", from, to);
        let r = run_in(
            d,
            &["sim", "--scenario", "late.toml", "--out", "out"],
            "late",
        );
        assert_eq!(r.status.code(), Some(2), "{field}: {}", r.stderr);
        assert!(
            r.stderr
                .contains(&format!("scenario: {field}: must be within the run")),
            "{field}: {}",
            r.stderr
        );
    }
    // `--duration` shortens a run on purpose: the default's trash event at 60 s is then
    // outside it, and the run goes on without it.
    let r = run_in(d, &["sim", "--duration", "3", "--out", "short"], "short");
    assert!(r.status.success(), "{}", r.stderr);
}

#[test]
fn snapshot_times_that_round_to_the_same_second_get_files_of_their_own() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    edited(
        d,
        "snaps.toml",
        "[robots]\n",
        "[report]\nsnapshot_times_s = [2.2, 2.7, 3.0]\n\n[robots]\n",
    );
    let r = run_in(
        d,
        &[
            "sim",
            "--scenario",
            "snaps.toml",
            "--duration",
            "4",
            "--agents",
            "3",
            "--out",
            "out",
        ],
        "sim",
    );
    assert!(r.status.success(), "{}", r.stderr);
    let out = d.join("out");
    let mut arenas: Vec<String> = std::fs::read_dir(&out)
        .expect("out")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("arena-t") && n.ends_with(".png"))
        .collect();
    arenas.sort();
    assert_eq!(arenas.len(), 3, "one image per snapshot time: {arenas:?}");
    let report = std::fs::read_to_string(out.join("report.md")).expect("report.md");
    for a in &arenas {
        assert_eq!(
            report.matches(&format!("({a})")).count(),
            1,
            "{a} shown once:\n{report}"
        );
    }
}

#[test]
fn range_messages_quote_the_real_limit_and_write_huge_numbers_briefly() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    edited(d, "dt.toml", "dt_s = 0.05", "dt_s = 2.0");
    let r = run_in(d, &["sim", "--scenario", "dt.toml"], "dt");
    assert_eq!(r.status.code(), Some(2), "{}", r.stderr);
    assert!(
        r.stderr
            .contains("dt_s: must be a finite number in (0, 1] (got 2)"),
        "{}",
        r.stderr
    );
    let r = run_in(d, &["sim", "--duration", "1e308"], "huge");
    assert_eq!(r.status.code(), Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("1e308"), "{}", r.stderr);
    assert!(
        !r.stderr.contains("0000000000000000"),
        "a number written out in full: {}",
        r.stderr
    );
}

#[test]
fn zenoh_refusals_name_no_place_in_a_dependencys_source() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    std::fs::write(
        d.join("zenoh.json5"),
        "{ mode: \"router\", nonsense: [1, 2 }",
    )
    .expect("write");
    for (args, names) in [
        (
            &["world", "--listen", "garbage", "--run", "m"][..],
            "garbage",
        ),
        (
            &["world", "--config", "zenoh.json5", "--run", "m"][..],
            "zenoh.json5",
        ),
    ] {
        let r = run_in(d, args, "zenoh");
        assert!(!r.status.success(), "{args:?} accepted");
        assert!(r.stderr.contains(names), "{args:?}: {}", r.stderr);
        assert!(
            !r.stderr.contains(".rs:") && !r.stderr.contains(".cargo"),
            "{args:?}: a source path: {}",
            r.stderr
        );
    }
}

/// A finished run's folder, from `sim`.
fn finished_run(d: &Path) -> PathBuf {
    let out = d.join("run");
    let r = run_in(
        d,
        &["sim", "--duration", "3", "--agents", "3", "--out", "run"],
        "sim",
    );
    assert!(r.status.success(), "{}", r.stderr);
    out
}

#[test]
fn a_broken_table_is_named_with_its_line_and_what_is_wrong_once() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let run = finished_run(d);
    let path = run.join("trajectories.csv");
    let text = std::fs::read_to_string(&path).expect("trajectories.csv");
    let mut lines: Vec<&str> = text.lines().collect();
    lines[3] = "1,2,3";
    std::fs::write(&path, lines.join("\n") + "\n").expect("write");
    let r = run_in(d, &["sweep", "--measure", "run"], "measure");
    assert_eq!(r.status.code().map(|c| c != 0), Some(true), "{}", r.stderr);
    let reason = "3 fields, expected";
    assert!(
        r.stderr.contains("trajectories.csv line 4: 3 fields"),
        "{}",
        r.stderr
    );
    assert_eq!(
        r.stderr.matches(reason).count(),
        1,
        "said twice: {}",
        r.stderr
    );
    // A file that is not text: the line of the first byte that is not UTF-8.
    let mut broken = text.as_bytes()[..text.find('\n').expect("header") + 1].to_vec();
    broken.extend_from_slice(b"0,0,0\n\xff\xfe\n");
    std::fs::write(&path, broken).expect("write");
    let mut view = nodswarm();
    view.current_dir(d)
        .args(["view", "run", "--http", "127.0.0.1:0"]);
    let r = finish(
        spawn_logged(view, d, "view"),
        d,
        "view",
        Duration::from_secs(60),
    );
    assert_eq!(r.status.code(), Some(2), "{}", r.stderr);
    assert!(
        r.stderr.contains("trajectories.csv line 3: not UTF-8 text"),
        "{}",
        r.stderr
    );
}

/// The `http://HOST:PORT/...` addresses in `text`.
fn urls(text: &str) -> Vec<(u16, String)> {
    text.split_whitespace()
        .filter_map(|w| w.split_once("http://"))
        .filter_map(|(_, rest)| {
            let rest = rest.trim_end_matches(|c: char| !c.is_alphanumeric() && c != '/');
            let (host, path) = rest.split_once('/').unwrap_or((rest, ""));
            let port = host.rsplit_once(':')?.1.parse().ok()?;
            Some((port, format!("/{path}")))
        })
        .collect()
}

#[test]
fn the_replay_serves_every_address_it_names_on_the_port_it_picked() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    finished_run(d);
    let mut view = nodswarm();
    view.current_dir(d)
        .args(["view", "run", "--http", "127.0.0.1:0"]);
    let mut child = spawn_logged(view, d, "view");
    let said = poll(Duration::from_secs(60), || {
        let out = std::fs::read_to_string(d.join("view.stdout")).unwrap_or_default();
        let err = std::fs::read_to_string(d.join("view.stderr")).unwrap_or_default();
        out.contains("replaying").then(|| format!("{out}{err}"))
    });
    let mut named = said.as_deref().map(urls).unwrap_or_default();
    // Anything it says it serves, as a path, it serves too.
    if let (Some(said), Some(&(port, _))) = (&said, named.first()) {
        if said.contains("/metrics") {
            named.push((port, "/metrics".into()));
        }
    }
    // Every address it names answers.
    let answers: Vec<(String, Option<u16>)> = named
        .iter()
        .map(|(port, path)| (path.clone(), http_get(*port, path).map(|(s, _)| s)))
        .collect();
    let _ = child.kill();
    let _ = child.wait();
    let said = said.expect("the view says where it serves");
    assert!(!named.is_empty(), "{said}");
    assert!(
        named.iter().all(|(port, _)| *port != 0),
        "port 0 shown: {said}"
    );
    for (path, status) in answers {
        assert_eq!(status, Some(200), "{path}, named in: {said}");
    }
}

#[test]
fn run_with_http_port_0_serves_on_a_free_port_it_prints_and_no_metric_is_minus_zero() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let mut cmd = nodswarm();
    cmd.current_dir(d).args([
        "run",
        "--agents",
        "2",
        "--duration",
        "2",
        "--quiet",
        "--http",
        "127.0.0.1:0",
        "--http-linger-s",
        "600",
        "--out",
        "out",
    ]);
    let mut child = spawn_logged(cmd, d, "launcher");
    let named = poll(Duration::from_secs(120), || {
        let err = std::fs::read_to_string(d.join("launcher.stderr")).unwrap_or_default();
        let found = urls(&err);
        (!found.is_empty()).then_some((found, err))
    });
    let Some((named, said)) = named else {
        let _ = child.kill();
        let _ = child.wait();
        panic!(
            "no address printed: {}",
            std::fs::read_to_string(d.join("launcher.stderr")).unwrap_or_default()
        );
    };
    let port = named[0].0;
    assert_ne!(port, 0, "{said}");
    // The run's end: the final metrics, lingering.
    let finished = poll(Duration::from_secs(240), || {
        let (status, body) = http_get(port, "/metrics")?;
        (status == 200 && body.contains("nodswarm_run_finished 1")).then_some(body)
    });
    let _ = child.kill();
    let _ = child.wait();
    let metrics = finished.expect("the final metrics on the port printed");
    let negative: Vec<&str> = metrics
        .lines()
        .filter(|l| !l.starts_with('#') && l.rsplit(' ').next().is_some_and(|v| v.starts_with('-')))
        .collect();
    assert!(negative.is_empty(), "negative samples: {negative:?}");
    assert!(
        metrics.contains("nodswarm_monitor_gap_seconds_total 0.0"),
        "{metrics}"
    );
}

#[test]
fn a_secure_runs_world_log_has_no_failed_handshake() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let r = run_in(
        d,
        &["secure", "init", "--agents", "2", "--out", "secure"],
        "init",
    );
    assert!(r.status.success(), "{}", r.stderr);
    let r = run_in(
        d,
        &[
            "run",
            "--agents",
            "2",
            "--duration",
            "2",
            "--quiet",
            "--lease-ms",
            "10000",
            "--secure",
            "secure",
            "--out",
            "out",
        ],
        "launcher",
    );
    assert!(r.status.success(), "{}", r.stderr);
    let log = std::fs::read_to_string(d.join("out/logs/world.log")).expect("world.log");
    assert!(log.contains("run started"), "{log}");
    let warnings: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("WARN") || l.contains("ERROR") || l.contains("handshake"))
        .collect();
    assert!(warnings.is_empty(), "{warnings:#?}");
}
