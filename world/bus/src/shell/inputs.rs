//! What the world listens on: its liveliness token, the command subscriber, the agents' and
//! the monitor's liveliness, and the join, state, event-log and fault queryables. Each one
//! is declared through `nodswarm_bus::Inbox` and only turns what arrives into an `Input`;
//! nothing here looks at the world or decides anything.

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
    LogQuery(Query),
    Fault(Query),
    AgentToken { id: u32, alive: bool },
    MonitorToken { alive: bool },
}

/// The world's declarations, alive as long as this is. Fields drop in order: the
/// queryables, the subscribers, and the world's liveliness token last.
pub(super) struct Declared {
    _queryables: Vec<Queryable<()>>,
    _subscribers: Vec<Subscriber<()>>,
    _token: LivelinessToken,
}

/// Declares the world's liveliness token and everything that feeds `inbox`.
pub(super) async fn declare(
    session: &Session,
    keys: &Keys,
    inbox: &Inbox<Input>,
) -> Result<Declared, WorldError> {
    let token = session
        .liveliness()
        .declare_token(keys.alive_world())
        .await
        .map_err(zenoh_err("declare the world's liveliness token"))?;

    let commands = inbox
        .subscribe(
            session,
            keys.commands_all(),
            "subscribe to commands",
            |sample| {
                Some(
                    match codec::decode::<Command>(&sample.payload().to_bytes()) {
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
                let id = agent_keys.agent_id_of(sample.key_expr().as_str())?;
                let alive = sample.kind() == SampleKind::Put;
                Some(Input::AgentToken { id, alive })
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
    Ok(Declared {
        _queryables: queryables,
        _subscribers: vec![monitor_token, agent_tokens, commands],
        _token: token,
    })
}
