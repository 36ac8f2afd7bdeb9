//! The run's files in the output folder, and the tables read back from them. The two
//! tables that grow with the length of a run, `timeseries.csv` and `trajectories.csv`,
//! are streamed (`Streams`): created with their header when the run starts, then the rows
//! the aggregator hands out (`Aggregator::drain_rows`) are appended and flushed at every
//! snapshot and at the end, and `Committed` says how long each file was then, so that a
//! resumed monitor cuts away what was appended after the snapshot it resumes from. A
//! write that fails (a full disk) cuts the file back to its last flush, which ends on a
//! whole row, and the stream takes no more rows: each table is a whole prefix of the run.
//! `write` writes the rest at the end, each to a temporary file renamed into place so that
//! a reader never sees half a file (a temporary file that cannot be written whole is
//! removed, and the file is then not written at all): `summary.json`, `agents.csv`, `events.csv` and
//! `trash.csv` (bounded by the scenario, not by the run's length: one row per robot, per
//! event, per piece of trash). The columns are those of `nodswarm_monitor_core::tables`;
//! nothing here formats a row. The monitor's snapshots (`monitor-a.snap`,
//! `monitor-b.snap`) are the shell's, not written here. This crate knows no Zenoh and no
//! async runtime (`.ci/run` checks it): the monitor's shell and the offline lab share it.

use std::fs::File;
use std::io::{BufWriter, Write as _};
use std::path::{Path, PathBuf};

use nodswarm_monitor_core::series::Sample;
use nodswarm_monitor_core::tables::{self, ReadRow, Row, StreamedRows, Tables};
use nodswarm_monitor_core::{Aggregator, Summary, TrajectoryRow};
use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// As `Read`: the reason in the message only.
    #[error("cannot write {path}: {reason}")]
    Write {
        path: PathBuf,
        reason: std::io::Error,
    },
    /// The reason is in the message, not in a source of the chain: a message printed
    /// with its chain would say it twice.
    #[error("cannot read {path}: {reason}")]
    Read {
        path: PathBuf,
        reason: std::io::Error,
    },
    /// A file that is not the table it is named for, with the line and what is wrong.
    #[error("{path} line {}: {}", table.line, table.reason)]
    Table {
        path: PathBuf,
        table: tables::TableError,
    },
    #[error("{path} holds {len} bytes, fewer than the {committed} the monitor snapshot committed")]
    Shorter {
        path: PathBuf,
        len: u64,
        committed: u64,
    },
}

fn write_file(path: &Path, contents: &[u8]) -> Result<(), OutputError> {
    // Write then rename, so a reader never sees half a file; a temporary file that could
    // not be written whole goes (the file is then not written at all).
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, contents)
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|source| {
            let _ = std::fs::remove_file(&tmp);
            OutputError::Write {
                path: path.to_owned(),
                reason: source,
            }
        })
}

fn write_table<R: Row>(dir: &Path, rows: &[R]) -> Result<(), OutputError> {
    write_file(&dir.join(R::FILE), tables::render(rows).as_bytes())
}

/// Writes the summary and the tables of `agg` that are not streamed into `dir` (created
/// if missing). The streamed ones must have been appended (`Streams`) by then.
pub fn write(dir: &Path, agg: &Aggregator, summary: &Summary) -> Result<(), OutputError> {
    std::fs::create_dir_all(dir).map_err(|source| OutputError::Write {
        path: dir.to_owned(),
        reason: source,
    })?;
    let json = serde_json::to_vec_pretty(summary).expect("a summary always serializes");
    write_file(&dir.join("summary.json"), &json)?;
    write_table(dir, &agg.agent_rows())?;
    write_table(dir, &agg.event_rows())?;
    write_table(dir, agg.pieces())?;
    Ok(())
}

/// How many bytes of each streamed file were written and flushed when the monitor's
/// snapshot was taken; saved with it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Committed {
    pub timeseries: u64,
    pub trajectories: u64,
}

/// One streamed file: its path, the open file behind a buffer, and its length so far.
#[derive(Debug)]
struct Stream {
    path: PathBuf,
    file: BufWriter<File>,
    len: u64,
    /// The length at the last flush: whole rows (every batch ends with its row's end).
    flushed: u64,
    /// Why a write failed, after which the file stays cut back to `flushed`.
    failed: Option<std::io::ErrorKind>,
    /// Reused for the text of each batch of rows.
    text: String,
}

impl Stream {
    /// A new file holding only `R`'s header (an older one is replaced).
    fn create<R: Row>(dir: &Path) -> Result<Self, OutputError> {
        let path = dir.join(R::FILE);
        let write_err = |source| OutputError::Write {
            path: path.clone(),
            reason: source,
        };
        let file = File::create(&path).map_err(write_err)?;
        let mut stream = Stream {
            file: BufWriter::new(file),
            path,
            len: 0,
            flushed: 0,
            failed: None,
            text: tables::header::<R>(),
        };
        stream.write_text()?;
        Ok(stream)
    }

    /// The file a previous monitor streamed, cut to the `committed` bytes its snapshot
    /// counted (what it appended after is appended again by the resumed aggregate).
    fn resume<R: Row>(dir: &Path, committed: u64) -> Result<Self, OutputError> {
        let path = dir.join(R::FILE);
        let write_err = |source| OutputError::Write {
            path: path.clone(),
            reason: source,
        };
        let file = std::fs::OpenOptions::new()
            .write(true)
            .open(&path)
            .map_err(write_err)?;
        let len = file.metadata().map_err(write_err)?.len();
        if len < committed {
            return Err(OutputError::Shorter {
                path,
                len,
                committed,
            });
        }
        file.set_len(committed).map_err(write_err)?;
        let mut file = BufWriter::new(file);
        std::io::Seek::seek(&mut file, std::io::SeekFrom::Start(committed)).map_err(write_err)?;
        Ok(Stream {
            path,
            file,
            len: committed,
            flushed: committed,
            failed: None,
            text: String::new(),
        })
    }

    /// The file a previous monitor streamed, kept as it is up to its last complete line (a
    /// line torn by a kill is no row), with that line read back; created afresh if it is
    /// missing. For a monitor that resumes without a usable snapshot: the rows on disk
    /// are kept, and it appends after them.
    fn adopt<R: ReadRow>(dir: &Path) -> Result<(Self, Option<R>), OutputError> {
        use std::io::{Read as _, Seek as _, SeekFrom};
        let path = dir.join(R::FILE);
        let write_err = |source| OutputError::Write {
            path: path.clone(),
            reason: source,
        };
        let header = tables::header::<R>();
        let mut file = match std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&path)
        {
            Ok(file) => file,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Ok((Self::create::<R>(dir)?, None))
            }
            Err(source) => return Err(write_err(source)),
        };
        let len = file.metadata().map_err(write_err)?.len();
        if len < header.len() as u64 {
            // Killed while writing the header: nothing to keep.
            drop(file);
            return Ok((Self::create::<R>(dir)?, None));
        }
        // The last complete line lies in the tail: a row is far shorter than this.
        const TAIL: u64 = 1 << 16;
        let start = len.saturating_sub(TAIL);
        file.seek(SeekFrom::Start(start)).map_err(write_err)?;
        let mut tail = Vec::new();
        file.read_to_end(&mut tail).map_err(write_err)?;
        let kept = match tail.iter().rposition(|&b| b == b'\n') {
            Some(i) => start + i as u64 + 1,
            None => {
                return Err(OutputError::Table {
                    path,
                    table: tables::TableError {
                        file: R::FILE,
                        line: 0,
                        reason: "no line end in its last 64 KiB".to_owned(),
                    },
                })
            }
        };
        let lines = &tail[..(kept - start) as usize];
        let last_line = lines[..lines.len() - 1]
            .rsplit(|&b| b == b'\n')
            .next()
            .unwrap_or_default();
        let last_line = String::from_utf8_lossy(last_line);
        let last = if kept <= header.len() as u64 || header.trim_end() == last_line {
            None
        } else {
            let text = format!("{header}{last_line}\n");
            let rows = tables::parse::<R>(&text).map_err(|source| OutputError::Table {
                path: path.clone(),
                table: source,
            })?;
            rows.into_iter().next()
        };
        file.set_len(kept).map_err(write_err)?;
        let mut file = BufWriter::new(file);
        file.seek(SeekFrom::Start(kept)).map_err(write_err)?;
        Ok((
            Stream {
                path,
                file,
                len: kept,
                flushed: kept,
                failed: None,
                text: String::new(),
            },
            last,
        ))
    }

    /// `trajectories.csv` holds a row per robot at each of its ticks, as many as at its
    /// first tick: a last tick with fewer (a batch torn by a kill) is cut away, to be
    /// written again whole. Returns the last row kept.
    fn cut_torn_tick(&mut self) -> Result<Option<TrajectoryRow>, OutputError> {
        use std::io::{Seek as _, SeekFrom};
        let read_err = |source| OutputError::Read {
            path: self.path.clone(),
            reason: source,
        };
        let text = std::fs::read_to_string(&self.path).map_err(read_err)?;
        let rows = tables::parse::<TrajectoryRow>(&text).map_err(|source| OutputError::Table {
            path: self.path.clone(),
            table: source,
        })?;
        let (Some(first), Some(last)) = (rows.first(), rows.last()) else {
            return Ok(None);
        };
        let per_tick = rows.iter().take_while(|r| r.tick == first.tick).count();
        let in_last = rows
            .iter()
            .rev()
            .take_while(|r| r.tick == last.tick)
            .count();
        if in_last >= per_tick || first.tick == last.tick {
            return Ok(Some(last.clone()));
        }
        // The torn rows are the last `in_last` lines.
        let mut cut = text.len();
        for _ in 0..in_last {
            cut = text[..cut - 1].rfind('\n').map_or(0, |i| i + 1);
        }
        self.file.flush().map_err(read_err)?;
        self.file.get_ref().set_len(cut as u64).map_err(read_err)?;
        self.file
            .seek(SeekFrom::Start(cut as u64))
            .map_err(read_err)?;
        self.len = cut as u64;
        Ok(rows.get(rows.len() - in_last - 1).cloned())
    }

    fn append<'a, R: Row + 'a>(
        &mut self,
        rows: impl IntoIterator<Item = &'a R>,
    ) -> Result<(), OutputError> {
        self.text.clear();
        tables::render_rows(rows, &mut self.text);
        self.write_text()
    }

    fn write_text(&mut self) -> Result<(), OutputError> {
        self.check()?;
        if let Err(source) = self.file.write_all(self.text.as_bytes()) {
            return Err(self.cut_back(source));
        }
        self.len += self.text.len() as u64;
        Ok(())
    }

    fn flush(&mut self) -> Result<u64, OutputError> {
        self.check()?;
        if let Err(source) = self.file.flush() {
            return Err(self.cut_back(source));
        }
        self.flushed = self.len;
        Ok(self.len)
    }

    /// The error of an earlier failed write, again: the rows it lost would leave a hole.
    fn check(&self) -> Result<(), OutputError> {
        match self.failed {
            None => Ok(()),
            Some(kind) => Err(OutputError::Write {
                path: self.path.clone(),
                reason: std::io::Error::new(
                    kind,
                    "an earlier write failed; the file ends at its last whole row",
                ),
            }),
        }
    }

    /// After a failed write: the rows not yet flushed are dropped (the buffer is thrown
    /// away, never written) and the file is cut back to `flushed`, its last whole row.
    fn cut_back(&mut self, source: std::io::Error) -> OutputError {
        self.failed = Some(source.kind());
        if let Ok(clone) = self.file.get_ref().try_clone() {
            let old = std::mem::replace(&mut self.file, BufWriter::new(clone));
            // `into_parts` hands the buffer back instead of writing it.
            let (file, _unwritten) = old.into_parts();
            let cut = file.set_len(self.flushed).and_then(|()| {
                std::io::Seek::seek(self.file.get_mut(), std::io::SeekFrom::Start(self.flushed))
                    .map(|_| ())
            });
            if let Err(e) = cut {
                tracing::warn!(
                    "{}: could not be cut back to its last whole row ({} bytes): {e}",
                    self.path.display(),
                    self.flushed
                );
            }
        }
        self.len = self.flushed;
        OutputError::Write {
            path: self.path.clone(),
            reason: source,
        }
    }
}

/// Where the streamed files of a previous monitor end: the tick and time of the last row
/// of `timeseries.csv` and of `trajectories.csv`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct OnDisk {
    pub last_sample: Option<(u64, f64)>,
    pub last_trajectory: Option<(u64, f64)>,
}

/// `timeseries.csv` and `trajectories.csv`, appended to as the aggregator hands out rows.
#[derive(Debug)]
pub struct Streams {
    timeseries: Stream,
    trajectories: Stream,
}

impl Streams {
    /// Both files afresh in `dir` (which must exist), each with only its header.
    pub fn create(dir: &Path) -> Result<Self, OutputError> {
        Ok(Streams {
            timeseries: Stream::create::<Sample>(dir)?,
            trajectories: Stream::create::<TrajectoryRow>(dir)?,
        })
    }

    /// Both files of a previous monitor in `dir`, each cut to its `committed` length.
    pub fn resume(dir: &Path, committed: Committed) -> Result<Self, OutputError> {
        Ok(Streams {
            timeseries: Stream::resume::<Sample>(dir, committed.timeseries)?,
            trajectories: Stream::resume::<TrajectoryRow>(dir, committed.trajectories)?,
        })
    }

    /// Both files of a previous monitor in `dir` whose snapshot is missing or unusable:
    /// every complete row is kept, and the last row of each says where the new rows start.
    pub fn adopt(dir: &Path) -> Result<(Self, OnDisk), OutputError> {
        let (timeseries, last_sample) = Stream::adopt::<Sample>(dir)?;
        let (mut trajectories, mut last_row) = Stream::adopt::<TrajectoryRow>(dir)?;
        if last_row.is_some() {
            last_row = trajectories.cut_torn_tick()?;
        }
        Ok((
            Streams {
                timeseries,
                trajectories,
            },
            OnDisk {
                last_sample: last_sample.map(|s| (s.tick, s.t_s)),
                last_trajectory: last_row.map(|r| (r.tick, r.t_s)),
            },
        ))
    }

    /// Appends the rows (buffered: `commit` flushes).
    pub fn append(&mut self, rows: &StreamedRows) -> Result<(), OutputError> {
        self.timeseries.append(&rows.timeseries)?;
        self.trajectories.append(&rows.trajectories)
    }

    /// Flushes both files and says how long they are: what a snapshot taken now commits.
    pub fn commit(&mut self) -> Result<Committed, OutputError> {
        Ok(Committed {
            timeseries: self.timeseries.flush()?,
            trajectories: self.trajectories.flush()?,
        })
    }
}

/// The most a table read back may hold: 10 000 robots recorded every 0.25 s for 40
/// minutes of simulated time. A bigger file, a FIFO or a device is refused unread.
pub const MAX_TABLE_BYTES: u64 = 1 << 30;

fn read_table<R: ReadRow>(dir: &Path) -> Result<Vec<R>, OutputError> {
    let path = dir.join(R::FILE);
    let bytes = read_regular(&path, MAX_TABLE_BYTES).map_err(|reason| OutputError::Read {
        path: path.clone(),
        reason,
    })?;
    let text = String::from_utf8(bytes).map_err(|e| {
        let valid = &e.as_bytes()[..e.utf8_error().valid_up_to()];
        OutputError::Table {
            path: path.clone(),
            table: tables::TableError {
                file: R::FILE,
                line: valid.iter().filter(|b| **b == b'\n').count() + 1,
                reason: "not UTF-8 text".into(),
            },
        }
    })?;
    tables::parse(&text).map_err(|table| OutputError::Table { path, table })
}

/// The bytes of the regular file at `path`, at most `max`: a FIFO (whose opening waits
/// for a writer) or a device (which may never end) is refused before it is opened.
fn read_regular(path: &Path, max: u64) -> std::io::Result<Vec<u8>> {
    use std::io::{Error, ErrorKind, Read as _};
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            "not a regular file (a FIFO, a device or a folder)",
        ));
    }
    let longer = || Error::new(ErrorKind::InvalidData, format!("longer than {max} bytes"));
    if meta.len() > max {
        return Err(longer());
    }
    let mut bytes = Vec::new();
    std::fs::File::open(path)?
        .take(max + 1)
        .read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max {
        return Err(longer());
    }
    Ok(bytes)
}

/// The tables the report draws, read back from the files left in `dir`.
pub fn read_tables(dir: &Path) -> Result<Tables, OutputError> {
    Ok(Tables {
        timeseries: read_table(dir)?,
        trajectories: read_table(dir)?,
        trash: read_table(dir)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nodswarm_monitor_core::series::Allocation;

    fn sample(tick: u64) -> Sample {
        Sample {
            t_s: tick as f64 * 0.5,
            tick,
            allocation: Allocation::default(),
            collected: tick,
            remaining: 100 - tick,
            switches: 0,
            alive: 2,
        }
    }

    fn row(tick: u64, agent: u32) -> TrajectoryRow {
        TrajectoryRow {
            t_s: tick as f64 * 0.5,
            tick,
            agent,
            x: 0.25 * f64::from(agent),
            y: -1.5,
            patch: None,
            alive: true,
            held_back_m: 0.0,
            opinion: None,
        }
    }

    fn rows(ticks: std::ops::Range<u64>) -> StreamedRows {
        StreamedRows {
            timeseries: ticks.clone().map(sample).collect(),
            trajectories: ticks.flat_map(|t| [row(t, 0), row(t, 1)]).collect(),
        }
    }

    fn read(dir: &Path, file: &str) -> String {
        std::fs::read_to_string(dir.join(file)).expect("readable")
    }

    /// A monitor killed after appending past its last snapshot: the resumed one cuts the
    /// files back to the snapshot's lengths and appends from there, so no row is written
    /// twice or lost.
    #[test]
    fn a_resumed_stream_cuts_what_followed_the_snapshot_and_appends_after_it() {
        let once = tempfile::tempdir().expect("temp dir");
        let mut s = Streams::create(once.path()).expect("created");
        s.append(&rows(0..10)).expect("appended");
        s.commit().expect("flushed");

        let dir = tempfile::tempdir().expect("temp dir");
        let mut s = Streams::create(dir.path()).expect("created");
        s.append(&rows(0..4)).expect("appended");
        let committed = s.commit().expect("flushed");
        // Appended after the snapshot, then killed.
        s.append(&rows(4..7)).expect("appended");
        s.commit().expect("flushed");
        drop(s);
        let mut s = Streams::resume(dir.path(), committed).expect("resumed");
        s.append(&rows(4..10)).expect("appended");
        s.commit().expect("flushed");
        for file in ["timeseries.csv", "trajectories.csv"] {
            assert_eq!(read(dir.path(), file), read(once.path(), file), "{file}");
        }
        let back = read_table::<TrajectoryRow>(dir.path()).expect("parses");
        assert_eq!(back, rows(0..10).trajectories);
    }

    #[test]
    fn a_file_shorter_than_its_snapshot_says_is_refused_with_its_path() {
        let dir = tempfile::tempdir().expect("temp dir");
        let mut s = Streams::create(dir.path()).expect("created");
        s.append(&rows(0..2)).expect("appended");
        let mut committed = s.commit().expect("flushed");
        committed.trajectories += 1;
        let err = Streams::resume(dir.path(), committed).expect_err("refused");
        assert!(err.to_string().contains("trajectories.csv"), "{err}");
    }

    mod resume {
        use super::*;
        use nalgebra::Vector2;
        use nodswarm_protocol::snapshot::{self, SnapshotKind};
        use nodswarm_protocol::{
            ArenaGeometry, PatchGeometry, PatchTrash, RobotSnapshot, Telemetry, WorldState,
        };

        const TICKS: u64 = 300;

        fn state(tick: u64) -> WorldState {
            WorldState {
                tick,
                t_s: tick as f64 * 0.05,
                ticks_total: TICKS,
                dt_s: 0.05,
                finished: false,
                arena: ArenaGeometry {
                    half_width_m: 1.5,
                    half_height_m: 1.0,
                    patches: PatchGeometry {
                        inner_x_m: 0.5,
                        outer_x_m: 1.0,
                        half_height_m: 0.75,
                    },
                },
                patches: [PatchTrash {
                    initial: 0,
                    added: 0,
                    collected: 0,
                    remaining: 0,
                }; 2],
                robots: (0..2)
                    .map(|id| RobotSnapshot {
                        id,
                        position: Vector2::new(tick as f64 * 0.01, f64::from(id)),
                        velocity: Vector2::zeros(),
                        alive: true,
                        pid: Some(10 + id),
                        patch: None,
                        collected: 0,
                        distance_m: 0.0,
                        held_back_m: 0.0,
                        switches: 0,
                        time_in_patch_s: [0.0; 2],
                        observations_lost: 0,
                        commands_lost: 0,
                    })
                    .collect(),
                deaths: Vec::new(),
                counters: Default::default(),
                safety: Default::default(),
                run_id: 5,
            }
        }

        fn telemetry(agent: u32, tick: u64) -> Telemetry {
            Telemetry {
                agent,
                tick,
                t_s: tick as f64 * 0.05,
                z: (tick as f64 * 0.01).sin(),
                b: 0.1,
                u: 1.3,
                q: 0.5,
                s: 1.0,
                target: None,
                waypoint: Vector2::zeros(),
                position: Vector2::zeros(),
                opinion_switches: 0,
            }
        }

        /// Feeds ticks `from..to`, appending what the aggregate hands out every 10 ticks;
        /// returns the snapshot taken at each multiple of 50.
        fn feed(
            agg: &mut Aggregator,
            streams: &mut Streams,
            ticks: std::ops::Range<u64>,
        ) -> Vec<(u64, Vec<u8>)> {
            let mut snaps = Vec::new();
            for tick in ticks {
                assert!(matches!(
                    agg.on_state(state(tick)),
                    nodswarm_monitor_core::Verdict::Taken
                ));
                for agent in 0..2 {
                    let _ = agg.on_telemetry(telemetry(agent, tick));
                }
                if tick % 10 == 0 {
                    streams.append(&agg.drain_rows()).expect("appended");
                    let committed = streams.commit().expect("flushed");
                    if tick % 50 == 0 {
                        let bytes = snapshot::to_bytes(SnapshotKind::Monitor, &(&*agg, committed));
                        snaps.push((tick, bytes));
                    }
                }
            }
            snaps
        }

        /// The monitor's resume, at the aggregate and file level: killed 30 ticks after its
        /// last snapshot (and after appending twice since), resumed from that snapshot with
        /// the files cut back, fed the rest: the files equal those of a monitor never
        /// killed, byte for byte.
        #[test]
        fn a_monitor_killed_after_its_snapshot_resumes_to_the_same_files() {
            let whole = tempfile::tempdir().expect("temp dir");
            let mut agg = Aggregator::new(1.0, 1);
            let mut streams = Streams::create(whole.path()).expect("created");
            let _ = feed(&mut agg, &mut streams, 0..TICKS);
            streams.append(&agg.drain_all_rows()).expect("appended");
            streams.commit().expect("flushed");

            let dir = tempfile::tempdir().expect("temp dir");
            let mut agg = Aggregator::new(1.0, 1);
            let mut streams = Streams::create(dir.path()).expect("created");
            let snaps = feed(&mut agg, &mut streams, 0..180);
            drop((agg, streams));
            let (tick, bytes) = snaps.last().expect("a snapshot");
            assert_eq!(*tick, 150);
            let (mut agg, committed): (Aggregator, Committed) =
                snapshot::from_bytes(SnapshotKind::Monitor, bytes).expect("decodes");
            let mut streams = Streams::resume(dir.path(), committed).expect("resumed");
            let _ = feed(&mut agg, &mut streams, tick + 1..TICKS);
            streams.append(&agg.drain_all_rows()).expect("appended");
            streams.commit().expect("flushed");
            for file in ["timeseries.csv", "trajectories.csv"] {
                assert_eq!(read(dir.path(), file), read(whole.path(), file), "{file}");
            }
            let rows = read_table::<TrajectoryRow>(dir.path()).expect("parses");
            assert_eq!(rows.len() as u64, 2 * TICKS);
            assert!(rows.iter().all(|r| r.opinion.is_some()));
        }
    }
}
