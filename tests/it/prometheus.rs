//! The monitor's `/metrics` scraped by a real Prometheus server (`prometheus` on the PATH,
//! or `PROMETHEUS`; `.ci/run` installs Debian's), read back through Prometheus's HTTP API
//! and checked against the run's `summary.json`. The run's links lose messages
//! (`[links]`), so that the link model's counters are not zero.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use crate::harness::*;

/// How often Prometheus scrapes, and how long the monitor goes on serving after the end:
/// many scrapes of the final values, on a loaded machine too.
const SCRAPE: &str = "500ms";
const LINGER_S: u64 = 30;

fn prometheus_bin() -> String {
    std::env::var("PROMETHEUS").unwrap_or_else(|_| "prometheus".into())
}

/// Starts Prometheus on a free port, scraping `127.0.0.1:target`; returns it and its port.
fn start_prometheus(dir: &Path, target: u16) -> (std::process::Child, u16) {
    let port = free_port();
    let config = dir.join("prometheus.yml");
    std::fs::write(
        &config,
        format!(
            "global:\n  scrape_interval: {SCRAPE}\n  scrape_timeout: {SCRAPE}\n\
             scrape_configs:\n  - job_name: nodswarm\n    static_configs:\n      \
             - targets: ['127.0.0.1:{target}']\n"
        ),
    )
    .expect("write prometheus.yml");
    let mut cmd = Command::new(prometheus_bin());
    cmd.arg(format!("--config.file={}", config.display()))
        .arg(format!("--web.listen-address=127.0.0.1:{port}"))
        .arg(format!(
            "--storage.tsdb.path={}",
            dir.join("tsdb").display()
        ));
    (spawn_logged(cmd, dir, "prometheus"), port)
}

/// The default scenario with links that lose a fifth of the observations and of the
/// commands.
fn lossy_scenario(dir: &Path) -> std::path::PathBuf {
    let base = repo().join("deploy/scenarios/default.toml");
    let text = std::fs::read_to_string(base).expect("default scenario")
        + r#"
[links.observations]
model = "bernoulli"
loss = 0.2

[links.commands]
model = "bernoulli"
loss = 0.2
"#;
    let path = dir.join("lossy.toml");
    std::fs::write(&path, text).expect("write the scenario");
    path
}

/// The value of an instant query that returns one series, if it does.
fn query(prom: u16, q: &str) -> Option<f64> {
    let (status, body) = http_get(prom, &format!("/api/v1/query?query={}", query_escape(q)))?;
    if status != 200 {
        return None;
    }
    let v: serde_json::Value = serde_json::from_str(&body).ok()?;
    let result = v["data"]["result"].as_array()?;
    if result.len() != 1 {
        return None;
    }
    result[0]["value"][1].as_str()?.parse().ok()
}

#[test]
fn prometheus_scrapes_the_monitor_and_reads_back_what_the_summary_says() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run");
    std::fs::create_dir_all(&out).expect("out");
    let http = free_port();
    let (mut prom, prom_port) = start_prometheus(dir.path(), http);
    let addr = format!("127.0.0.1:{http}");
    let linger = LINGER_S.to_string();
    let lossy = lossy_scenario(dir.path());
    let mut cmd = nodswarm();
    cmd.args(["run", "--agents", "8", "--duration", "20", "--quiet"])
        .arg("--scenario")
        .arg(&lossy)
        .args(["--http", &addr, "--http-linger-s", &linger])
        .args(PATIENT)
        .arg("--out")
        .arg(&out);
    let launcher = spawn_logged(cmd, &out, "launcher");
    // The monitor writes the summary at the end, then goes on serving the final values.
    let summary_written = poll(Duration::from_secs(300), || {
        out.join("summary.json").is_file().then_some(())
    });
    assert!(summary_written.is_some(), "the run never ended");
    let s = summary(&out);
    assert_eq!(s["finished"], true, "{s}");
    // A scrape after the end: the run is finished in Prometheus too.
    let finished = poll(Duration::from_secs(LINGER_S - 5), || {
        query(prom_port, "nodswarm_run_finished == 1")
    });
    assert!(
        finished.is_some(),
        "Prometheus never scraped the finished run (see {})",
        dir.path().join("prometheus.stderr").display()
    );
    let collected = query(prom_port, "sum(nodswarm_trash_collected_total)").expect("collected");
    assert_eq!(collected, u(&s, "trash_collected_total") as f64);
    let remaining = query(prom_port, "sum(nodswarm_trash_remaining)").expect("remaining");
    assert_eq!(remaining, u(&s, "trash_remaining_total") as f64);
    assert_eq!(
        query(prom_port, "nodswarm_tick"),
        Some(u(&s, "ticks") as f64)
    );
    assert_eq!(
        query(prom_port, "nodswarm_agents_alive"),
        Some(u(&s, "agents_alive") as f64)
    );
    assert_eq!(
        query(prom_port, "nodswarm_patch_switches_total"),
        Some(u(&s, "switches_total") as f64)
    );
    // The messages the links dropped, as the summary counts them.
    for key in ["observations_lost_total", "commands_lost_total"] {
        assert!(u(&s, key) > 0, "{key}: the links lost nothing: {s}");
        assert_eq!(
            query(prom_port, &format!("nodswarm_{key}")),
            Some(u(&s, key) as f64),
            "{key}"
        );
    }
    let in_patches = query(prom_port, "sum(nodswarm_agents_in_patch)").expect("in patch");
    assert_eq!(in_patches, u(&s, "agents") as f64, "every robot somewhere");
    let ticks_seen = query(prom_port, "nodswarm_tick_duration_seconds_count").expect("count");
    assert!(
        ticks_seen >= 1.0 && ticks_seen <= u(&s, "ticks") as f64,
        "tick durations for {ticks_seen} ticks of {}",
        u(&s, "ticks")
    );
    let r = finish(
        launcher,
        &out,
        "launcher",
        Duration::from_secs(LINGER_S + 60),
    );
    assert!(r.status.success(), "run failed: {}", r.stderr);
    let _ = prom.kill();
    let _ = prom.wait();
}
