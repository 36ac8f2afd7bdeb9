//! Many agents in one process: one `shell::run` per robot, each its own tokio task on the
//! caller's runtime, all on one Zenoh session. The session is all they share: each agent
//! draws its own instance and claim, declares its own liveliness token, subscriber and
//! publishers, asks for its own join and keeps its own core and state file, exactly as
//! it would alone in a process. One agent's failure ends no other, except an opinion that
//! diverged (the scenario's failure, not the agent's); the host ends when every agent has
//! ended and reports each one's outcome. It holds no agent state itself.

use std::collections::HashMap;
use std::ops::Range;

use tokio::task::JoinSet;
use tokio_util::sync::CancellationToken;
use zenoh::Session;

use crate::shell::{self, AgentError, AgentExit, AgentOptions};

/// How one hosted agent ended: its own exit or error, or a panic of its task.
#[derive(Debug)]
pub enum Outcome {
    Ended(AgentExit),
    Failed(AgentError),
    /// The agent's task panicked or was cancelled; the message says which.
    Aborted(String),
}

/// Runs agents `ids` on `session` until each has ended (the world finished the run, or
/// `shutdown` fired, or it failed); their outcomes in id order. `options(id)` gives each
/// agent its options.
pub async fn run_all(
    session: &Session,
    ids: Range<u32>,
    options: impl Fn(u32) -> AgentOptions,
    shutdown: &CancellationToken,
) -> Vec<(u32, Outcome)> {
    let mut tasks = JoinSet::new();
    let mut of_task = HashMap::with_capacity(ids.len());
    // Ends the others when one agent's opinion diverged: the scenario drives every
    // agent's model out of its domain, and the run has failed (`sim` stops there too).
    let stop = shutdown.child_token();
    for id in ids.clone() {
        let (session, opts, shutdown) = (session.clone(), options(id), stop.clone());
        let handle = tasks.spawn(async move { shell::run(session, opts, shutdown).await });
        of_task.insert(handle.id(), id);
    }
    let mut ended: Vec<(u32, Outcome)> = Vec::with_capacity(ids.len());
    while let Some(joined) = tasks.join_next_with_id().await {
        let (task, outcome) = match joined {
            Ok((task, Ok(exit))) => (task, Outcome::Ended(exit)),
            Ok((task, Err(e))) => {
                if matches!(e, AgentError::Diverged { .. }) {
                    stop.cancel();
                }
                (task, Outcome::Failed(e))
            }
            Err(e) => (e.id(), Outcome::Aborted(e.to_string())),
        };
        if let Some(&id) = of_task.get(&task) {
            ended.push((id, outcome));
        }
    }
    ended.sort_by_key(|(id, _)| *id);
    ended
}
