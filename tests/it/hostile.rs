//! A hostile second Zenoh client on the unsecured bus of a lockstep run, sending well-formed
//! forgeries and a garbage flood: a NaN observation and one for another process, a join for
//! a robot whose agent is alive, a command on another robot's key, a command carrying what
//! an observation shows, a world state saying the run is over, oversized frames. No process crashes, every agent stays alive, each
//! attempt is counted where it landed, and the run's outcome is the one-process reference's,
//! byte for byte.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use nalgebra::Vector2;
use nodswarm_protocol::keys::{Keys, RunName};
use nodswarm_protocol::{codec, Command, JoinReply, JoinRequest, Observation, WorldState};

use crate::harness::*;

/// Simulated seconds: 6 000 ticks, long enough for every attack to land mid-run.
const DURATION_S: &str = "300";

/// Asks the world, as agent `id` from a process of its own, to join.
async fn join_as(session: &zenoh::Session, keys: &Keys, id: u32) -> Option<JoinReply> {
    let request = JoinRequest {
        agent: id,
        pid: 4242,
        host: "intruder".into(),
        instance: 0x1111,
        claim: 0x2222,
    };
    let replies = session
        .get(keys.join(id))
        .payload(codec::encode(&request).expect("encodes"))
        .timeout(Duration::from_secs(10))
        .await
        .expect("get");
    let reply = tokio::time::timeout(Duration::from_secs(15), replies.recv_async())
        .await
        .ok()?
        .ok()?;
    codec::decode::<JoinReply>(&reply.result().ok()?.payload().to_bytes()).ok()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forgeries_and_floods_from_a_second_client_are_counted_and_change_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    let run = format!("attacks-{}", std::process::id());
    let scenario = scenario("empty-start.toml");
    let scenario = scenario.to_str().expect("utf-8");

    // Deadlines and leases far beyond any stall the flood or a loaded machine causes:
    // nothing here is about detection, and a missed command would change the outcome.
    let world_args = [
        "--scenario",
        scenario,
        "--agents",
        "2",
        "--duration",
        DURATION_S,
        "--deadline-ms",
        "60000",
        "--wait-monitor",
    ];
    let ByHand {
        mut world,
        endpoint,
        monitor,
        agents,
    } = start_by_hand(out, &run, &world_args, true, 2, &["--lease-ms", "30000"]);
    let monitor = monitor.expect("a monitor");
    let session = plain_client(&endpoint).await;
    let keys = Keys::new(&RunName::new(&run).expect("run name"));

    // Anyone may read agent 0's observations on the unsecured bus.
    let seen: Arc<Mutex<Option<Observation>>> = Arc::default();
    let last = seen.clone();
    let _spy = session
        .declare_subscriber(keys.observation(0))
        .callback(move |sample| {
            if let Ok(obs) = codec::decode::<Observation>(&sample.payload().to_bytes()) {
                *last.lock().expect("lock") = Some(obs);
            }
        })
        .await
        .expect("subscribe to agent 0's observations");
    // And the world's states.
    let state: Arc<Mutex<Option<WorldState>>> = Arc::default();
    let last_state = state.clone();
    let _state_spy = session
        .declare_subscriber(keys.world_state())
        .callback(move |sample| {
            if let Ok(s) = codec::decode::<WorldState>(&sample.payload().to_bytes()) {
                if !s.finished {
                    *last_state.lock().expect("lock") = Some(s);
                }
            }
        })
        .await
        .expect("subscribe to the world's states");
    let until = tokio::time::Instant::now() + Duration::from_secs(120);
    let real = loop {
        if let Some(obs) = seen.lock().expect("lock").clone().filter(|o| o.tick > 0) {
            break obs;
        }
        assert!(
            tokio::time::Instant::now() < until,
            "no observation of agent 0 within 120 s"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    };

    // Taking over a running agent's robot: refused while its agent lives.
    let reply = join_as(&session, &keys, 1).await;
    assert!(
        matches!(reply, Some(JoinReply::Held { .. })),
        "a join for robot 1, whose agent is alive, got {reply:?}"
    );

    let put = |key: String, bytes: Vec<u8>| {
        let session = session.clone();
        async move {
            let _ = session.put(key, bytes).await;
        }
    };
    let command = |agent, session, tick| {
        codec::encode(&Command {
            agent,
            session,
            tick,
            velocity: Vector2::new(0.3, 0.0),
        })
        .expect("encodes")
    };
    let mut rounds = 0u32;
    let mut now = real.clone();
    while world.try_wait().expect("poll").is_none() && tokio::time::Instant::now() < until {
        // The spy also hears this client's own forgeries: only the world's observations
        // (the real holder, a finite position) are copied, else a forgery of a forgery
        // would flip the holder back and be a plausible observation, which only
        // `--secure` keeps out.
        if let Some(latest) = seen.lock().expect("lock").clone() {
            if latest.holder == real.holder && latest.position.x.is_finite() {
                now = latest;
            }
        }
        // The world's own observation with a NaN position, and one naming another process
        // as the robot's holder.
        let mut nan = now.clone();
        nan.position.x = f64::NAN;
        put(keys.observation(0), codec::encode(&nan).expect("encodes")).await;
        let mut foreign = now.clone();
        foreign.holder ^= 1;
        foreign.position = Vector2::new(-0.9, 0.0);
        put(
            keys.observation(0),
            codec::encode(&foreign).expect("encodes"),
        )
        .await;
        // Commands for robot 1 on robot 0's key, and for robot 0 with the one number an
        // observation shows (no longer the session token).
        put(keys.command(0), command(1, now.holder, now.tick)).await;
        put(keys.command(0), command(0, now.holder, now.tick)).await;
        // A real state made into the end of the run, for the monitor: the run is over
        // now, before its last tick.
        let forged_end = state.lock().expect("lock").clone().map(|mut s| {
            s.finished = true;
            s
        });
        if let Some(end) = forged_end {
            put(keys.world_state(), codec::encode(&end).expect("encodes")).await;
        }
        // Frames far larger than any real one, on every kind of key.
        for key in [keys.command(1), keys.observation(1), keys.world_state()] {
            put(key, vec![7u8; 256 * 1024]).await;
        }
        // A garbage flood on the command keys.
        for i in 0..200u32 {
            put(keys.command(i % 2), i.to_le_bytes().repeat(3)).await;
        }
        rounds += 1;
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    let _ = session.close().await;
    assert!(
        rounds > 3,
        "the hostile client hardly ran ({rounds} rounds)"
    );

    let agent_logs: Vec<String> = all_end_well(world, Some(monitor), agents, out)
        .into_iter()
        .map(|f| f.stderr)
        .collect();

    let s = summary(out);
    assert_eq!(s["finished"], true);
    assert_eq!(u(&s, "agents_alive"), 2, "an agent was lost");
    assert!(s["deaths"].as_array().expect("deaths").is_empty());
    assert_eq!(u(&s, "rejoins"), 0, "a robot changed hands");
    assert_eq!(u(&s, "missed_commands"), 0);
    let dropped = &s["dropped"];
    for kind in [
        "wrong_key",
        "join_held",
        "wrong_session",
        "malformed",
        "inconsistent_state",
        "malformed_state",
    ] {
        assert!(u(dropped, kind) > 0, "no {kind} input counted: {dropped}");
    }
    // The agents count what they dropped and say so when they end.
    for kind in ["implausible_observation", "foreign_observation"] {
        assert!(
            agent_logs[0].contains(&format!("{kind}=")),
            "agent 0 did not count its {kind} drops: {}",
            agent_logs[0]
        );
    }
    assert!(
        agent_logs[1].contains("malformed_observation="),
        "agent 1 did not count the oversized observations: {}",
        agent_logs[1]
    );

    // The outcome is the one-process reference's: same summary but for the drop counters
    // and the states the monitor fetched again from the world's ring (under the flood it
    // may miss a state on the bus and recover it: how its rows arrived, not what they
    // say), same trajectories.
    let sim_dir = sim(&[
        "--scenario",
        scenario,
        "--agents",
        "2",
        "--duration",
        DURATION_S,
    ]);
    let mut attacked = comparable(s.clone());
    let mut reference = comparable(summary(sim_dir.path()));
    for v in [&mut attacked, &mut reference] {
        let o = v.as_object_mut().expect("object");
        o.remove("dropped");
        o.remove("monitor_recovered");
    }
    assert_eq!(attacked, reference, "the attacks changed the run's outcome");
    let read = |d: &std::path::Path| {
        std::fs::read_to_string(d.join("trajectories.csv")).expect("trajectories.csv")
    };
    assert!(
        read(out) == read(sim_dir.path()),
        "the attacked run's trajectories differ from the reference"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_death_during_a_garbage_flood_is_noticed_at_once() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    let run = format!("flood-{}", std::process::id());
    let scenario = scenario("empty-start.toml");
    let scenario = scenario.to_str().expect("utf-8");
    // If the death were lost in the flood, every later tick would miss the dead agent's
    // command and wait out its deadline: thousands of misses. Noticed, it costs at most
    // the tick in flight when the agent died. The deadline is long (10 s) so that a death
    // which a flooded router on a loaded 2-core machine takes a second or more to report
    // still lands within that one tick; a live agent's command shed in the flood costs
    // only until the world sends the observation again (a quarter of the deadline). A
    // small inbox, so that the flood certainly overflows it.
    let world_args = [
        "--scenario",
        scenario,
        "--agents",
        "3",
        "--duration",
        DURATION_S,
        "--deadline-ms",
        "10000",
        "--inbox",
        "8",
    ];
    let ByHand {
        mut world,
        endpoint,
        mut agents,
        ..
    } = start_by_hand(out, &run, &world_args, false, 3, &["--lease-ms", "30000"]);
    assert!(
        wait_for_text(
            &out.join("world.stderr"),
            "run started",
            Duration::from_secs(120)
        ),
        "the run never started"
    );

    let session = plain_client(&endpoint).await;
    let keys = Keys::new(&RunName::new(&run).expect("run name"));
    let flood = {
        let session = session.clone();
        let keys = keys.clone();
        tokio::spawn(async move {
            for i in 0..200_000u32 {
                let _ = session.put(keys.command(i % 3), vec![0xAB; 8]).await;
            }
        })
    };
    tokio::time::sleep(Duration::from_millis(200)).await;
    agents[2].kill().expect("kill agent 2");
    let _ = agents[2].wait();
    let _ = tokio::time::timeout(Duration::from_secs(120), flood).await;
    let _ = session.close().await;

    let status = wait_bounded(&mut world, Duration::from_secs(240), "world");
    assert!(status.success(), "world failed");
    for (id, a) in agents.into_iter().enumerate().take(2) {
        let f = finish(a, out, &format!("agent-{id}"), Duration::from_secs(60));
        assert!(f.status.success(), "agent {id} failed: {}", f.stderr);
    }
    let log = std::fs::read_to_string(out.join("world.stderr")).expect("world log");
    assert!(log.contains("run finished"), "{log}");
    assert!(
        log.lines()
            .any(|l| l.contains("its agent is gone") && l.contains("agent=2")),
        "agent 2's death is not in the world's log"
    );
    assert!(
        log.contains("inputs were shed"),
        "the flood never overflowed the inbox (the test could not fail)"
    );
    // At most the tick in flight when the agent died waits for it: a lost death would
    // make every later tick miss its command. (Live agents' commands shed in the flood
    // may miss a deadline too; only agent 2's count.)
    let missed = log
        .lines()
        .filter(|l| l.contains("command deadline passed"))
        .filter(|l| {
            l.split("agents=[")
                .nth(1)
                .and_then(|rest| rest.split(']').next())
                .is_some_and(|ids| ids.split(", ").any(|id| id == "2"))
        })
        .count();
    assert!(
        missed <= 1,
        "{missed} ticks waited for the dead agent's command"
    );
}

/// A world (this test, as the router) that grants agent 0 a model whose opinion the RK4
/// sub-steps cannot hold (d = 500 at the default tick: a scenario would be refused for it),
/// then sends it one observation per command, as a lockstep world does. The agent process
/// does not wait on for observations that cannot help: it ends with status 3 and the
/// message `sim` gives for the same agent core and observations.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_agent_whose_opinion_diverges_ends_with_the_message_sim_gives() {
    use nodswarm_agent_core::decision::AgentCore;
    use nodswarm_protocol::JoinGrant;
    use zenoh::Wait as _;

    let dir = tempfile::tempdir().expect("tempdir");
    let run = format!("diverges-{}", std::process::id());
    let keys = Keys::new(&RunName::new(&run).expect("run name"));
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut config = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"router\"".to_owned()),
        ("listen/endpoints", format!("[\"{endpoint}\"]")),
        ("scouting/multicast/enabled", "false".into()),
    ] {
        config.insert_json5(k, &v).expect("config");
    }
    let world = tokio::time::timeout(Duration::from_secs(60), zenoh::open(config))
        .await
        .expect("open in time")
        .expect("session");
    let mut scenario = nodswarm_world_core::Scenario::default_scenario();
    scenario.model.d = 500.0;
    let grant = JoinGrant {
        agent: 0,
        session: 0x5e55,
        run_id: 1,
        seed: scenario.seed,
        dt_s: scenario.dt_s,
        tick: 0,
        position: Vector2::new(0.75, 0.0),
        patches: scenario.patches,
        model: scenario.model_for(0),
        telemetry_every: scenario.telemetry_every,
    };
    let observation = |tick: u64, holder: u64| Observation {
        agent: 0,
        holder,
        tick,
        t_s: tick as f64 * grant.dt_s,
        dt_s: grant.dt_s,
        position: grant.position,
        picked: 0,
        picked_total: 0,
        patch: Some(nodswarm_protocol::PatchId::One),
        u_signal: None,
        finished: false,
    };
    // What `sim` says of this agent: its core stepped on the same observations.
    let mut core = AgentCore::new(&grant).expect("a plausible grant");
    let expected = (0..10_000u64)
        .find_map(|tick| {
            core.step(&observation(tick, 0))
                .err()
                .map(|e| format!("agent 0 at tick {tick}: {e}"))
        })
        .expect("the opinion diverges");

    let holder = Arc::new(Mutex::new(None::<u64>));
    let asked = holder.clone();
    let reply = codec::encode(&JoinReply::Accepted(grant.clone())).expect("encodes");
    let _join = world
        .declare_queryable(keys.join(0))
        .callback(move |query| {
            let request = query
                .payload()
                .and_then(|p| codec::decode::<JoinRequest>(&p.to_bytes()).ok());
            if let Some(r) = request {
                *asked.lock().expect("lock") = Some(r.instance);
                let _ = query.reply(query.key_expr().clone(), reply.clone()).wait();
            }
        })
        .await
        .expect("queryable");
    let (tx, mut commands) = tokio::sync::mpsc::unbounded_channel();
    let _commands = world
        .declare_subscriber(keys.command(0))
        .callback(move |sample| {
            if let Ok(c) = codec::decode::<Command>(&sample.payload().to_bytes()) {
                let _ = tx.send(c.tick);
            }
        })
        .await
        .expect("subscriber");

    let mut agent = role(&["agent", "--id", "0"], "--connect", &endpoint, &run);
    agent.arg("--lease-ms=30000").env_remove("RUST_LOG");
    let mut child = spawn_logged(agent, dir.path(), "agent");
    // One observation per command; the current one again every 200 ms until answered.
    let mut tick = 0u64;
    let ended = tokio::time::timeout(Duration::from_secs(120), async {
        loop {
            if let Some(status) = child.try_wait().expect("poll the agent") {
                return status;
            }
            let instance = *holder.lock().expect("lock");
            if let Some(instance) = instance {
                let obs = codec::encode(&observation(tick, instance)).expect("encodes");
                world.put(keys.observation(0), obs).await.expect("put");
            }
            match tokio::time::timeout(Duration::from_millis(200), commands.recv()).await {
                Ok(Some(t)) if t == tick => tick += 1,
                _ => {}
            }
        }
    })
    .await;
    let Ok(status) = ended else {
        let _ = child.kill();
        panic!("the agent went on past its diverged opinion (tick {tick})");
    };
    let stderr = std::fs::read_to_string(dir.path().join("agent.stderr")).expect("stderr");
    assert_eq!(status.code(), Some(3), "{stderr}");
    let said = format!("nodswarm: {expected}");
    assert!(
        stderr.lines().any(|l| l == said),
        "wants {said:?} in {stderr}"
    );
    let _ = world.close().await;
}
