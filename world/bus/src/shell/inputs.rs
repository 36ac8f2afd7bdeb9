//! What the world listens on: its liveliness token, the command subscriber, the agents' and
//! the monitor's liveliness, and the join, state, state-ring, event-log and fault
//! queryables. Each one
//! is declared through `nodswarm_bus::Inbox` and only turns what arrives into an `Input`;
//! nothing here looks at the world or decides anything. `agent_tokens` reads the agents'
//! liveliness tokens from the bus once, for the loop's repair of its view.

use std::collections::{BTreeSet, HashMap};
use std::time::Duration;

use nodswarm_bus::Inbox;
use nodswarm_protocol::keys::Keys;
use nodswarm_protocol::{codec, Command, DropKind};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::query::{Query, Queryable};
use zenoh::sample::SampleKind;
use zenoh::Session;

use super::options::{zenoh_err, WorldError};

/// One thing for the world's loop to handle.
pub(super) enum Input {
    Command(Command),
    BadCommand(DropKind),
    Join(Query),
    StateQuery(Query),
    StateRingQuery(Query),
    LogQuery(Query),
    Fault(Query),
    /// An agent process's liveliness token (robot `id`, process `instance`) came or went.
    AgentToken {
        id: u32,
        instance: u64,
        alive: bool,
    },
    MonitorToken {
        alive: bool,
    },
}

/// The world's declarations, alive as long as this is. Fields drop in order: the
/// queryables, the subscribers, and the world's liveliness token last.
pub(super) struct Declared {
    _queryables: Vec<Queryable<()>>,
    _subscribers: Vec<Subscriber<()>>,
    _token: LivelinessToken,
}

/// Declares everything that feeds `inbox`, then the world's liveliness token: the token
/// says that the world takes joins (the launcher starts agents once it is seen).
pub(super) async fn declare(
    session: &Session,
    keys: &Keys,
    inbox: &Inbox<Input>,
) -> Result<Declared, WorldError> {
    let command_keys = keys.clone();
    let commands = inbox
        .subscribe(
            session,
            keys.commands_all(),
            "subscribe to commands",
            move |sample| {
                let key_id = command_keys.agent_id_of(sample.key_expr().as_str());
                Some(
                    match codec::decode::<Command>(&sample.payload().to_bytes()) {
                        // A robot's commands come on its own key only: one on another's
                        // key is forged, whatever session it carries.
                        Ok(cmd) if key_id != Some(cmd.agent) => {
                            Input::BadCommand(DropKind::WrongKey)
                        }
                        Ok(cmd) => Input::Command(cmd),
                        Err(_) => Input::BadCommand(DropKind::Malformed),
                    },
                )
            },
        )
        .await?;
    let agent_keys = keys.clone();
    let agent_tokens = inbox
        .watch_liveliness(
            session,
            keys.alive_agents_all(),
            "subscribe to agents' liveliness",
            move |sample| {
                let (id, instance) = agent_keys.agent_token_of(sample.key_expr().as_str())?;
                let alive = sample.kind() == SampleKind::Put;
                Some(Input::AgentToken {
                    id,
                    instance,
                    alive,
                })
            },
        )
        .await?;
    let monitor_token = inbox
        .watch_liveliness(
            session,
            keys.alive_monitor(),
            "subscribe to the monitor's liveliness",
            |sample| {
                let alive = sample.kind() == SampleKind::Put;
                Some(Input::MonitorToken { alive })
            },
        )
        .await?;

    let queryables = vec![
        inbox
            .serve(
                session,
                keys.join_all(),
                "declare the join queryable",
                Input::Join,
            )
            .await?,
        inbox
            .serve(
                session,
                keys.world_state(),
                "declare the state queryable",
                Input::StateQuery,
            )
            .await?,
        inbox
            .serve(
                session,
                keys.world_state_ring(),
                "declare the state-ring queryable",
                Input::StateRingQuery,
            )
            .await?,
        inbox
            .serve(
                session,
                keys.world_event_log(),
                "declare the event-log queryable",
                Input::LogQuery,
            )
            .await?,
        inbox
            .serve(
                session,
                keys.world_fault(),
                "declare the fault queryable",
                Input::Fault,
            )
            .await?,
    ];
    let token = session
        .liveliness()
        .declare_token(keys.alive_world())
        .await
        .map_err(zenoh_err("declare the world's liveliness token"))?;
    Ok(Declared {
        _queryables: queryables,
        _subscribers: vec![monitor_token, agent_tokens, commands],
        _token: token,
    })
}

/// The agent processes whose liveliness token is on the bus now, per robot id, or `None`
/// if the answer did not complete within `timeout` (a slow reply tells nothing about a
/// death).
///
/// The replies go to an unbounded channel through a callback: the world is the router, so
/// Zenoh hands it every token it knows while the query is being sent, before `get`
/// returns, holding its session's lock; a bounded channel (Zenoh's default holds 256)
/// that fills then blocks the sender forever, and the whole session with it.
pub(super) async fn agent_tokens(
    session: &Session,
    keys: &Keys,
    timeout: Duration,
) -> Result<Option<HashMap<u32, BTreeSet<u64>>>, zenoh::Error> {
    let asked_at = tokio::time::Instant::now();
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    session
        .liveliness()
        .get(keys.alive_agents_all())
        .timeout(timeout)
        .callback(move |reply| {
            // The receiver goes only with the caller, which then wants nothing more.
            let _ = tx.send(reply);
        })
        .await?;
    let mut tokens: HashMap<u32, BTreeSet<u64>> = HashMap::new();
    // The channel closes when Zenoh drops the callback: the query's final reply, or its
    // timeout.
    while let Some(reply) = rx.recv().await {
        if let Ok(sample) = reply.result() {
            if let Some((id, instance)) = keys.agent_token_of(sample.key_expr().as_str()) {
                tokens.entry(id).or_default().insert(instance);
            }
        }
    }
    Ok((asked_at.elapsed() < timeout).then_some(tokens))
}

#[cfg(test)]
mod tests {
    use nodswarm_protocol::keys::RunName;

    use super::*;

    fn config(mode: &str, endpoint_key: &str, endpoint: &str) -> zenoh::Config {
        let mut c = zenoh::Config::default();
        for (k, v) in [
            ("mode", format!("\"{mode}\"")),
            (endpoint_key, format!("[\"{endpoint}\"]")),
            ("scouting/multicast/enabled", "false".to_owned()),
            ("connect/timeout_ms", "-1".to_owned()),
        ] {
            c.insert_json5(k, &v).expect("valid option");
        }
        c
    }

    /// More tokens than any bounded reply channel Zenoh would pick holds, declared by a
    /// client of the world's router: the world reads them all, and does not hang (the
    /// wait is bounded from outside, on another thread, since a hang inside the query
    /// blocks the very thread that polls it).
    #[test]
    fn the_world_reads_more_agent_tokens_than_a_bounded_channel_holds() {
        const AGENTS: u32 = 600;
        let (done_tx, done_rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()
                .expect("runtime");
            let read = rt.block_on(async {
                let port = std::net::TcpListener::bind("127.0.0.1:0")
                    .and_then(|l| l.local_addr())
                    .expect("a free port")
                    .port();
                let endpoint = format!("tcp/127.0.0.1:{port}");
                let keys = Keys::new(&RunName::new("tokens").expect("valid run"));
                let world = zenoh::open(config("router", "listen/endpoints", &endpoint))
                    .await
                    .expect("router session");
                let agents = zenoh::open(config("client", "connect/endpoints", &endpoint))
                    .await
                    .expect("client session");
                let mut held = Vec::new();
                for id in 0..AGENTS {
                    held.push(
                        agents
                            .liveliness()
                            .declare_token(keys.alive_agent(id, 7))
                            .await
                            .expect("token"),
                    );
                }
                // Each token reaches the router's table on its own: wait until all have.
                let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
                loop {
                    let read = agent_tokens(&world, &keys, Duration::from_secs(10))
                        .await
                        .expect("query sent");
                    let complete = read.as_ref().is_some_and(|t| t.len() == AGENTS as usize);
                    if complete || tokio::time::Instant::now() > deadline {
                        break read;
                    }
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            });
            let _ = done_tx.send(read);
        });
        let read = done_rx
            .recv_timeout(Duration::from_secs(120))
            .expect("the liveliness read finished (it hangs with a bounded reply channel)")
            .expect("the read completed within its timeout");
        assert_eq!(read.len(), AGENTS as usize, "every robot's token is read");
        assert!(read
            .values()
            .all(|instances| instances == &BTreeSet::from([7])));
    }
}
