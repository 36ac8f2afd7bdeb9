//! The files that hold snapshot frames (feature `shell`, for the processes' shells only): a
//! value saved again and again, every tick or step, in two files rewritten in turn. A
//! process kill can tear only the file being written; a power loss can lose the latest
//! saves unless `durable` asked for fsync; a torn or foreign file is reported with its
//! path, never read as a wrong value.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use serde::{de::DeserializeOwned, Serialize};

use crate::snapshot::{from_bytes, to_bytes, SnapshotKind, MAX_SNAPSHOT_BYTES};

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

/// A value saved again and again (every tick or step): two files, `STEM-a.snap` and
/// `STEM-b.snap`, rewritten in place in turn, each frame holding a commit number with the
/// value. A torn write can only spoil the file being written; reading takes the intact
/// frames, newest first. No file is created or renamed per save, which costs more than
/// the save itself at one per tick.
#[derive(Debug)]
pub struct Slots {
    paths: [PathBuf; 2],
    files: [std::fs::File; 2],
    kind: SnapshotKind,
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
        kind: SnapshotKind,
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
        kind: SnapshotKind,
    ) -> (Vec<(u64, T)>, Vec<String>) {
        let mut intact = Vec::new();
        let mut damaged = Vec::new();
        for path in Self::paths(dir, stem) {
            let too_long = std::fs::metadata(&path).is_ok_and(|m| m.len() > MAX_SNAPSHOT_BYTES);
            if too_long {
                damaged.push(format!(
                    "{}: longer than {MAX_SNAPSHOT_BYTES} bytes",
                    path.display()
                ));
                continue;
            }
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
    fn slots_keep_the_newest_intact_value() {
        let dir = std::env::temp_dir().join(format!("nodswarm-slots-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let mut slots = Slots::open(&dir, "v", SnapshotKind::AgentState, 0, false).expect("open");
        for v in [10u32, 11, 12] {
            slots.save(&v).expect("save");
        }
        let (intact, damaged) = Slots::load::<u32>(&dir, "v", SnapshotKind::AgentState);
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
        let (intact, damaged) = Slots::load::<u32>(&dir, "v", SnapshotKind::AgentState);
        assert_eq!(intact, vec![(1, 11)]);
        assert_eq!(damaged.len(), 1);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_oversized_or_missing_slot_is_never_read() {
        let dir = std::env::temp_dir().join(format!("nodswarm-slots-big-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        // Nothing saved yet: nothing intact, nothing damaged.
        let (intact, damaged) = Slots::load::<u32>(&dir, "v", SnapshotKind::AgentState);
        assert!(intact.is_empty() && damaged.is_empty());
        let mut slots = Slots::open(&dir, "v", SnapshotKind::AgentState, 0, false).expect("open");
        slots.save(&10u32).expect("save");
        // A file claiming more than the limit (sparse: no disk is used) is damage, and the
        // reader never allocates for it.
        let b = &Slots::paths(&dir, "v")[1];
        std::fs::OpenOptions::new()
            .write(true)
            .open(b)
            .expect("b")
            .set_len(MAX_SNAPSHOT_BYTES + 1)
            .expect("grow");
        let (intact, damaged) = Slots::load::<u32>(&dir, "v", SnapshotKind::AgentState);
        assert_eq!(intact, vec![(0, 10)]);
        assert_eq!(damaged.len(), 1, "{damaged:?}");
        assert!(damaged[0].contains("longer than"), "{damaged:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
