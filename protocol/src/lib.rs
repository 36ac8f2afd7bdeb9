//! The wire contract shared by the world, the agents and the monitor: key expressions,
//! message types and the codec. No Zenoh session code and no I/O live here.

pub mod codec;
pub mod keys;
pub mod messages;

pub use codec::{decode, encode, CodecError, WireMessage, PROTOCOL_VERSION};
pub use messages::*;
