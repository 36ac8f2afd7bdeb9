//! A client on the unsecured bus forges the world's final state: it copies the real
//! states it hears, says the run is over and invents its trash. The monitor must hold such
//! a state until the world's log confirms the end, drop it as inconsistent, count it, and
//! end with the same summary as the run without the forger.

use std::time::Duration;

use nodswarm_protocol::keys::{Keys, RunName};
use nodswarm_protocol::{codec, WorldState};

use crate::harness::*;

/// A real state turned into a forged end: the last tick, `finished`, and 1000 pieces of
/// trash that were never placed (balanced, so only the log can tell).
fn forged_end(real: &WorldState) -> WorldState {
    let mut s = real.clone();
    s.tick = s.ticks_total;
    s.t_s = s.tick as f64 * s.dt_s;
    s.finished = true;
    s.patches[0].initial += 1000;
    s.patches[0].remaining += 1000;
    s
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_forged_final_state_neither_ends_the_monitor_nor_changes_its_summary() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    let run = format!("forged-{}", std::process::id());
    let scenario = scenario("empty-start.toml");
    let scenario = scenario.to_str().expect("utf-8");
    // 2 000 ticks: long enough for a forger that connects after the start to land several
    // forgeries however fast the lockstep run goes.
    let args = ["--scenario", scenario, "--agents", "2", "--duration", "100"];

    let mut world_args = args.to_vec();
    // Nothing here is about detection: a long deadline and lease, so that a starved agent
    // on a loaded machine is neither skipped nor declared dead.
    world_args.extend(["--wait-monitor", "--deadline-ms", "10000"]);
    let ByHand {
        mut world,
        endpoint,
        monitor,
        agents,
    } = start_by_hand(out, &run, &world_args, true, 2, &["--lease-ms", "10000"]);
    let monitor = monitor.expect("a monitor");

    // The forger: a plain Zenoh client that reads the real states to copy them.
    let session = plain_client(&endpoint).await;
    let keys = Keys::new(&RunName::new(&run).expect("run name"));
    let states = session
        .declare_subscriber(keys.world_state())
        .await
        .expect("subscribe to the world state");
    let until = tokio::time::Instant::now() + Duration::from_secs(120);
    let mut forged = 0u32;
    while world.try_wait().expect("poll").is_none() && tokio::time::Instant::now() < until {
        let mut latest = None;
        while let Ok(Some(sample)) = states.try_recv() {
            latest = codec::decode::<WorldState>(&sample.payload().to_bytes()).ok();
        }
        if let Some(real) = latest.filter(|s| !s.finished && s.tick > 0) {
            let bytes = codec::encode(&forged_end(&real)).expect("encodes");
            if session.put(keys.world_state(), bytes).await.is_ok() {
                forged += 1;
            }
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let _ = session.close().await;
    assert!(forged > 5, "the forger hardly ran ({forged} states)");

    all_end_well(world, Some(monitor), agents, out);

    let s = summary(out);
    assert_eq!(s["finished"], true);
    assert_eq!(u(&s, "ticks"), 2000);
    assert_trash_conserved(&s);
    assert!(
        u(&s["dropped"], "inconsistent_state") > 0,
        "the forgeries were not counted: {}",
        s["dropped"]
    );
    let log = std::fs::read_to_string(out.join("monitor.stderr")).expect("monitor log");
    let once = log.matches("inconsistent-state").count();
    assert_eq!(once, 1, "inconsistent states logged {once} times");

    // The same run without the forger: the same summary, but for the monitor's counts.
    let clean_dir = tempfile::tempdir().expect("tempdir");
    let r = run_swarm(&args, clean_dir.path(), Duration::from_secs(240));
    assert!(r.status.success(), "clean run failed: {}", r.stderr);
    let clean = summary(clean_dir.path());
    assert_eq!(u(&clean["dropped"], "inconsistent_state"), 0);
    let without_drops = |v: serde_json::Value| {
        let mut v = comparable(v);
        v.as_object_mut().expect("object").remove("dropped");
        v
    };
    assert_eq!(
        without_drops(s),
        without_drops(clean),
        "the forged states changed the summary"
    );
}
