//! The agent process: joins the world, then turns each observation into one command with
//! the pure decision core (`nodswarm-agent-core`), over Zenoh (`shell`).

pub mod shell;
