//! The wire contract shared by the world, the agents and the monitor: key expressions,
//! message types, the codec, the snapshot frame every role saves its state in, and the
//! kinds of input a role drops. No Zenoh session code lives here, and without the `fs`
//! feature nothing here opens a file: the cores depend on this crate that way.

pub mod codec;
pub mod drops;
pub mod keys;
pub mod messages;
#[cfg(feature = "fs")]
pub mod slots;
pub mod snapshot;

pub use codec::{decode, encode, CodecError, WireMessage, PROTOCOL_VERSION};
pub use drops::{DropCounter, DropKind};
pub use messages::*;
