//! Snapshot frames: a value in a frame that says what it is and whether it arrived intact:
//! `MAGIC "NSS" | version u16 LE | kind u8 | body length u64 LE | CRC-32 of body u32 LE | body`.
//! `save` writes one whole and atomically (temporary file, then rename): the monitor's
//! snapshot and the agents' saved state. The world's checkpoints use the same frame but
//! rewrite two files in place (`nodswarm_world::persist`), which is cheaper per tick. A
//! process kill cannot leave a torn `save`d file (rename is atomic); a power loss can lose
//! the latest ones unless `durable` asked for fsync; a torn or foreign file is an error
//! naming the path, never a wrong value.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use serde::{de::DeserializeOwned, Serialize};

const MAGIC: [u8; 3] = *b"NSS";
const VERSION: u16 = 1;
const HEADER_LEN: usize = 3 + 2 + 1 + 8 + 4;
/// Snapshots larger than this are refused when read (a corrupt length cannot make the
/// reader allocate without bound).
pub const MAX_SNAPSHOT_BYTES: u64 = 1 << 30;

#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    #[error("cannot {what} {path}: {source}")]
    Io {
        what: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not a snapshot of a {expected}: {reason}")]
    Invalid {
        path: PathBuf,
        expected: &'static str,
        reason: String,
    },
}

fn config() -> impl bincode::config::Config {
    bincode::config::standard()
}

/// The bytes of a snapshot of `value` with kind byte `kind`.
pub fn to_bytes<T: Serialize>(kind: u8, value: &T) -> Vec<u8> {
    let body =
        bincode::serde::encode_to_vec(value, config()).expect("in-memory state always serializes");
    let mut out = Vec::with_capacity(HEADER_LEN + body.len());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.push(kind);
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(&body).to_le_bytes());
    out.extend_from_slice(&body);
    out
}

/// The value in snapshot `bytes` of kind `kind`; `Err(reason)` if anything is off.
pub fn from_bytes<T: DeserializeOwned>(kind: u8, bytes: &[u8]) -> Result<T, String> {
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
    if bytes[5] != kind {
        return Err(format!("kind {}, expected {kind}", bytes[5]));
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

/// Writes `value` to `path` atomically. With `durable`, the file and its folder are
/// fsynced before this returns, so the snapshot survives a power loss too.
pub fn save<T: Serialize>(
    path: &Path,
    kind: u8,
    value: &T,
    durable: bool,
) -> Result<(), SnapshotError> {
    let io = |what: &'static str, path: &Path| {
        let path = path.to_owned();
        move |source| SnapshotError::Io { what, path, source }
    };
    let tmp = path.with_extension("tmp");
    let mut f = std::fs::File::create(&tmp).map_err(io("create", &tmp))?;
    f.write_all(&to_bytes(kind, value))
        .map_err(io("write", &tmp))?;
    if durable {
        f.sync_all().map_err(io("fsync", &tmp))?;
    }
    drop(f);
    std::fs::rename(&tmp, path).map_err(io("rename into", path))?;
    if durable {
        if let Some(dir) = path.parent() {
            let d = std::fs::File::open(dir).map_err(io("open", dir))?;
            d.sync_all().map_err(io("fsync", dir))?;
        }
    }
    Ok(())
}

/// Reads the snapshot at `path`; `Ok(None)` if there is none.
pub fn load<T: DeserializeOwned>(
    path: &Path,
    kind: u8,
    expected: &'static str,
) -> Result<Option<T>, SnapshotError> {
    let meta = match std::fs::metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => {
            return Err(SnapshotError::Io {
                what: "read",
                path: path.to_owned(),
                source,
            })
        }
    };
    if meta.len() > MAX_SNAPSHOT_BYTES {
        return Err(SnapshotError::Invalid {
            path: path.to_owned(),
            expected,
            reason: format!("{} bytes, more than the limit", meta.len()),
        });
    }
    let bytes = std::fs::read(path).map_err(|source| SnapshotError::Io {
        what: "read",
        path: path.to_owned(),
        source,
    })?;
    from_bytes(kind, &bytes)
        .map(Some)
        .map_err(|reason| SnapshotError::Invalid {
            path: path.to_owned(),
            expected,
            reason,
        })
}

/// A value saved again and again (every tick or step): two files, `STEM-a.snap` and
/// `STEM-b.snap`, rewritten in place in turn, each frame holding a commit number with the
/// value. A torn write can only spoil the file being written; reading takes the intact
/// frames, newest first. No file is created or renamed per save, which costs more than
/// the save itself at one per tick.
#[derive(Debug)]
pub struct Slots {
    paths: [PathBuf; 2],
    files: [std::fs::File; 2],
    kind: u8,
    commits: u64,
    durable: bool,
}

impl Slots {
    pub fn paths(dir: &Path, stem: &str) -> [PathBuf; 2] {
        [
            dir.join(format!("{stem}-a.snap")),
            dir.join(format!("{stem}-b.snap")),
        ]
    }

    /// Opens (creating if missing) the two files; the next save gets commit `next_commit`.
    pub fn open(
        dir: &Path,
        stem: &str,
        kind: u8,
        next_commit: u64,
        durable: bool,
    ) -> Result<Self, SnapshotError> {
        let paths = Self::paths(dir, stem);
        let open = |path: &Path| {
            std::fs::OpenOptions::new()
                .create(true)
                .truncate(false)
                .read(true)
                .write(true)
                .open(path)
                .map_err(|source| SnapshotError::Io {
                    what: "open",
                    path: path.to_owned(),
                    source,
                })
        };
        let files = [open(&paths[0])?, open(&paths[1])?];
        Ok(Self {
            paths,
            files,
            kind,
            commits: next_commit,
            durable,
        })
    }

    /// Saves `value` as the next commit.
    pub fn save<T: Serialize>(&mut self, value: &T) -> Result<(), SnapshotError> {
        use std::io::Seek as _;
        let slot = (self.commits % 2) as usize;
        let bytes = to_bytes(self.kind, &(self.commits, value));
        let path = &self.paths[slot];
        let io = |what: &'static str| {
            let path = path.clone();
            move |source| SnapshotError::Io { what, path, source }
        };
        let f = &mut self.files[slot];
        f.seek(std::io::SeekFrom::Start(0)).map_err(io("seek"))?;
        f.write_all(&bytes).map_err(io("write"))?;
        f.set_len(bytes.len() as u64).map_err(io("truncate"))?;
        if self.durable {
            f.sync_data().map_err(io("fsync"))?;
        }
        self.commits += 1;
        Ok(())
    }

    /// Whether either file holds anything.
    pub fn exist(dir: &Path, stem: &str) -> bool {
        Self::paths(dir, stem)
            .iter()
            .any(|p| std::fs::metadata(p).is_ok_and(|m| m.len() > 0))
    }

    /// The intact saved values with their commit numbers, newest first, and a description
    /// of each damaged file (empty or missing files are neither).
    pub fn load<T: DeserializeOwned>(
        dir: &Path,
        stem: &str,
        kind: u8,
    ) -> (Vec<(u64, T)>, Vec<String>) {
        let mut intact = Vec::new();
        let mut damaged = Vec::new();
        for path in Self::paths(dir, stem) {
            let Ok(bytes) = std::fs::read(&path) else {
                continue;
            };
            if bytes.is_empty() {
                continue;
            }
            match from_bytes::<(u64, T)>(kind, &bytes) {
                Ok(v) => intact.push(v),
                Err(reason) => damaged.push(format!("{}: {reason}", path.display())),
            }
        }
        intact.sort_by_key(|(commit, _)| std::cmp::Reverse(*commit));
        (intact, damaged)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_snapshot_round_trips_and_damage_is_detected() {
        let dir = std::env::temp_dir().join(format!("nodswarm-snap-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("v.snap");
        let value = (7u64, vec![1.5f64, -2.0], "x".to_owned());
        save(&path, 3, &value, true).expect("saved");
        let back: Option<(u64, Vec<f64>, String)> = load(&path, 3, "test value").expect("loads");
        assert_eq!(back, Some(value.clone()));
        // Wrong kind, torn tail and a flipped bit are refused with a reason.
        assert!(load::<(u64, Vec<f64>, String)>(&path, 4, "test value").is_err());
        let mut bytes = std::fs::read(&path).expect("read");
        std::fs::write(&path, &bytes[..bytes.len() - 1]).expect("write");
        let torn =
            load::<(u64, Vec<f64>, String)>(&path, 3, "test value").expect_err("damaged accepted");
        assert!(torn.to_string().contains("torn"), "{torn}");
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
        std::fs::write(&path, &bytes).expect("write");
        let bad =
            load::<(u64, Vec<f64>, String)>(&path, 3, "test value").expect_err("damaged accepted");
        assert!(bad.to_string().contains("checksum"), "{bad}");
        assert!(load::<u8>(&dir.join("missing"), 3, "test value")
            .expect("ok")
            .is_none());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn slots_keep_the_newest_intact_value() {
        let dir = std::env::temp_dir().join(format!("nodswarm-slots-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let mut slots = Slots::open(&dir, "v", 7, 0, false).expect("open");
        for v in [10u32, 11, 12] {
            slots.save(&v).expect("save");
        }
        let (intact, damaged) = Slots::load::<u32>(&dir, "v", 7);
        assert_eq!(intact, vec![(2, 12), (1, 11)]);
        assert!(damaged.is_empty());
        // Tear the newest (commit 2, in the a file): the older one is what remains.
        let a = &Slots::paths(&dir, "v")[0];
        let len = std::fs::metadata(a).expect("a").len();
        std::fs::OpenOptions::new()
            .write(true)
            .open(a)
            .expect("a")
            .set_len(len - 1)
            .expect("tear");
        let (intact, damaged) = Slots::load::<u32>(&dir, "v", 7);
        assert_eq!(intact, vec![(1, 11)]);
        assert_eq!(damaged.len(), 1);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
