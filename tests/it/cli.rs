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
