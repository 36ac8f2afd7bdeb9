//! Snapshot frames: a value in a frame that says what it is and whether it arrived intact:
//! `MAGIC "NSS" | version u16 LE | kind u8 | body length u64 LE | CRC-32 of body u32 LE | body`.
//! Pure bytes in, bytes out; the files that hold frames are `crate::slots` (feature `shell`),
//! so that a core can depend on this crate without being able to open a file.

use serde::{de::DeserializeOwned, Serialize};

/// What a snapshot holds: the kind byte of its frame, so that one role's file can never be
/// read as another's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum SnapshotKind {
    /// The world's checkpoint (`World` with its commit number).
    WorldCheckpoint = 1,
    /// The monitor's aggregate.
    Monitor = 2,
    /// One agent's decision state.
    AgentState = 3,
}

impl SnapshotKind {
    fn byte(self) -> u8 {
        self as u8
    }
}

const MAGIC: [u8; 3] = *b"NSS";
const VERSION: u16 = 1;
const HEADER_LEN: usize = 3 + 2 + 1 + 8 + 4;
/// Snapshots larger than this are refused when read (a corrupt length cannot make the
/// reader allocate without bound).
pub const MAX_SNAPSHOT_BYTES: u64 = 1 << 30;

fn config() -> impl bincode::config::Config {
    bincode::config::standard()
}

/// The bytes of a snapshot of `value` of kind `kind`.
pub fn to_bytes<T: Serialize>(kind: SnapshotKind, value: &T) -> Vec<u8> {
    let body =
        bincode::serde::encode_to_vec(value, config()).expect("in-memory state always serializes");
    let mut out = Vec::with_capacity(HEADER_LEN + body.len());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.push(kind.byte());
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(&body).to_le_bytes());
    out.extend_from_slice(&body);
    out
}

/// The value in snapshot `bytes` of kind `kind`; `Err(reason)` if anything is off.
pub fn from_bytes<T: DeserializeOwned>(kind: SnapshotKind, bytes: &[u8]) -> Result<T, String> {
    if bytes.len() < HEADER_LEN {
        return Err(format!("{} bytes, shorter than the header", bytes.len()));
    }
    if bytes[..3] != MAGIC {
        return Err("bad magic".into());
    }
    let version = u16::from_le_bytes([bytes[3], bytes[4]]);
    if version != VERSION {
        return Err(format!("format version {version}, expected {VERSION}"));
    }
    if bytes[5] != kind.byte() {
        return Err(format!("kind {}, expected {}", bytes[5], kind.byte()));
    }
    let len = u64::from_le_bytes(bytes[6..14].try_into().expect("8 bytes"));
    let crc = u32::from_le_bytes(bytes[14..18].try_into().expect("4 bytes"));
    let body = &bytes[HEADER_LEN..];
    if len != body.len() as u64 {
        return Err(format!(
            "body of {} bytes, header says {len} (torn write?)",
            body.len()
        ));
    }
    if crc32fast::hash(body) != crc {
        return Err("checksum mismatch (corrupt)".into());
    }
    let (value, used) = bincode::serde::decode_from_slice(body, config())
        .map_err(|e| format!("undecodable body: {e}"))?;
    if used != body.len() {
        return Err(format!("{} trailing bytes", body.len() - used));
    }
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_snapshot_round_trips_and_damage_is_detected() {
        let value = (7u64, vec![1.5f64, -2.0], "x".to_owned());
        let mut bytes = to_bytes(SnapshotKind::AgentState, &value);
        let back: (u64, Vec<f64>, String) =
            from_bytes(SnapshotKind::AgentState, &bytes).expect("decodes");
        assert_eq!(back, value);
        // Wrong kind, torn tail and a flipped bit are refused with a reason.
        assert!(from_bytes::<(u64, Vec<f64>, String)>(SnapshotKind::Monitor, &bytes).is_err());
        let torn = from_bytes::<(u64, Vec<f64>, String)>(
            SnapshotKind::AgentState,
            &bytes[..bytes.len() - 1],
        )
        .expect_err("damaged accepted");
        assert!(torn.contains("torn"), "{torn}");
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
        let bad = from_bytes::<(u64, Vec<f64>, String)>(SnapshotKind::AgentState, &bytes)
            .expect_err("damaged accepted");
        assert!(bad.contains("checksum"), "{bad}");
    }
}
