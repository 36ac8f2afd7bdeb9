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
