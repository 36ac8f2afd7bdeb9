//! The wire contract shared by the world, the agents and the monitor: key expressions,
//! message types, the codec, the snapshot frame every role saves its state in, and the
//! kinds of input a role drops. No Zenoh session code lives here, and without the `shell`
//! feature nothing here opens a file or reads a clock: the cores depend on this crate that
//! way, the processes' shells with `shell` (snapshot files, wall clock, random tokens).

pub mod codec;
pub mod drops;
pub mod keys;
pub mod messages;
#[cfg(feature = "shell")]
pub mod slots;
pub mod snapshot;
#[cfg(feature = "shell")]
pub mod wall;

pub use codec::{decode, encode, CodecError, WireMessage, PROTOCOL_VERSION};
pub use drops::{DropCounter, DropKind};
pub use messages::*;
