//! The world's ring of recent states: every state it published, newest last, bounded by
//! `RING_TICKS` states and `RING_BYTES` of encoded bytes, so that a monitor that stalled
//! or restarted can ask for the ticks it missed (`Keys::world_state_ring`) instead of
//! losing their rows. With a state folder the ring is also on disk (`states-a.log`,
//! `states-b.log`: each state appended as a frame of length, CRC-32 and the encoded state;
//! the two files take turns, each up to half of `RING_BYTES`), so that a world killed and
//! resumed still serves the states it published before the kill, up to its checkpoint.
//! A process kill keeps what was written (the kernel holds the pages); a machine crash
//! keeps only what was fsynced. The ring is as durable as the world's store: without
//! `durable` nothing is fsynced, with it the shell syncs the ring before each checkpoint
//! (`sync`), and a file is synced before the other one is emptied, so that a world resumed
//! after a crash from the checkpoint of tick k finds every state published before it on
//! disk (all of them up to k - 1; it publishes k again itself). Nothing here publishes.

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::io::{Read as _, Seek as _, SeekFrom, Write as _};
use std::path::{Path, PathBuf};

use nodswarm_protocol::{codec, StateChunk, WorldState};
use tracing::warn;

/// At most this many states are kept (about 27 minutes of simulated time at dt = 0.025 s).
pub(super) const RING_TICKS: usize = 65_536;
/// At most this many encoded bytes of states are kept (about 650 ticks of 1 000 robots).
pub(super) const RING_BYTES: usize = 64 << 20;
/// One answer holds states of at most this many encoded bytes (a state larger than it
/// still goes alone), well inside the codec's 16 MiB limit.
const CHUNK_BYTES: usize = 4 << 20;
const FILES: [&str; 2] = ["states-a.log", "states-b.log"];
/// A frame claiming more than this is corruption (the codec's limit for a state).
const MAX_FRAME_BYTES: u32 = 16 << 20;

/// States with their encoded lengths, in tick order.
type Kept = Vec<(WorldState, usize)>;

#[derive(Debug, Default)]
pub(super) struct StateRing {
    /// (state, its encoded length), in tick order, each tick once.
    states: VecDeque<(WorldState, usize)>,
    bytes: usize,
    disk: Option<RingFiles>,
}

/// The two files the ring is appended to, one at a time.
#[derive(Debug)]
struct RingFiles {
    paths: [PathBuf; 2],
    file: File,
    current: usize,
    len: u64,
    /// Whether `sync` fsyncs (the store's `durable`).
    durable: bool,
    /// The bytes of the current file known to be on disk: fsynced, or read at the open.
    synced_len: u64,
}

impl StateRing {
    /// A ring in memory only (no state folder).
    pub(super) fn in_memory() -> Self {
        Self::default()
    }

    /// The ring of the state folder `dir`: with `resumed_at` (the checkpoint's tick) the
    /// states a previous world of the run left there up to that tick, else empty files;
    /// `durable` as the world's store is (then the files and the folder's entries for
    /// them are on disk before this returns).
    pub(super) fn open(
        dir: &Path,
        resumed_at: Option<u64>,
        durable: bool,
    ) -> std::io::Result<Self> {
        let paths = FILES.map(|f| dir.join(f));
        let mut ring = Self::default();
        let mut current = 0;
        let mut keep_len = 0;
        if let Some(tick) = resumed_at {
            // Each file's intact frames; the one holding the newest state goes on.
            let mut read: Vec<(usize, Kept, u64)> = Vec::new();
            for (i, path) in paths.iter().enumerate() {
                let mut bytes = Vec::new();
                match File::open(path) {
                    Ok(mut f) => {
                        f.read_to_end(&mut bytes)?;
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                    Err(e) => return Err(e),
                }
                let (states, used) = read_frames(&bytes);
                read.push((i, states, used));
            }
            let newest = |states: &Kept| states.last().map(|(s, _)| s.tick);
            read.sort_by_key(|(_, states, _)| newest(states));
            if let Some((i, _, used)) = read.last() {
                current = *i;
                keep_len = *used;
            }
            for (_, states, _) in read {
                for (state, len) in states {
                    if state.tick <= tick {
                        ring.keep(state, len);
                    }
                }
            }
        }
        let file = OpenOptions::new()
            .create(true)
            .write(true)
            .truncate(false)
            .open(&paths[current])?;
        // A torn frame at the end is cut away; a fresh run starts both files empty.
        file.set_len(keep_len)?;
        if resumed_at.is_none() {
            File::create(&paths[1 - current])?;
        }
        let mut file = file;
        file.seek(SeekFrom::Start(keep_len))?;
        if durable {
            file.sync_data()?;
            File::open(dir)?.sync_all()?;
        }
        ring.disk = Some(RingFiles {
            paths,
            file,
            current,
            len: keep_len,
            durable,
            synced_len: keep_len,
        });
        Ok(ring)
    }

    /// Before a checkpoint (with `durable`): fsyncs what was appended since the last sync,
    /// so that no checkpoint reaches the disk before the states published ahead of it. A
    /// file that cannot be synced leaves the ring in memory only (said once), as one that
    /// cannot be written does.
    pub(super) fn sync(&mut self) {
        if let Some(d) = &mut self.disk {
            if let Err(e) = d.sync() {
                warn!("the ring of states is kept in memory only from now on: {e}");
                self.disk = None;
            }
        }
    }

    /// Keeps `state`, whose encoding is `encoded`, and appends it to the files. A tick
    /// published again (a resumed world's first state, the final state) replaces the one
    /// kept; the oldest go past the bounds. A file that cannot be written leaves the ring
    /// in memory only (said once).
    pub(super) fn push(&mut self, state: &WorldState, encoded: &[u8]) {
        if let Some(d) = &mut self.disk {
            if let Err(e) = d.append(encoded) {
                warn!("the ring of states is kept in memory only from now on: {e}");
                self.disk = None;
            }
        }
        self.keep(state.clone(), encoded.len());
    }

    fn keep(&mut self, state: WorldState, len: usize) {
        while self
            .states
            .back()
            .is_some_and(|(s, _)| s.tick >= state.tick)
        {
            if let Some((_, l)) = self.states.pop_back() {
                self.bytes -= l;
            }
        }
        self.states.push_back((state, len));
        self.bytes += len;
        while self.states.len() > RING_TICKS || (self.bytes > RING_BYTES && self.states.len() > 1) {
            if let Some((_, l)) = self.states.pop_front() {
                self.bytes -= l;
            }
        }
    }

    /// The kept states of ticks `from..to`, from the first on, at most `CHUNK_BYTES` of
    /// them (at least one if any).
    pub(super) fn chunk(&self, from: u64, to: u64) -> StateChunk {
        let start = self.states.partition_point(|(s, _)| s.tick < from);
        let mut states = Vec::new();
        let mut bytes = 0;
        for (s, len) in self.states.iter().skip(start) {
            if s.tick >= to || (!states.is_empty() && bytes + len > CHUNK_BYTES) {
                break;
            }
            bytes += len;
            states.push(s.clone());
        }
        StateChunk {
            states,
            oldest_kept: self.states.front().map(|(s, _)| s.tick),
            newest_kept: self.states.back().map(|(s, _)| s.tick),
        }
    }
}

impl RingFiles {
    /// Appends one frame; past half the ring's bytes, the other file is emptied and
    /// written next (so the two hold at least the newest half of the ring, at most all).
    fn append(&mut self, encoded: &[u8]) -> std::io::Result<()> {
        if self.len > (RING_BYTES / 2) as u64 {
            // The newest half must be on disk before the older one is emptied.
            self.sync()?;
            self.current = 1 - self.current;
            self.file = File::create(&self.paths[self.current])?;
            self.len = 0;
            self.synced_len = 0;
        }
        let mut frame = Vec::with_capacity(8 + encoded.len());
        nodswarm_world_files::push_frame_bytes(&mut frame, encoded);
        self.file.write_all(&frame)?;
        self.len += frame.len() as u64;
        Ok(())
    }

    /// Fsyncs the current file if it has bytes not known to be on disk (with `durable`).
    fn sync(&mut self) -> std::io::Result<()> {
        if self.durable && self.synced_len < self.len {
            self.file.sync_data()?;
            self.synced_len = self.len;
        }
        Ok(())
    }
}

/// The intact frames from the start of `bytes` (a torn or corrupt one ends the file), in
/// tick order, and the bytes they span.
fn read_frames(bytes: &[u8]) -> (Kept, u64) {
    let mut states: Kept = Vec::new();
    let mut end = 0;
    for (body, next) in nodswarm_world_files::intact_frames(bytes, MAX_FRAME_BYTES) {
        let Ok(state) = codec::decode::<WorldState>(body) else {
            break;
        };
        // A tick written again (a resume) replaces the later ones.
        while states.last().is_some_and(|(s, _)| s.tick >= state.tick) {
            states.pop();
        }
        states.push((state, body.len()));
        end = next;
    }
    (states, end as u64)
}

#[cfg(test)]
mod tests {
    use nodswarm_world_core::{Scenario, World};

    use super::*;

    fn state(tick: u64) -> (WorldState, Vec<u8>) {
        let mut s = World::new(&Scenario::default_scenario()).snapshot();
        s.tick = tick;
        let bytes = codec::encode(&s).expect("encodes");
        (s, bytes)
    }

    fn ticks(chunk: &StateChunk) -> Vec<u64> {
        chunk.states.iter().map(|s| s.tick).collect()
    }

    #[test]
    fn a_chunk_holds_the_asked_ticks_the_ring_kept_in_order() {
        let mut ring = StateRing::in_memory();
        for tick in 0..10 {
            let (s, b) = state(tick);
            ring.push(&s, &b);
        }
        // Published again (a resume): replaces, never repeats.
        let (s, b) = state(9);
        ring.push(&s, &b);
        let chunk = ring.chunk(3, 7);
        assert_eq!(ticks(&chunk), vec![3, 4, 5, 6]);
        assert_eq!((chunk.oldest_kept, chunk.newest_kept), (Some(0), Some(9)));
        assert!(ring.chunk(10, 20).states.is_empty());
    }

    #[test]
    fn the_ring_forgets_the_oldest_states_past_its_bytes() {
        let mut ring = StateRing::in_memory();
        let len = RING_BYTES / 4;
        for tick in 0..10 {
            ring.keep(state(tick).0, len);
        }
        let chunk = ring.chunk(0, 10);
        assert_eq!(chunk.oldest_kept, Some(6), "four states of a quarter each");
        // One chunk is bounded too: the caller asks again from where it ended.
        assert_eq!(chunk.states.first().map(|s| s.tick), Some(6));
        assert!(chunk.states.len() < 4);
    }

    #[test]
    fn a_resumed_world_serves_the_states_its_predecessor_published_up_to_its_checkpoint() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut ring = StateRing::open(dir.path(), None, false).expect("opened");
        for tick in 0..20 {
            let (s, b) = state(tick);
            ring.push(&s, &b);
        }
        drop(ring);
        // A torn frame at the end (a kill mid-write) is no state.
        let path = dir.path().join(FILES[0]);
        let mut f = OpenOptions::new().append(true).open(&path).expect("open");
        f.write_all(&[9, 0, 0, 0, 1, 2]).expect("write");
        drop(f);
        // The checkpoint is at tick 17: later states are dropped.
        let mut ring = StateRing::open(dir.path(), Some(17), false).expect("reopened");
        assert_eq!(
            ticks(&ring.chunk(0, u64::MAX)),
            (0..=17).collect::<Vec<_>>()
        );
        // It goes on appending after the last intact frame.
        for tick in 17..19 {
            let (s, b) = state(tick);
            ring.push(&s, &b);
        }
        drop(ring);
        let ring = StateRing::open(dir.path(), Some(18), false).expect("reopened");
        assert_eq!(
            ticks(&ring.chunk(0, u64::MAX)),
            (0..=18).collect::<Vec<_>>()
        );
    }

    /// What a machine crash can leave at worst: each file cut to the bytes the ring knows
    /// to be on disk (fsynced, or read at its open).
    fn crash(ring: StateRing) {
        let d = ring.disk.expect("on disk");
        d.file.set_len(d.synced_len).expect("cut");
    }

    #[test]
    fn after_a_crash_a_durable_ring_serves_every_state_published_before_the_checkpoint() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut ring = StateRing::open(dir.path(), None, true).expect("opened");
        // The world's order in each tick: the commit (the ring synced, then the
        // checkpoint of the tick), then the tick's state published. The machine crashes
        // just after the checkpoint of tick 12 reached the disk, before its state.
        for tick in 0..12 {
            ring.sync();
            let (s, b) = state(tick);
            ring.push(&s, &b);
        }
        ring.sync();
        crash(ring);
        // Resumed from that checkpoint, the world serves ticks 0 to 11 from the files (it
        // publishes tick 12 again itself).
        let ring = StateRing::open(dir.path(), Some(12), true).expect("reopened");
        assert_eq!(ticks(&ring.chunk(0, u64::MAX)), (0..12).collect::<Vec<_>>());
    }
}
