//! The web view in a real browser: headless Chromium driven through WebDriver
//! (`chromedriver` on the PATH, or `CHROMEDRIVER`; `chromium` at `CHROMIUM` or
//! /usr/bin/chromium; `.ci/run` installs Debian's). The page's own state is read from
//! `window.nodswarm` (the frame it drew) and from its table, and checked against the run's
//! files. Screenshots go to `target/artefacts/`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::{json, Value};

use crate::harness::*;

const WAIT: Duration = Duration::from_secs(60);

/// How far the frame on screen may trail the monitor's newest, in ticks of the real-time
/// run (20 ticks/s): two frame intervals (2 x 100 ms) and 800 ms for a browser and a
/// WebDriver round trip on a loaded machine. A page that stops drawing, or queues frames
/// behind, falls further back than this within the seconds the test watches.
const MAX_LAG_TICKS: i64 = 20;

fn artefacts() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/artefacts");
    std::fs::create_dir_all(&dir).expect("artefacts folder");
    dir
}

/// A child serving on `port` (chromedriver, `nodswarm view`), stopped when dropped.
struct Driver {
    child: Child,
    port: u16,
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn driver(dir: &Path) -> Driver {
    let port = free_port();
    let bin = std::env::var("CHROMEDRIVER").unwrap_or_else(|_| "chromedriver".into());
    let mut cmd = Command::new(bin);
    cmd.arg(format!("--port={port}"));
    let child = spawn_logged(cmd, dir, "chromedriver");
    let up = poll(WAIT, || http_get(port, "/status").map(|_| ()));
    assert!(up.is_some(), "chromedriver did not come up");
    Driver { child, port }
}

async fn browser(d: &Driver) -> Client {
    let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    let mut caps = serde_json::Map::new();
    caps.insert(
        "goog:chromeOptions".into(),
        json!({
            "binary": chromium,
            "args": ["--headless=new", "--no-sandbox", "--disable-gpu",
                     "--disable-dev-shm-usage", "--window-size=1400,1000"],
        }),
    );
    ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
        .capabilities(caps)
        .connect(&format!("http://127.0.0.1:{}", d.port))
        .await
        .expect("a WebDriver session")
}

/// `expr` evaluated in the page, as JSON.
async fn js(c: &Client, expr: &str) -> Value {
    c.execute(&format!("return {expr};"), vec![])
        .await
        .unwrap_or_else(|e| panic!("{expr}: {e}"))
}

/// Waits until `expr` is truthy in the page.
async fn until(c: &Client, expr: &str, limit: Duration) -> Value {
    let end = Instant::now() + limit;
    loop {
        let v = js(c, expr).await;
        if !(v.is_null() || v == json!(false)) {
            return v;
        }
        assert!(Instant::now() < end, "the page never had {expr}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

async fn screenshot(c: &Client, name: &str) {
    let png = c.screenshot().await.expect("screenshot");
    std::fs::write(artefacts().join(name), png).expect("save screenshot");
}

/// The trajectory rows of a run, by tick, each tick's robots by id.
fn trajectories(out: &Path) -> BTreeMap<u64, Vec<BTreeMap<String, String>>> {
    let mut by_tick: BTreeMap<u64, Vec<_>> = BTreeMap::new();
    for r in csv_rows(&out.join("trajectories.csv")) {
        by_tick
            .entry(r["tick"].parse().expect("tick"))
            .or_default()
            .push(r);
    }
    for rows in by_tick.values_mut() {
        rows.sort_by_key(|r| r["agent"].parse::<u32>().expect("agent"));
    }
    by_tick
}

/// The page's robots are the robots of its tick in `trajectories.csv`.
fn assert_frame_is_the_worlds(frame: &Value, rows: &BTreeMap<u64, Vec<BTreeMap<String, String>>>) {
    let tick = frame["tick"].as_u64().expect("tick");
    let world = rows
        .get(&tick)
        .unwrap_or_else(|| panic!("trajectories.csv has no tick {tick}"));
    let robots = frame["robots"].as_array().expect("robots");
    assert_eq!(robots.len(), world.len(), "robot count at tick {tick}");
    for (r, w) in robots.iter().zip(world) {
        let id = r["id"].as_u64().expect("id");
        assert_eq!(id.to_string(), w["agent"]);
        for axis in ["x", "y"] {
            let page = r[axis].as_f64().expect("coordinate");
            let file: f64 = w[axis].parse().expect("coordinate");
            // The same f64 both ways, up to the JSON parser's last bit.
            assert!(
                (page - file).abs() < 1e-12,
                "robot {id} {axis} at tick {tick}: {page} vs {file}"
            );
        }
        assert_eq!(
            r["alive"].as_bool().map(|a| a.to_string()),
            Some(w["alive"].clone())
        );
    }
}

#[test]
fn the_live_view_shows_the_swarm_as_it_runs_and_a_killed_agent_dead() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run");
    let http = free_port();
    let addr = format!("127.0.0.1:{http}");
    const VICTIM: u64 = 3;
    let mut cmd = nodswarm();
    cmd.args([
        "run",
        "--agents",
        "12",
        "--duration",
        "30",
        "--realtime",
        "--quiet",
    ])
    .args(["--http", &addr, "--http-linger-s", "5"])
    .args(["--chaos", "kill agent 3 at 12s"])
    .arg("--out")
    .arg(&out);
    std::fs::create_dir_all(&out).expect("out");
    let launcher = spawn_logged(cmd, &out, "launcher");
    let d = driver(dir.path());
    let rt = tokio::runtime::Runtime::new().expect("runtime");
    let (seen, lag) = rt.block_on(async {
        let c = browser(&d).await;
        let served = poll(WAIT, || {
            http_get(http, "/api/frame").filter(|(s, _)| *s == 200)
        });
        assert!(served.is_some(), "the monitor never served a frame");
        c.goto(&format!("http://{addr}/"))
            .await
            .expect("open the page");
        until(
            &c,
            "window.nodswarm.mode === 'live' && window.nodswarm.frame",
            WAIT,
        )
        .await;
        // A frame on screen of a tick `trajectories.csv` has (every 5th), taken in one
        // read; then the newest the monitor has (`MAX_LAG_TICKS`).
        let frame = until(
            &c,
            "(f => f && f.tick > 40 && f.tick % 5 === 0 ? f : null)(window.nodswarm.frame)",
            WAIT,
        )
        .await;
        let (_, newest) = http_get(http, "/api/frame").expect("newest frame");
        let newest: Value = serde_json::from_str(&newest).expect("frame JSON");
        let lag = newest["tick"].as_u64().expect("tick") as i64
            - frame["tick"].as_u64().expect("tick") as i64;
        // The allocation plot grows as the run goes on.
        let before = js(&c, "window.nodswarm.history.length")
            .await
            .as_u64()
            .expect("len");
        tokio::time::sleep(Duration::from_secs(2)).await;
        let after = js(&c, "window.nodswarm.history.length")
            .await
            .as_u64()
            .expect("len");
        assert!(
            after > before,
            "the allocation plot did not grow: {before} then {after}"
        );
        screenshot(&c, "live.png").await;
        // The kill at 12 s: the robot drawn dead, its table row says so, the list has it.
        until(
            &c,
            &format!("window.nodswarm.frame.robots[{VICTIM}].alive === false"),
            WAIT,
        )
        .await;
        let row = c
            .wait()
            .at_most(Duration::from_secs(10))
            .for_element(Locator::Css(&format!(
                "tr.dead[data-id=\"{VICTIM}\"] td.alive"
            )))
            .await
            .expect("the dead agent's row");
        assert_eq!(row.text().await.expect("text"), "dead");
        let notices = c
            .find(Locator::Id("notices"))
            .await
            .expect("notices")
            .text()
            .await
            .expect("text");
        assert!(
            notices.contains(&format!("died agent {VICTIM}")),
            "{notices}"
        );
        assert!(notices.contains("fault"), "{notices}");
        screenshot(&c, "live-killed.png").await;
        let _ = c.close().await;
        (frame, lag)
    });
    let r = finish(launcher, &out, "launcher", Duration::from_secs(300));
    assert!(r.status.success(), "run failed: {}", r.stderr);
    assert!(
        (0..=MAX_LAG_TICKS).contains(&lag),
        "the page was {lag} ticks behind the monitor's newest frame (at most {MAX_LAG_TICKS})"
    );
    assert_frame_is_the_worlds(&seen, &trajectories(&out));
    let s = summary(&out);
    assert_eq!(u(&s, "agents_alive"), 11, "{s}");
}

#[test]
fn the_replay_page_plays_a_finished_run_from_its_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run");
    let r = run_swarm(
        &["--agents", "10", "--duration", "20"],
        &out,
        Duration::from_secs(300),
    );
    assert!(r.status.success(), "run failed: {}", r.stderr);
    let rows = trajectories(&out);
    let http = free_port();
    let addr = format!("127.0.0.1:{http}");
    let mut cmd = nodswarm();
    cmd.arg("view").arg(&out).args(["--http", &addr]);
    // Stopped when the test ends, also when it fails.
    let _view = Driver {
        child: spawn_logged(cmd, dir.path(), "view"),
        port: http,
    };
    let d = driver(dir.path());
    let up = poll(WAIT, || {
        http_get(http, "/api/info").filter(|(s, _)| *s == 200)
    });
    assert!(up.is_some(), "nodswarm view did not serve");
    let rt = tokio::runtime::Runtime::new().expect("runtime");
    rt.block_on(async {
        let c = browser(&d).await;
        c.goto(&format!("http://{addr}/"))
            .await
            .expect("open the page");
        until(
            &c,
            "window.nodswarm.mode === 'replay' && window.nodswarm.frame",
            WAIT,
        )
        .await;
        let frames = js(&c, "window.nodswarm.times.length")
            .await
            .as_u64()
            .expect("frames");
        assert_eq!(frames as usize, rows.len(), "a frame per trajectory tick");
        let max = c
            .find(Locator::Id("slider"))
            .await
            .expect("slider")
            .attr("max")
            .await
            .expect("attr");
        assert_eq!(max, Some((frames - 1).to_string()));
        // Any frame shows its tick's robots and the trash on the ground then.
        let trash = csv_rows(&out.join("trash.csv"));
        for i in [0, frames / 2, frames - 1] {
            js(&c, &format!("window.nodswarm.load({i}).then(() => true)")).await;
            until(&c, &format!("window.nodswarm.index === {i}"), WAIT).await;
            let frame = js(&c, "window.nodswarm.frame").await;
            assert_frame_is_the_worlds(&frame, &rows);
            let t = frame["t_s"].as_f64().expect("t_s");
            let on_ground = trash
                .iter()
                .filter(|p| p["placed_t_s"].parse::<f64>().expect("placed") <= t)
                .filter(|p| {
                    p["picked_t_s"].is_empty()
                        || p["picked_t_s"].parse::<f64>().expect("picked") > t
                })
                .count();
            assert_eq!(
                frame["trash"].as_array().map(Vec::len),
                Some(on_ground),
                "trash at {t} s"
            );
        }
        // Play from the start: the frames advance by themselves; pause stops them.
        js(&c, "window.nodswarm.load(0).then(() => true)").await;
        c.find(Locator::Id("play"))
            .await
            .expect("play")
            .click()
            .await
            .expect("click");
        until(&c, "window.nodswarm.index >= 5", WAIT).await;
        c.find(Locator::Id("play"))
            .await
            .expect("pause")
            .click()
            .await
            .expect("click");
        tokio::time::sleep(Duration::from_millis(500)).await;
        let paused = js(&c, "window.nodswarm.index").await;
        tokio::time::sleep(Duration::from_secs(1)).await;
        assert_eq!(
            js(&c, "window.nodswarm.index").await,
            paused,
            "pause did not stop"
        );
        screenshot(&c, "replay.png").await;
        let _ = c.close().await;
    });
}
