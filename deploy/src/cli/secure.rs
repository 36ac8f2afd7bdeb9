//! Flags of `nodswarm secure ...`: what clap parses, nothing else; `secure.rs` checks
//! and runs them.

use std::path::PathBuf;

use clap::{Args, Subcommand};

#[derive(Subcommand, Debug)]
pub enum SecureCommand {
    /// Generate certificates, users and access-control rules for a swarm of N agents.
    Init(InitArgs),
}

#[derive(Args, Debug)]
pub struct InitArgs {
    /// Number of agent users (agent-0 .. agent-(N-1)).
    #[arg(long, value_name = "N")]
    pub agents: u32,
    /// Folder to write (created; refused if it already holds a configuration).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Extra DNS name or IP address the router's certificate is valid for (repeatable).
    #[arg(long = "host", value_name = "NAME")]
    pub hosts: Vec<String>,
}
