//! The world's durable state, so that a killed world can be restarted where it stopped:
//! an append-only event log (`events.log`) and a checkpoint of the whole `World` after the
//! last commit. Checkpoints alternate between two files (`world-a.snap`, `world-b.snap`,
//! `slots::Slots`), rewritten in place: each carries a commit number and a checksum, so
//! a torn write can only spoil the file being written, and resuming takes the newest
//! intact one the log can back. (In-place writes avoid a file creation and a rename per
//! tick, which cost more than the tick itself.) The shell commits after every tick and
//! after every other change that emits events, and publishes events only once they are
//! committed: whatever a listener has seen, a resumed world has too.
//!
//! The log begins with a header naming the run (`World::run_id`), and a checkpoint is
//! resumed only beside the log of its own run that holds every event it covers: another
//! run's checkpoint, or a log cut below it, is an error, never a log rewritten to fit.
//!
//! Order within a commit: the new events are appended to the log first, then the
//! checkpoint (which records how many events it covers) replaces the old one. A kill
//! between the two leaves log entries beyond the checkpoint; resuming drops them, and the
//! resumed world logs them again under the same seqs (they were never published).
//!
//! Without `durable` nothing is fsynced: a process kill loses nothing (the kernel holds the
//! written pages), a power loss can lose the last few seconds of commits.
//!
//! This crate owns the folder's files and nothing else: it knows no Zenoh and no async
//! runtime (`.ci/run` checks it), and when to commit is the world shell's choice.

use std::fs::{File, OpenOptions};
use std::io::{Read as _, Seek as _, SeekFrom, Write as _};
use std::path::{Path, PathBuf};

use nodswarm_protocol::slots::{Slots, SnapshotError};
use nodswarm_protocol::snapshot::SnapshotKind;
use nodswarm_protocol::{codec, WorldEvent};
use serde::{Deserialize, Serialize};

use nodswarm_world_core::World;

const CHECKPOINT_STEM: &str = "world";
const LOG: &str = "events.log";
/// The log's first bytes, followed by the run id (u64, little-endian).
const LOG_MAGIC: &[u8; 8] = b"NSWLOG01";
const LOG_HEADER_BYTES: usize = 16;
const CHECKPOINT_KIND: SnapshotKind = SnapshotKind::WorldCheckpoint;
/// An event frame larger than this is corruption, not an event.
const MAX_EVENT_BYTES: u32 = 16 << 20;

#[derive(Debug, thiserror::Error)]
pub enum PersistError {
    #[error("cannot {what} {path}: {source}")]
    Io {
        what: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Snapshot(#[from] SnapshotError),
    #[error("{0} already holds a world's state: resume it (--resume) or choose another folder")]
    NotEmpty(PathBuf),
    #[error("{0} is not a world's event log: it does not begin with the log's header")]
    NotALog(PathBuf),
    #[error(
        "{dir}: its checkpoint is of run {checkpoint:016x} but its {LOG} of run {log:016x}: \
         they are not one run's state"
    )]
    OtherRun {
        dir: PathBuf,
        checkpoint: u64,
        log: u64,
    },
    #[error("{0} holds no intact world checkpoint (world-a.snap or world-b.snap) to resume from")]
    NothingToResume(PathBuf),
    #[error(
        "{path}: the checkpoint covers {want} events but the log holds only {have} intact ones"
    )]
    ShortLog { path: PathBuf, want: u64, have: u64 },
}

fn io(what: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> PersistError {
    let path = path.to_owned();
    move |source| PersistError::Io { what, path, source }
}

#[derive(Serialize, Deserialize)]
struct Checkpoint {
    world: World,
}

#[derive(Debug)]
struct Disk {
    dir: PathBuf,
    log: File,
    checkpoints: Slots,
    durable: bool,
}

/// Whether `dir` holds a checkpoint (intact or not).
pub fn has_checkpoint(dir: &Path) -> bool {
    Slots::exist(dir, CHECKPOINT_STEM)
}

/// Whether `dir` holds any of a world's state: a checkpoint (intact or not) or an event
/// log with anything in it.
pub fn holds_state(dir: &Path) -> bool {
    has_checkpoint(dir) || std::fs::metadata(dir.join(LOG)).is_ok_and(|m| m.len() > 0)
}

/// The log's header for the run `run_id`.
fn log_header(run_id: u64) -> [u8; LOG_HEADER_BYTES] {
    let mut h = [0; LOG_HEADER_BYTES];
    h[..8].copy_from_slice(LOG_MAGIC);
    h[8..].copy_from_slice(&run_id.to_le_bytes());
    h
}

/// The event log, in memory (for listeners that ask for what they missed) and, with a
/// state folder, on disk with the checkpoint.
#[derive(Debug, Default)]
pub struct Store {
    events: Vec<WorldEvent>,
    disk: Option<Disk>,
}

impl Store {
    /// A log in memory only: the world cannot be resumed.
    pub fn in_memory() -> Self {
        Self::default()
    }

    /// A fresh state folder for the new run `run_id` (created if missing; refused if it
    /// holds a checkpoint or an event log already, which a new run would destroy).
    pub fn create(dir: &Path, durable: bool, run_id: u64) -> Result<Self, PersistError> {
        std::fs::create_dir_all(dir).map_err(io("create", dir))?;
        if holds_state(dir) {
            return Err(PersistError::NotEmpty(dir.to_owned()));
        }
        let log_path = dir.join(LOG);
        let mut log = File::create(&log_path).map_err(io("create", &log_path))?;
        log.write_all(&log_header(run_id))
            .map_err(io("write", &log_path))?;
        if durable {
            log.sync_data().map_err(io("fsync", &log_path))?;
        }
        Ok(Self {
            events: Vec::new(),
            disk: Some(Disk {
                dir: dir.to_owned(),
                log,
                checkpoints: Slots::open(dir, CHECKPOINT_STEM, CHECKPOINT_KIND, 0, durable)?,
                durable,
            }),
        })
    }

    /// The world and its event log as of the last commit in `dir`.
    pub fn resume(dir: &Path, durable: bool) -> Result<(World, Self), PersistError> {
        // The intact checkpoints, newest first.
        let (intact, damaged) = Slots::load::<Checkpoint>(dir, CHECKPOINT_STEM, CHECKPOINT_KIND);
        if intact.is_empty() {
            if !damaged.is_empty() {
                return Err(PersistError::Snapshot(SnapshotError::Invalid {
                    path: dir.to_owned(),
                    expected: "world checkpoint",
                    reason: damaged.join("; "),
                }));
            }
            return Err(PersistError::NothingToResume(dir.to_owned()));
        }
        let log_path = dir.join(LOG);
        let mut log = OpenOptions::new()
            .read(true)
            .write(true)
            .open(&log_path)
            .map_err(io("open", &log_path))?;
        let mut bytes = Vec::new();
        log.read_to_end(&mut bytes).map_err(io("read", &log_path))?;
        if bytes.len() < LOG_HEADER_BYTES || &bytes[..8] != LOG_MAGIC {
            return Err(PersistError::NotALog(log_path));
        }
        let log_run = u64::from_le_bytes(bytes[8..LOG_HEADER_BYTES].try_into().expect("8 bytes"));
        let bytes = &bytes[LOG_HEADER_BYTES..];
        // Every checkpoint here must be of the log's run; a newer one of another run could
        // otherwise be passed over for an older one, and one alone would rewrite the log.
        if let Some((_, cp)) = intact.iter().find(|(_, cp)| cp.world.run_id() != log_run) {
            return Err(PersistError::OtherRun {
                dir: dir.to_owned(),
                checkpoint: cp.world.run_id(),
                log: log_run,
            });
        }
        let (all, _) = read_frames(bytes, u64::MAX);
        // The newest checkpoint whose events the log holds intact (after a power loss the
        // newest checkpoint can be on disk while the log's tail is not).
        let have = all.len() as u64;
        let oldest_wants = intact.last().map_or(0, |(_, cp)| cp.world.events_logged());
        let Some((commit, cp)) = intact
            .into_iter()
            .find(|(_, cp)| cp.world.events_logged() <= have)
        else {
            return Err(PersistError::ShortLog {
                path: log_path,
                want: oldest_wants,
                have,
            });
        };
        let want = cp.world.events_logged();
        let (events, used) = read_frames(bytes, want);
        // Entries past the checkpoint were never published: drop them.
        log.set_len((LOG_HEADER_BYTES + used) as u64)
            .map_err(io("truncate", &log_path))?;
        log.seek(SeekFrom::End(0)).map_err(io("seek", &log_path))?;
        Ok((
            cp.world,
            Self {
                events,
                disk: Some(Disk {
                    dir: dir.to_owned(),
                    log,
                    checkpoints: Slots::open(
                        dir,
                        CHECKPOINT_STEM,
                        CHECKPOINT_KIND,
                        commit + 1,
                        durable,
                    )?,
                    durable,
                }),
            },
        ))
    }

    /// Records `new` (the events emitted since the last commit, in seq order) and the
    /// world as it is now.
    pub fn commit(&mut self, world: &World, new: &[WorldEvent]) -> Result<(), PersistError> {
        if let Some(d) = &mut self.disk {
            if !new.is_empty() {
                let mut buf = Vec::new();
                for e in new {
                    push_frame(&mut buf, e);
                }
                let path = d.dir.join(LOG);
                d.log.write_all(&buf).map_err(io("append to", &path))?;
                if d.durable {
                    d.log.sync_data().map_err(io("fsync", &path))?;
                }
            }
            d.checkpoints.save(&CheckpointRef { world })?;
        }
        self.events.extend_from_slice(new);
        Ok(())
    }

    /// Events from `from` on, at most `max` of them.
    pub fn since(&self, from: u64, max: usize) -> &[WorldEvent] {
        let start = (from as usize).min(self.events.len());
        let end = start.saturating_add(max).min(self.events.len());
        &self.events[start..end]
    }

    /// Whether the end of the run is logged (a world resumed after it had finished must
    /// not log the end twice).
    pub fn has_finished(&self) -> bool {
        self.events
            .iter()
            .rev()
            .any(|e| matches!(e.kind, nodswarm_protocol::EventKind::Finished))
    }

    /// The seq of the fault event logged for report `id`, if any.
    pub fn fault_seq(&self, id: u64) -> Option<u64> {
        self.events.iter().rev().find_map(|e| match e.kind {
            nodswarm_protocol::EventKind::Fault { id: f, .. } if f == id => Some(e.seq),
            _ => None,
        })
    }

    pub fn len(&self) -> u64 {
        self.events.len() as u64
    }

    /// The state folder, unless the store is in memory only.
    pub fn dir(&self) -> Option<&Path> {
        self.disk.as_ref().map(|d| d.dir.as_path())
    }

    /// Whether every commit is fsynced (`durable`).
    pub fn is_durable(&self) -> bool {
        self.disk.as_ref().is_some_and(|d| d.durable)
    }

    pub fn is_empty(&self) -> bool {
        self.events.is_empty()
    }
}

/// Serializes like `Checkpoint` without cloning the world.
#[derive(Serialize)]
struct CheckpointRef<'a> {
    world: &'a World,
}

/// Appends `event` to `buf` as one log frame (`push_frame_bytes`).
fn push_frame(buf: &mut Vec<u8>, event: &WorldEvent) {
    let body = codec::encode(event).expect("events always encode");
    push_frame_bytes(buf, &body);
}

/// Appends `body` to `buf` as one frame of an append-only file (the event log, the state
/// ring's files): length, CRC-32 of the body, body.
pub fn push_frame_bytes(buf: &mut Vec<u8>, body: &[u8]) {
    buf.extend_from_slice(&(body.len() as u32).to_le_bytes());
    buf.extend_from_slice(&crc32fast::hash(body).to_le_bytes());
    buf.extend_from_slice(body);
}

/// The intact frames from the start of `bytes`, bodies of at most `max_len` bytes: each
/// body with the offset just past its frame. A torn, oversized or corrupt frame ends them.
pub fn intact_frames(bytes: &[u8], max_len: u32) -> impl Iterator<Item = (&[u8], usize)> {
    let mut at = 0usize;
    std::iter::from_fn(move || {
        let head = bytes.get(at..at.checked_add(8)?)?;
        let len = u32::from_le_bytes(head[..4].try_into().expect("4 bytes"));
        let crc = u32::from_le_bytes(head[4..].try_into().expect("4 bytes"));
        if len > max_len {
            return None;
        }
        let body = bytes.get(at + 8..at + 8 + len as usize)?;
        if crc32fast::hash(body) != crc {
            return None;
        }
        at += 8 + len as usize;
        Some((body, at))
    })
}

/// Up to `max` intact frames from the start of `bytes`, and the bytes they span. A torn
/// or corrupt frame, or one out of seq order, ends the log.
fn read_frames(bytes: &[u8], max: u64) -> (Vec<WorldEvent>, usize) {
    let mut events = Vec::new();
    let mut end = 0;
    for (body, next) in intact_frames(bytes, MAX_EVENT_BYTES) {
        if events.len() as u64 >= max {
            break;
        }
        let Ok(event) = codec::decode::<WorldEvent>(body) else {
            break;
        };
        if event.seq != events.len() as u64 {
            break;
        }
        events.push(event);
        end = next;
    }
    (events, end)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nodswarm_world_core::{Claimant, Scenario};

    #[test]
    fn a_resumed_world_continues_exactly_where_the_last_commit_left_it() {
        let dir = tempfile::tempdir().expect("temp dir");
        let scenario = Scenario::default_scenario();
        let mut world = World::new(&scenario);
        world.set_run_id(41);
        let mut store = Store::create(dir.path(), false, 41).expect("created");
        for id in 0..world.robot_count() {
            let who = Claimant {
                pid: 100 + id,
                instance: u64::from(id),
                claim: u64::from(id),
            };
            let (_, event) = world
                .join(id, who, 7 + u64::from(id), false)
                .expect("joins");
            store
                .commit(&world, &event.into_iter().collect::<Vec<_>>())
                .expect("commit");
        }
        let initial = world.initial_trash_events();
        store.commit(&world, &initial).expect("commit");
        let step = |w: &mut World| {
            let begin = w.begin_tick();
            let cmds: Vec<_> = (0..w.robot_count())
                .map(|id| {
                    let o = w.observation(id).expect("live");
                    Some(nalgebra::Vector2::new(-o.position.x, 0.3 - o.position.y))
                })
                .collect();
            let mut events = begin;
            events.extend(w.end_tick(&cmds));
            events
        };
        for _ in 0..300 {
            let events = step(&mut world);
            store.commit(&world, &events).expect("commit");
        }
        // A kill after the log append but before the checkpoint: one tick more in the log.
        let mut ahead = world.clone();
        let extra = step(&mut ahead);
        if let Some(d) = &mut store.disk {
            let mut buf = Vec::new();
            for e in &extra {
                push_frame(&mut buf, e);
            }
            d.log.write_all(&buf).expect("append");
        }
        let logged = store.len();
        drop(store);

        let (mut resumed, store) = Store::resume(dir.path(), false).expect("resumes");
        assert_eq!(resumed, world, "the checkpoint restores the whole world");
        assert_eq!(
            store.len(),
            logged,
            "log entries beyond the checkpoint are dropped"
        );
        let mut original = world;
        for _ in 0..300 {
            assert_eq!(step(&mut resumed), step(&mut original));
        }
        assert_eq!(resumed, original);
        assert!(
            Store::create(dir.path(), false, 42).is_err(),
            "a new run refuses a used folder"
        );
    }

    /// A folder with two commits: commit 0 (no events, to world-a.snap) and commit 1 (the
    /// initial trash events, to world-b.snap). Returns the world as of commit 0.
    fn two_commits(dir: &Path) -> World {
        two_commits_of(dir, 9)
    }

    fn two_commits_of(dir: &Path, run_id: u64) -> World {
        let mut world = World::new(&Scenario::default_scenario());
        world.set_run_id(run_id);
        let mut store = Store::create(dir, false, run_id).expect("created");
        store.commit(&world, &[]).expect("commit 0");
        let first = world.clone();
        let events = world.initial_trash_events();
        store.commit(&world, &events).expect("commit 1");
        first
    }

    #[test]
    fn a_torn_checkpoint_falls_back_to_the_other_one() {
        let dir = tempfile::tempdir().expect("temp dir");
        let first = two_commits(dir.path());
        // Commit 1 went to world-b.snap; tear it.
        let b = &Slots::paths(dir.path(), CHECKPOINT_STEM)[1];
        let len = std::fs::metadata(b).expect("b").len();
        let f = OpenOptions::new().write(true).open(b).expect("open");
        f.set_len(len / 2).expect("tear");
        let (resumed, store) = Store::resume(dir.path(), false).expect("falls back");
        assert_eq!(resumed, first);
        assert_eq!(store.len(), 0, "the events of the torn commit are dropped");
    }

    #[test]
    fn a_checkpoint_ahead_of_a_lost_log_tail_falls_back_to_the_older_one() {
        // A power loss can leave the newest checkpoint on disk but not its log entries.
        let dir = tempfile::tempdir().expect("temp dir");
        let first = two_commits(dir.path());
        OpenOptions::new()
            .write(true)
            .open(dir.path().join(LOG))
            .expect("log")
            .set_len(LOG_HEADER_BYTES as u64)
            .expect("lose the log's events");
        let (resumed, store) = Store::resume(dir.path(), false).expect("falls back");
        assert_eq!(resumed, first);
        assert_eq!(store.len(), 0);
    }

    #[test]
    fn a_folder_without_a_checkpoint_cannot_be_resumed() {
        let dir = tempfile::tempdir().expect("temp dir");
        let err = Store::resume(dir.path(), false).expect_err("resumed nothing");
        assert!(
            err.to_string().contains("no intact world checkpoint"),
            "{err}"
        );
    }

    #[test]
    fn another_run_s_checkpoint_beside_this_run_s_log_is_refused_and_the_log_kept() {
        let dir = tempfile::tempdir().expect("temp dir");
        let other = tempfile::tempdir().expect("temp dir");
        two_commits_of(dir.path(), 1);
        two_commits_of(other.path(), 2);
        // Run 2's checkpoints copied beside run 1's log.
        for p in Slots::paths(other.path(), CHECKPOINT_STEM) {
            let to = dir.path().join(p.file_name().expect("a name"));
            std::fs::copy(&p, to).expect("copy");
        }
        let log = std::fs::read(dir.path().join(LOG)).expect("log");
        let err = Store::resume(dir.path(), false).expect_err("another run's checkpoint");
        assert!(
            matches!(
                err,
                PersistError::OtherRun {
                    checkpoint: 2,
                    log: 1,
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("not one run's state"), "{err}");
        assert_eq!(
            std::fs::read(dir.path().join(LOG)).expect("log"),
            log,
            "the log was rewritten"
        );
        // A log that is not one (from before the header, or another file) is refused too.
        std::fs::write(dir.path().join(LOG), b"").expect("write");
        let err = Store::resume(dir.path(), false).expect_err("no header");
        assert!(matches!(err, PersistError::NotALog(_)), "{err}");
    }

    #[test]
    fn a_new_run_refuses_a_folder_holding_only_a_log() {
        let dir = tempfile::tempdir().expect("temp dir");
        two_commits(dir.path());
        for p in Slots::paths(dir.path(), CHECKPOINT_STEM) {
            std::fs::write(p, b"").expect("empty the checkpoint");
        }
        assert!(!has_checkpoint(dir.path()));
        assert!(holds_state(dir.path()));
        let log = std::fs::read(dir.path().join(LOG)).expect("log");
        let err = Store::create(dir.path(), false, 3).expect_err("the log would be lost");
        assert!(matches!(err, PersistError::NotEmpty(_)), "{err}");
        assert_eq!(std::fs::read(dir.path().join(LOG)).expect("log"), log);
    }
}
