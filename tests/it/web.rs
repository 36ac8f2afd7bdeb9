//! The web view in a real browser: headless Chromium driven through WebDriver
//! (`chromedriver` on the PATH, or `CHROMEDRIVER`; `chromium` at `CHROMIUM` or
//! /usr/bin/chromium; `.ci/run` installs Debian's). The page's own state is read from
//! `window.nodswarm` (the frame it drew) and from its table, and checked against the run's
//! files. Screenshots go to `target/artefacts/`. Raw HTTP clients of `/api/stream` (one
//! that reads, one that never reads, one that never finishes its request) stand beside the
//! browser where a page's behaviour toward the server is what is tested.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::{json, Value};

use crate::harness::*;
use nodswarm_monitor_web::FRAME_EVERY;

const WAIT: Duration = Duration::from_secs(60);

fn artefacts() -> PathBuf {
    let dir = repo().join("target/artefacts");
    std::fs::create_dir_all(&dir).expect("artefacts folder");
    dir
}

/// A child serving on `port` (chromedriver, `nodswarm view`), stopped when dropped, with
/// its process group if it leads one (chromedriver's: the browser it started is in it, and
/// would outlive a test that fails before closing its session).
struct Driver {
    child: Child,
    port: u16,
}

impl Drop for Driver {
    fn drop(&mut self) {
        if let Ok(pid) = i32::try_from(self.child.id()) {
            let _ = nix::sys::signal::killpg(
                nix::unistd::Pid::from_raw(pid),
                nix::sys::signal::Signal::SIGKILL,
            );
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn driver(dir: &Path) -> Driver {
    use std::os::unix::process::CommandExt;
    let port = free_port();
    let bin = std::env::var("CHROMEDRIVER").unwrap_or_else(|_| "chromedriver".into());
    let mut cmd = Command::new(bin);
    cmd.arg(format!("--port={port}")).process_group(0);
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

/// The newest frame the monitor serves: its tick and when it was read.
fn served_tick(port: u16) -> (u64, Instant) {
    let (status, body) = http_get(port, "/api/frame").expect("the monitor answers /api/frame");
    assert_eq!(status, 200, "{body}");
    let f: Value = serde_json::from_str(&body).expect("frame JSON");
    (f["tick"].as_u64().expect("tick"), Instant::now())
}

/// Wall time per tick of the run, measured between two served frames.
fn tick_period(from: (u64, Instant), to: (u64, Instant)) -> Duration {
    assert!(
        to.0 > from.0,
        "the run did not advance: {} then {}",
        from.0,
        to.0
    );
    to.1.duration_since(from.1) / u32::try_from(to.0 - from.0).expect("ticks")
}

/// How many ticks of `period` the page may trail what the server served before a read
/// that took `read`. The monitor hands a frame over every `FRAME_EVERY`, one of them late
/// on a loaded machine; the stream sends the newest at most one `FRAME_EVERY` after the
/// server has it; the browser hands it to the page's script, which draws it, in the same
/// event loop a WebDriver call waits on, so that delivery takes no longer than such a
/// call (`read`, measured on the same machine under the same load), and the read itself
/// takes as long again. One tick at each end for the rounding. A page that stops drawing,
/// or queues frames behind, trails by more as the run goes on, however loaded the machine.
fn lag_bound_ticks(period: Duration, read: Duration) -> u64 {
    let window = 3 * FRAME_EVERY + 2 * read;
    (window.as_secs_f64() / period.as_secs_f64()).ceil() as u64 + 2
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
    let (seen, lag, bound) = rt.block_on(async {
        let c = browser(&d).await;
        let served = poll(WAIT, || {
            http_get(http, "/api/frame").filter(|(s, _)| *s == 200)
        });
        assert!(served.is_some(), "the monitor never served a frame");
        // The tick period is measured from a tick the run has reached running (past the
        // joins at its start, during which the world's clock may wait).
        let start = poll(WAIT, || Some(served_tick(http)).filter(|(k, _)| *k >= 20))
            .expect("the run never reached tick 20");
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
        // read, and what the server served just before that read.
        let end = Instant::now() + WAIT;
        let (frame, before, read) = loop {
            let before = served_tick(http);
            let t0 = Instant::now();
            let f = js(
                &c,
                "(f => f && f.tick > 40 && f.tick % 5 === 0 ? f : null)(window.nodswarm.frame)",
            )
            .await;
            let read = t0.elapsed();
            if !f.is_null() {
                break (f, before, read);
            }
            assert!(
                Instant::now() < end,
                "the page never drew a frame past tick 40"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        };
        let lag = before.0 as i64 - frame["tick"].as_u64().expect("tick") as i64;
        let bound = lag_bound_ticks(tick_period(start, before), read);
        // The allocation plot grows as the run goes on: it has a new point once the page
        // has a newer frame, within the same bound of the run's ticks.
        let len = "window.nodswarm.history.length";
        let before_len = js(&c, len).await.as_u64().expect("len");
        let from = served_tick(http);
        let mut slowest = Duration::ZERO;
        let end = Instant::now() + WAIT;
        let grown_at = loop {
            let t0 = Instant::now();
            let now = js(&c, len).await.as_u64().expect("len");
            slowest = slowest.max(t0.elapsed());
            if now > before_len {
                break served_tick(http);
            }
            assert!(Instant::now() < end, "the allocation plot did not grow");
            tokio::time::sleep(Duration::from_millis(20)).await;
        };
        let plot_bound = lag_bound_ticks(tick_period(start, grown_at), slowest);
        assert!(
            grown_at.0 - from.0 <= plot_bound,
            "the plot grew only after {} ticks (at most {plot_bound})",
            grown_at.0 - from.0
        );
        screenshot(&c, "live.png").await;
        // The kill at 12 s: the robot drawn dead, its table row says so, the list has it.
        until(
            &c,
            &format!("window.nodswarm.frame.robots[{VICTIM}].alive === false"),
            WAIT,
        )
        .await;
        // Read in the page in one step: the table is redrawn with every frame, so an
        // element found first and read afterwards may already have been replaced.
        let row = until(
            &c,
            &format!(
                "(e => e && e.textContent)(document.querySelector('tr.dead[data-id=\"{VICTIM}\"] td.alive'))"
            ),
            WAIT,
        )
        .await;
        assert_eq!(row, json!("dead"), "the dead agent's row");
        let notices = js(&c, "document.getElementById('notices').textContent").await;
        let notices = notices.as_str().expect("notices");
        assert!(
            notices.contains(&format!("died agent {VICTIM}")),
            "{notices}"
        );
        assert!(notices.contains("fault"), "{notices}");
        screenshot(&c, "live-killed.png").await;
        let _ = c.close().await;
        (frame, lag, bound)
    });
    let r = finish(launcher, &out, "launcher", Duration::from_secs(300));
    assert!(r.status.success(), "run failed: {}", r.stderr);
    assert!(
        lag <= bound as i64,
        "the page was {lag} ticks behind what the monitor served before the read (at most {bound})"
    );
    assert_frame_is_the_worlds(&seen, &trajectories(&out));
    assert_eq!(
        seen["trash"].as_array().map(Vec::len),
        Some(patch_sum(&seen, "remaining") as usize),
        "the trash drawn is the trash the frame counts on the ground"
    );
    let s = summary(&out);
    assert_eq!(u(&s, "agents_alive"), 11, "{s}");
}

/// `frame.patches[*][key]`, summed.
fn patch_sum(frame: &Value, key: &str) -> u64 {
    frame["patches"]
        .as_array()
        .expect("patches")
        .iter()
        .map(|p| p[key].as_u64().expect("count"))
        .sum()
}

/// A raw client of `/api/stream` on `port`: sends the request (all of it, or with
/// `complete` false only its first line, as a client that stalls mid-request).
fn stream_client(port: u16, complete: bool) -> TcpStream {
    let mut s = TcpStream::connect(("127.0.0.1", port)).expect("connect");
    let request = if complete {
        format!(
            "GET /api/stream HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\
             Accept: text/event-stream\r\n\r\n"
        )
    } else {
        "GET /api/stream HTTP/1.1\r\n".to_owned()
    };
    s.write_all(request.as_bytes()).expect("request");
    s
}

/// Reads `s` until the peer closes it (or resets it), for at most `limit`; the text, and
/// whether it was closed.
fn read_until_closed(s: &mut TcpStream, limit: Duration) -> (String, bool) {
    let end = Instant::now() + limit;
    let mut bytes = Vec::new();
    let mut buf = [0u8; 1 << 16];
    s.set_read_timeout(Some(Duration::from_millis(500)))
        .expect("read timeout");
    loop {
        match s.read(&mut buf) {
            Ok(0) => return (String::from_utf8_lossy(&bytes).into_owned(), true),
            Ok(n) => bytes.extend_from_slice(&buf[..n]),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(_) => return (String::from_utf8_lossy(&bytes).into_owned(), true),
        }
        if Instant::now() > end {
            return (String::from_utf8_lossy(&bytes).into_owned(), false);
        }
    }
}

/// The `data:` of the server-sent event named `name` in a stream's text.
fn event_data(text: &str, name: &str) -> Option<Value> {
    let tag = format!("event: {name}\ndata: ");
    let at = text.rfind(&tag)? + tag.len();
    let line = text[at..].lines().next()?;
    serde_json::from_str(line).ok()
}

/// `report.md` and every plot it shows are in `out`.
fn assert_report_and_plots(out: &Path) {
    let md = std::fs::read_to_string(out.join("report.md")).expect("report.md written");
    let plots: Vec<&str> = md
        .split("](")
        .skip(1)
        .filter_map(|rest| rest.split(')').next())
        .filter(|target| target.ends_with(".png"))
        .collect();
    assert!(!plots.is_empty(), "report.md shows no plot:\n{md}");
    for p in plots {
        let len = std::fs::metadata(out.join(p)).map(|m| m.len()).unwrap_or(0);
        assert!(len > 0, "{p}: shown by report.md, not written");
    }
}

#[test]
fn a_realtime_run_watched_to_its_end_by_pages_and_stalled_clients_ends_well_and_the_page_keeps_the_final_state(
) {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run");
    let http = free_port();
    let addr = format!("127.0.0.1:{http}");
    const AGENTS: usize = 6;
    let mut cmd = nodswarm();
    cmd.args([
        "run",
        "--agents",
        "6",
        "--duration",
        "8",
        "--realtime",
        "--quiet",
    ])
    .args(["--http", &addr, "--http-linger-s", "2"])
    .arg("--out")
    .arg(&out);
    std::fs::create_dir_all(&out).expect("out");
    // The browser is started before the run: on a loaded machine its start can take longer
    // than the 8 s run and its 2 s linger (the page then found the server gone).
    let d = driver(dir.path());
    let rt = tokio::runtime::Runtime::new().expect("runtime");
    let c = rt.block_on(browser(&d));
    let mut launcher = spawn_logged(cmd, &out, "launcher");
    let served = poll(WAIT, || {
        http_get(http, "/api/frame").filter(|(s, _)| *s == 200)
    });
    assert!(served.is_some(), "the monitor never served a frame");
    // Beside the browser's page: a client that reads the stream to its end, one that
    // never reads, and one that never finishes its request.
    let reader = std::thread::spawn(move || {
        let mut s = stream_client(http, true);
        read_until_closed(&mut s, Duration::from_secs(300))
    });
    let mut never_reads = stream_client(http, true);
    let mut stalls = stream_client(http, false);
    let c = rt.block_on(async {
        c.goto(&format!("http://{addr}/"))
            .await
            .expect("open the page");
        until(
            &c,
            "window.nodswarm.mode === 'live' && window.nodswarm.frame",
            WAIT,
        )
        .await;
        c
    });
    // The monitor ends, with the page and the clients still there; 8 s of run, 2 s of
    // linger and the servers' bounded close (the old monitor never ended: killed after
    // 30 s, exit status 1, no report).
    let status = wait_bounded(&mut launcher, Duration::from_secs(300), "the launcher");
    let stderr = std::fs::read_to_string(out.join("launcher.stderr")).unwrap_or_default();
    assert!(status.success(), "run failed ({status}): {stderr}");
    assert_report_and_plots(&out);
    let s = summary(&out);
    assert_eq!(s["finished"], true, "{s}");
    // The page, after the monitor is gone: the final frame, its table full, and it says the
    // run finished.
    rt.block_on(async {
        until(&c, "window.nodswarm.ended", WAIT).await;
        let frame = js(&c, "window.nodswarm.frame").await;
        assert_eq!(frame["finished"], true, "{frame}");
        assert_eq!(frame["tick"].as_u64(), Some(u(&s, "ticks")));
        assert_eq!(
            patch_sum(&frame, "collected"),
            u(&s, "trash_collected_total")
        );
        assert_eq!(
            patch_sum(&frame, "remaining"),
            u(&s, "trash_remaining_total")
        );
        let state = c
            .find(Locator::Id("state"))
            .await
            .expect("state")
            .text()
            .await
            .expect("text");
        assert_eq!(state, "run finished");
        let rows = c
            .find_all(Locator::Css("#agents tr"))
            .await
            .expect("table rows");
        assert_eq!(rows.len(), AGENTS, "the agents table at the end");
        screenshot(&c, "live-finished.png").await;
        let _ = c.close().await;
    });
    // The reading client got the final frame as the stream's last event, then the end.
    let (text, closed) = reader.join().expect("reader");
    assert!(closed, "the stream was never closed");
    let last = event_data(&text, "end").unwrap_or_else(|| {
        panic!(
            "no end event: ...{}",
            &text[text.len().saturating_sub(300)..]
        )
    });
    assert_eq!(last["finished"], true, "{last}");
    assert_eq!(last["tick"].as_u64(), Some(u(&s, "ticks")));
    // The clients that did not read, or stalled, were disconnected.
    for (what, s) in [("never reads", &mut never_reads), ("stalls", &mut stalls)] {
        let (_, closed) = read_until_closed(s, Duration::from_secs(10));
        assert!(closed, "the client that {what} is still connected");
    }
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
        // The first, a middle and the last frame show their tick's robots, and the trash
        // as `timeseries.csv` counts it at that tick: the state the tick starts from, so a
        // piece picked in tick k (`picked_t_s` k dt in `trash.csv`) is on the ground in the
        // frame of tick k and collected from k + 1 on; the initial pieces, `trash.csv`'s
        // first rows, lie from the first frame.
        let trash = csv_rows(&out.join("trash.csv"));
        let initial = u(&summary(&out), "trash_initial_total") as usize;
        assert!(
            trash.iter().any(|p| p["picked_t_s"] == "0"),
            "no piece picked in tick 0: the first frame does not test the convention"
        );
        let series: BTreeMap<u64, BTreeMap<String, String>> = csv_rows(&out.join("timeseries.csv"))
            .into_iter()
            .map(|r| (r["tick"].parse().expect("tick"), r))
            .collect();
        let ticks: Vec<u64> = rows.keys().copied().collect();
        let middle = (ticks.len() / 2..ticks.len())
            .find(|&i| series.contains_key(&ticks[i]))
            .expect("a frame in the second half on a timeseries.csv row");
        for i in [0, middle, ticks.len() - 1] {
            js(&c, &format!("window.nodswarm.load({i}).then(() => true)")).await;
            until(&c, &format!("window.nodswarm.index === {i}"), WAIT).await;
            let frame = js(&c, "window.nodswarm.frame").await;
            assert_frame_is_the_worlds(&frame, &rows);
            let tick = frame["tick"].as_u64().expect("tick");
            let t = frame["t_s"].as_f64().expect("t_s");
            let time = |v: &str| v.parse::<f64>().expect("a time");
            let mut on_ground: Vec<[f64; 2]> = trash
                .iter()
                .enumerate()
                .filter(|(k, p)| *k < initial || time(&p["placed_t_s"]) < t)
                .filter(|(_, p)| p["picked_t_s"].is_empty() || time(&p["picked_t_s"]) >= t)
                .map(|(_, p)| [time(&p["x"]), time(&p["y"])])
                .collect();
            let mut drawn: Vec<[f64; 2]> = frame["trash"]
                .as_array()
                .expect("trash")
                .iter()
                .map(|xy| [0, 1].map(|i| xy[i].as_f64().expect("coordinate")))
                .collect();
            on_ground.sort_by(|a, b| a.partial_cmp(b).expect("finite"));
            drawn.sort_by(|a, b| a.partial_cmp(b).expect("finite"));
            assert_eq!(drawn.len(), on_ground.len(), "pieces drawn at tick {tick}");
            for (d, g) in drawn.iter().zip(&on_ground) {
                // The same f64 both ways, up to the JSON parser's last bit.
                assert!(
                    (d[0] - g[0]).abs() < 1e-12 && (d[1] - g[1]).abs() < 1e-12,
                    "a piece drawn at tick {tick}: {d:?}, trash.csv {g:?}"
                );
            }
            let row = series
                .get(&tick)
                .unwrap_or_else(|| panic!("timeseries.csv has no tick {tick}"));
            for key in ["collected", "remaining"] {
                assert_eq!(
                    patch_sum(&frame, key),
                    row[key].parse::<u64>().expect("count"),
                    "trash {key} at tick {tick}: the frame against timeseries.csv"
                );
            }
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
