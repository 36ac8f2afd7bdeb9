//! The wire contract shared by the world, the agents and the monitor: key expressions,
//! message types and the codec, and the snapshot frame every role saves its state in. No
//! Zenoh session code lives here; the only I/O is `snapshot`'s save and load of a file.

pub mod codec;
pub mod keys;
pub mod messages;
pub mod snapshot;

pub use codec::{decode, encode, CodecError, WireMessage, PROTOCOL_VERSION};
pub use messages::*;

/// Counts dropped inputs by kind and says when a kind is seen for the first time, so that
/// shells log each kind of bad input once and count every occurrence.
#[derive(Debug, Default, Clone)]
pub struct DropCounter {
    counts: std::collections::BTreeMap<&'static str, u64>,
}

impl DropCounter {
    /// Records one drop of `kind`; true the first time this kind is seen.
    pub fn record(&mut self, kind: &'static str) -> bool {
        let n = self.counts.entry(kind).or_insert(0);
        *n += 1;
        *n == 1
    }

    pub fn get(&self, kind: &str) -> u64 {
        self.counts.get(kind).copied().unwrap_or(0)
    }

    pub fn iter(&self) -> impl Iterator<Item = (&'static str, u64)> + '_ {
        self.counts.iter().map(|(k, v)| (*k, *v))
    }
}
