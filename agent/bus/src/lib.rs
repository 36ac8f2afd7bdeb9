//! The agent process: joins the world, then turns each observation into one command with
//! the pure decision core (`nodswarm-agent-core`), over Zenoh (`shell`); one process may
//! host many agents, each its own task on one session (`host`).

pub mod host;
pub mod shell;
