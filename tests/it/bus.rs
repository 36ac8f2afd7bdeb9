//! Roles started by hand, as on several machines, and a hostile client on the same bus:
//! garbage, NaN velocities, unknown ids, forged sessions and past ticks must be dropped and
//! counted while the run finishes normally.

use std::time::Duration;

use nalgebra::Vector2;
use nodswarm_protocol::keys::{Keys, RunName};
use nodswarm_protocol::{codec, Command};

use crate::harness::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_bytes_on_the_bus_are_counted_and_change_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    let run = format!("hostile-{}", std::process::id());
    let scenario = scenario("empty-start.toml");
    let scenario = scenario.to_str().expect("utf-8");

    // No agent is meant to die or miss a tick here: a patient deadline for the world and
    // a patient lease for the agents.
    let (lease, deadline) = (&PATIENT[..2], &PATIENT[2..]);
    let mut world_args = vec![
        "--scenario",
        scenario,
        "--agents",
        "2",
        "--duration",
        "100",
        "--wait-monitor",
    ];
    world_args.extend(deadline);
    let ByHand {
        mut world,
        endpoint,
        monitor,
        agents,
    } = start_by_hand(out, &run, &world_args, true, 2, lease);
    let monitor = monitor.expect("a monitor");

    // The hostile client: a plain Zenoh client that never joined.
    let session = plain_client(&endpoint).await;
    let keys = Keys::new(&RunName::new(&run).expect("run name"));
    // Any Zenoh client can read the monitor's statistics: they are JSON.
    let stats = session
        .declare_subscriber(keys.monitor_stats())
        .await
        .expect("subscribe to statistics");
    let cmd = |agent, session, tick, vx: f64| {
        codec::encode(&Command {
            agent,
            session,
            tick,
            velocity: Vector2::new(vx, 0.0),
        })
        .expect("encodes")
    };
    let until = tokio::time::Instant::now() + Duration::from_secs(120);
    let mut rounds = 0u32;
    while world.try_wait().expect("poll").is_none() && tokio::time::Instant::now() < until {
        let puts = [
            (keys.command(0), b"\xde\xad\xbe\xef garbage".to_vec()),
            (keys.command(1), Vec::new()),
            (keys.command(0), cmd(0, 1, 1, f64::NAN)),
            (keys.command(99), cmd(99, 1, 1, 0.1)),
            (keys.command(1), cmd(1, 12345, 1, 0.2)),
            (keys.observation(0), b"not an observation".to_vec()),
            (keys.world_state(), b"fake state".to_vec()),
        ];
        for (key, bytes) in puts {
            let _ = session.put(key, bytes).await;
        }
        rounds += 1;
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let mut last_stats = None;
    while let Ok(Some(sample)) = stats.try_recv() {
        last_stats = Some(sample.payload().to_bytes().into_owned());
    }
    let _ = session.close().await;
    let last_stats: serde_json::Value =
        serde_json::from_slice(&last_stats.expect("no statistics were published"))
            .expect("statistics are JSON");
    assert_eq!(last_stats["agents"], 2, "{last_stats}");
    assert!(
        last_stats["tick"].as_u64().expect("tick") > 0,
        "{last_stats}"
    );
    assert!(
        rounds > 10,
        "the hostile client hardly ran ({rounds} rounds)"
    );

    all_end_well(world, Some(monitor), agents, out);

    let s = summary(out);
    assert_eq!(s["finished"], true);
    assert_eq!(u(&s, "ticks"), 2000);
    assert_trash_conserved(&s);
    let dropped = &s["dropped"];
    for kind in ["malformed", "non_finite", "unknown_agent", "wrong_session"] {
        assert!(u(dropped, kind) > 0, "no {kind} input counted: {dropped}");
    }
    assert_eq!(u(&s, "missed_commands"), 0);
    assert!(s["deaths"].as_array().expect("deaths").is_empty());

    // Each kind of bad input is logged once, not once per message.
    let log = std::fs::read_to_string(out.join("world.stderr")).expect("world log");
    let once = log.matches("kind=\"malformed\"").count() + log.matches("kind=malformed").count();
    assert_eq!(once, 1, "malformed input logged {once} times");

    // The forgeries changed nothing: the same run without the hostile client gives the
    // same summary, apart from the drop counters.
    let clean_dir = tempfile::tempdir().expect("tempdir");
    let mut clean_args = vec!["--scenario", scenario, "--agents", "2", "--duration", "100"];
    clean_args.extend(PATIENT);
    let r = run_swarm(&clean_args, clean_dir.path(), Duration::from_secs(240));
    assert!(r.status.success(), "clean run failed: {}", r.stderr);
    let clean = summary(clean_dir.path());
    for key in [
        "switches_total",
        "trash_collected_total",
        "patches",
        "sim_time_s",
        "deaths",
    ] {
        assert_eq!(s[key], clean[key], "{key} differs from the clean run");
    }
}
