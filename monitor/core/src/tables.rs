//! The run's CSV files as typed rows. Each file's columns are defined once, by its row
//! type's `Row` impl: `COLUMNS` is the header, `write_fields` writes in that order and
//! `read_fields` reads by those names, so the report gets the same rows from the
//! aggregator (`sim`, `experiment`) as from the files of a run whose monitor was another
//! process. Floats are written with `{}` (shortest text that parses back to the same
//! bits) unless a column says otherwise. Text only: reading and writing files is the
//! shell's.

use std::fmt::Write as _;

use nodswarm_protocol::{EventKind, PatchId, WorldEvent};

use crate::ledger::Piece;
use crate::series::{Allocation, Sample};

/// A row of one of the run's CSV files.
pub trait Row: Sized {
    /// The file's name in the run's folder.
    const FILE: &'static str;
    /// The columns in order: the header line, and the order `write_fields` follows.
    const COLUMNS: &'static [&'static str];
    /// Appends the row's fields, comma-separated, without the line end.
    fn write_fields(&self, out: &mut String);
}

/// A row that can be read back from its file.
pub trait ReadRow: Row {
    fn read_fields(fields: &Fields<'_>) -> Result<Self, String>;
}

/// The text of a whole file: header, then one line per row.
pub fn render<'a, R: Row + 'a>(rows: impl IntoIterator<Item = &'a R>) -> String {
    let mut out = header::<R>();
    render_rows(rows, &mut out);
    out
}

/// A file's first line, with its line end.
pub fn header<R: Row>() -> String {
    let mut out = R::COLUMNS.join(",");
    out.push('\n');
    out
}

/// Appends one line per row to `out`: what a streamed file gets after its header.
pub fn render_rows<'a, R: Row + 'a>(rows: impl IntoIterator<Item = &'a R>, out: &mut String) {
    for r in rows {
        r.write_fields(out);
        out.push('\n');
    }
}

/// The rows of a file's text, which must start with exactly the header `render` writes.
pub fn parse<R: ReadRow>(text: &str) -> Result<Vec<R>, TableError> {
    let err = |line: usize, reason: String| TableError {
        file: R::FILE,
        line,
        reason,
    };
    let mut lines = text.lines();
    let header = lines.next().ok_or_else(|| err(1, "empty file".into()))?;
    if header != R::COLUMNS.join(",") {
        return Err(err(1, format!("unexpected header {header:?}")));
    }
    lines
        .enumerate()
        .map(|(i, line)| {
            let values: Vec<&str> = line.split(',').collect();
            if values.len() != R::COLUMNS.len() {
                return Err(err(
                    i + 2,
                    format!("{} fields, expected {}", values.len(), R::COLUMNS.len()),
                ));
            }
            R::read_fields(&Fields {
                columns: R::COLUMNS,
                values,
            })
            .map_err(|reason| err(i + 2, reason))
        })
        .collect()
}

/// A file that is not what `render` writes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TableError {
    pub file: &'static str,
    pub line: usize,
    pub reason: String,
}

impl std::fmt::Display for TableError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} line {}: {}", self.file, self.line, self.reason)
    }
}

impl std::error::Error for TableError {}

/// One line's fields, looked up by column name.
#[derive(Debug)]
pub struct Fields<'a> {
    columns: &'static [&'static str],
    values: Vec<&'a str>,
}

impl Fields<'_> {
    fn text(&self, column: &str) -> Result<&str, String> {
        let i = self
            .columns
            .iter()
            .position(|c| *c == column)
            .ok_or_else(|| format!("no column {column}"))?;
        Ok(self.values[i])
    }

    /// A required field.
    pub fn get<T: std::str::FromStr>(&self, column: &str) -> Result<T, String> {
        let v = self.text(column)?;
        v.parse()
            .map_err(|_| format!("{column}: cannot read {v:?}"))
    }

    /// An optional field: empty is `None`.
    pub fn opt<T: std::str::FromStr>(&self, column: &str) -> Result<Option<T>, String> {
        match self.text(column)? {
            "" => Ok(None),
            _ => self.get(column).map(Some),
        }
    }

    fn patch(&self, column: &str) -> Result<Option<PatchId>, String> {
        self.opt::<u8>(column)?
            .map(|n| PatchId::from_number(n).ok_or_else(|| format!("{column}: no patch {n}")))
            .transpose()
    }
}

/// Rows of the two tables that grow with the length of a run, final and handed out by
/// the aggregator to be appended to their files (`timeseries.csv`, `trajectories.csv`):
/// the aggregator keeps none of them once handed out.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StreamedRows {
    pub timeseries: Vec<Sample>,
    pub trajectories: Vec<TrajectoryRow>,
}

impl StreamedRows {
    /// Appends `later`'s rows after these.
    pub fn extend(&mut self, later: StreamedRows) {
        self.timeseries.extend(later.timeseries);
        self.trajectories.extend(later.trajectories);
    }
}

/// The tables the report draws, read back from a run's files.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tables {
    pub timeseries: Vec<Sample>,
    pub trajectories: Vec<TrajectoryRow>,
    pub trash: Vec<Piece>,
}

impl Row for Sample {
    const FILE: &'static str = "timeseries.csv";
    const COLUMNS: &'static [&'static str] = &[
        "t_s",
        "tick",
        "agents_patch1",
        "agents_patch2",
        "agents_between",
        "z_positive",
        "z_negative",
        "collected",
        "remaining",
        "switches",
        "alive",
    ];

    fn write_fields(&self, out: &mut String) {
        let a = self.allocation;
        let _ = write!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{}",
            self.t_s,
            self.tick,
            a.patch1,
            a.patch2,
            a.between,
            a.z_positive,
            a.z_negative,
            self.collected,
            self.remaining,
            self.switches,
            self.alive
        );
    }
}

impl ReadRow for Sample {
    fn read_fields(f: &Fields<'_>) -> Result<Self, String> {
        Ok(Sample {
            t_s: f.get("t_s")?,
            tick: f.get("tick")?,
            allocation: Allocation {
                patch1: f.get("agents_patch1")?,
                patch2: f.get("agents_patch2")?,
                between: f.get("agents_between")?,
                z_positive: f.get("z_positive")?,
                z_negative: f.get("z_negative")?,
            },
            collected: f.get("collected")?,
            remaining: f.get("remaining")?,
            switches: f.get("switches")?,
            alive: f.get("alive")?,
        })
    }
}

/// The five telemetry fields `trajectories.csv` keeps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Opinion {
    pub z: f64,
    pub b: f64,
    pub u: f64,
    pub q: f64,
    pub s: f64,
}

/// One row of `trajectories.csv`: a robot at a recorded tick.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryRow {
    pub t_s: f64,
    pub tick: u64,
    pub agent: u32,
    pub x: f64,
    pub y: f64,
    pub patch: Option<PatchId>,
    pub alive: bool,
    /// Distance the safety filter has taken away from this robot so far.
    pub held_back_m: f64,
    /// From the agent's telemetry of the same tick, when it published one.
    pub opinion: Option<Opinion>,
}

impl Row for TrajectoryRow {
    const FILE: &'static str = "trajectories.csv";
    const COLUMNS: &'static [&'static str] = &[
        "t_s",
        "tick",
        "agent",
        "x",
        "y",
        "patch",
        "alive",
        "held_back_m",
        "z",
        "b",
        "u",
        "q",
        "s",
    ];

    fn write_fields(&self, out: &mut String) {
        let patch = self.patch.map_or(String::new(), |p| p.number().to_string());
        let opinion = self.opinion.map_or(",,,,".to_owned(), |o| {
            format!("{},{},{},{},{}", o.z, o.b, o.u, o.q, o.s)
        });
        let _ = write!(
            out,
            "{},{},{},{},{},{patch},{},{},{opinion}",
            self.t_s, self.tick, self.agent, self.x, self.y, self.alive, self.held_back_m
        );
    }
}

impl ReadRow for TrajectoryRow {
    fn read_fields(f: &Fields<'_>) -> Result<Self, String> {
        let opinion = match f.opt::<f64>("z")? {
            None => None,
            Some(z) => Some(Opinion {
                z,
                b: f.get("b")?,
                u: f.get("u")?,
                q: f.get("q")?,
                s: f.get("s")?,
            }),
        };
        Ok(TrajectoryRow {
            t_s: f.get("t_s")?,
            tick: f.get("tick")?,
            agent: f.get("agent")?,
            x: f.get("x")?,
            y: f.get("y")?,
            patch: f.patch("patch")?,
            alive: f.get("alive")?,
            held_back_m: f.get("held_back_m")?,
            opinion,
        })
    }
}

impl Row for Piece {
    const FILE: &'static str = "trash.csv";
    const COLUMNS: &'static [&'static str] =
        &["x", "y", "patch", "placed_t_s", "picked_t_s", "picked_by"];

    fn write_fields(&self, out: &mut String) {
        let (t, by) = self
            .picked
            .map_or((String::new(), String::new()), |(t, a)| {
                (t.to_string(), a.to_string())
            });
        let _ = write!(
            out,
            "{},{},{},{},{t},{by}",
            self.x,
            self.y,
            self.patch.number(),
            self.placed_t_s
        );
    }
}

impl ReadRow for Piece {
    fn read_fields(f: &Fields<'_>) -> Result<Self, String> {
        let picked = match (f.opt("picked_t_s")?, f.opt("picked_by")?) {
            (Some(t), Some(by)) => Some((t, by)),
            (None, None) => None,
            _ => return Err("picked_t_s and picked_by: one without the other".into()),
        };
        Ok(Piece {
            x: f.get("x")?,
            y: f.get("y")?,
            patch: f.patch("patch")?.ok_or("patch: empty")?,
            placed_t_s: f.get("placed_t_s")?,
            picked,
        })
    }
}

/// One row of `agents.csv`: a robot at the end, from the world's state and the agent's
/// newest telemetry.
#[derive(Debug, Clone, PartialEq)]
pub struct AgentRow {
    pub agent: u32,
    pub pid: Option<u32>,
    pub alive: bool,
    pub switches: u64,
    pub opinion_switches: Option<u64>,
    pub collected: u64,
    pub distance_m: f64,
    pub held_back_m: f64,
    pub time_in_patch_s: [f64; 2],
    pub final_z: Option<f64>,
    /// Observations and commands the lossy links dropped (`[links]`).
    pub observations_lost: u64,
    pub commands_lost: u64,
}

impl Row for AgentRow {
    const FILE: &'static str = "agents.csv";
    const COLUMNS: &'static [&'static str] = &[
        "agent",
        "pid",
        "alive",
        "switches",
        "opinion_switches",
        "collected",
        "distance_m",
        "held_back_m",
        "time_patch1_s",
        "time_patch2_s",
        "final_z",
        "observations_lost",
        "commands_lost",
    ];

    /// Distances with 6 decimals, times with 3, z with 6.
    fn write_fields(&self, out: &mut String) {
        let _ = write!(
            out,
            "{},{},{},{},{},{},{:.6},{:.6},{:.3},{:.3},{},{},{}",
            self.agent,
            self.pid.map_or(String::new(), |p| p.to_string()),
            self.alive,
            self.switches,
            self.opinion_switches
                .map_or(String::new(), |n| n.to_string()),
            self.collected,
            self.distance_m,
            self.held_back_m,
            self.time_in_patch_s[0],
            self.time_in_patch_s[1],
            self.final_z.map_or(String::new(), |z| format!("{z:.6}")),
            self.observations_lost,
            self.commands_lost,
        );
    }
}

/// One row of `events.csv`: the world's event as text.
#[derive(Debug, Clone, PartialEq)]
pub struct EventRow {
    pub seq: u64,
    pub tick: u64,
    pub t_s: f64,
    /// When the world logged it; for a fault, when the fault was done.
    pub wall_ms: u64,
    pub event: &'static str,
    pub agent: Option<u32>,
    /// Free text without commas.
    pub detail: String,
}

impl EventRow {
    pub fn new(e: &WorldEvent) -> Self {
        let (event, agent, detail) = match &e.kind {
            EventKind::Joined { agent, pid, rejoin } => (
                if *rejoin { "rejoined" } else { "joined" },
                Some(*agent),
                format!("pid {pid}"),
            ),
            EventKind::Died { agent } => ("died", Some(*agent), String::new()),
            EventKind::Pickup {
                agent,
                patch,
                pieces,
            } => (
                "pickup",
                Some(*agent),
                format!("{} in patch {}", pieces.len(), patch.number()),
            ),
            EventKind::TrashPlaced {
                patch,
                initial,
                pieces,
            } => (
                if *initial {
                    "trash-initial"
                } else {
                    "trash-added"
                },
                None,
                format!("{} in patch {}", pieces.len(), patch.number()),
            ),
            EventKind::Signal { agent, u } => ("signal", Some(*agent), format!("u = {u}")),
            EventKind::Started { agents } => ("started", None, format!("{agents} agents")),
            EventKind::Finished => ("finished", None, String::new()),
            EventKind::Fault { what, agents, .. } => (
                "fault",
                (agents.len() == 1).then(|| agents[0]),
                format!(
                    "{}{}",
                    what.replace(',', ";"),
                    if agents.len() > 1 {
                        format!(" (agents {agents:?})").replace(',', "")
                    } else {
                        String::new()
                    }
                ),
            ),
            EventKind::Resumed { ticks } => (
                "resumed",
                None,
                format!("world restarted after {ticks} ticks"),
            ),
            EventKind::Interrupted => (
                "interrupted",
                None,
                format!("stopped by a signal at tick {}", e.tick),
            ),
        };
        // A fault's time is when it was done, not when the world heard of it.
        let wall_ms = match &e.kind {
            EventKind::Fault { wall_ms, .. } => *wall_ms,
            _ => e.wall_ms,
        };
        Self {
            seq: e.seq,
            tick: e.tick,
            t_s: e.t_s,
            wall_ms,
            event,
            agent,
            detail,
        }
    }
}

impl Row for EventRow {
    const FILE: &'static str = "events.csv";
    const COLUMNS: &'static [&'static str] =
        &["seq", "tick", "t_s", "wall_ms", "event", "agent", "detail"];

    fn write_fields(&self, out: &mut String) {
        let agent = self.agent.map_or(String::new(), |a| a.to_string());
        let _ = write!(
            out,
            "{},{},{},{},{},{agent},{}",
            self.seq, self.tick, self.t_s, self.wall_ms, self.event, self.detail
        );
    }
}

/// Every `event` name `EventRow::new` writes.
pub const EVENT_NAMES: [&str; 12] = [
    "joined",
    "rejoined",
    "died",
    "pickup",
    "trash-initial",
    "trash-added",
    "signal",
    "started",
    "finished",
    "fault",
    "resumed",
    "interrupted",
];

impl ReadRow for EventRow {
    fn read_fields(f: &Fields<'_>) -> Result<Self, String> {
        let name: String = f.get("event")?;
        let event = EVENT_NAMES
            .iter()
            .find(|n| **n == name)
            .ok_or_else(|| format!("event: no event {name:?}"))?;
        Ok(EventRow {
            seq: f.get("seq")?,
            tick: f.get("tick")?,
            t_s: f.get("t_s")?,
            wall_ms: f.get("wall_ms")?,
            event,
            agent: f.opt("agent")?,
            detail: f.get("detail")?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_table_the_report_reads_comes_back_as_the_rows_that_were_written() {
        let samples = vec![Sample {
            t_s: 0.1 + 0.2,
            tick: 6,
            allocation: Allocation {
                patch1: 1,
                patch2: 2,
                between: 3,
                z_positive: 4,
                z_negative: 2,
            },
            collected: 7,
            remaining: 8,
            switches: 9,
            alive: 6,
        }];
        let rows = vec![
            TrajectoryRow {
                t_s: 0.15000000000000002,
                tick: 3,
                agent: 0,
                x: -1.0 / 3.0,
                y: 1e-17,
                patch: Some(PatchId::Two),
                alive: true,
                held_back_m: 0.0,
                opinion: Some(Opinion {
                    z: -0.5,
                    b: 0.123456789012345,
                    u: 1.3,
                    q: f64::MIN_POSITIVE,
                    s: 1.0,
                }),
            },
            TrajectoryRow {
                t_s: 0.15000000000000002,
                tick: 3,
                agent: 1,
                x: 0.7,
                y: 0.0,
                patch: None,
                alive: false,
                held_back_m: 2.5,
                opinion: None,
            },
        ];
        let pieces = vec![
            Piece {
                x: 0.61,
                y: -0.2,
                patch: PatchId::One,
                placed_t_s: 0.0,
                picked: Some((12.35, 4)),
            },
            Piece {
                x: -0.9,
                y: 0.3,
                patch: PatchId::Two,
                placed_t_s: 30.0,
                picked: None,
            },
        ];
        assert_eq!(parse::<Sample>(&render(&samples)), Ok(samples));
        assert_eq!(parse::<TrajectoryRow>(&render(&rows)), Ok(rows));
        assert_eq!(parse::<Piece>(&render(&pieces)), Ok(pieces));
        let events: Vec<EventRow> = [
            EventKind::Died { agent: 3 },
            EventKind::Fault {
                id: 1,
                what: "kill agent 3, then 4".into(),
                agents: vec![3, 4],
                wall_ms: 99,
            },
            EventKind::Finished,
        ]
        .into_iter()
        .enumerate()
        .map(|(seq, kind)| {
            EventRow::new(&WorldEvent {
                seq: seq as u64,
                tick: 7,
                t_s: 0.35,
                wall_ms: 1234,
                kind,
            })
        })
        .collect();
        assert_eq!(parse::<EventRow>(&render(&events)), Ok(events));
        let e = parse::<EventRow>("seq,tick,t_s,wall_ms,event,agent,detail\n0,0,0,0,exploded,,\n")
            .expect_err("unknown event");
        assert!(e.reason.contains("exploded"), "{e}");
    }

    #[test]
    fn a_file_with_another_header_or_a_short_line_is_refused_with_its_line() {
        let text = "x,y,patch,placed_t_s,picked_t_s,picked_by\n0.1,0.2,1,0,,\n0.1,0.2\n";
        let e = parse::<Piece>(text).expect_err("short line");
        assert_eq!((e.file, e.line), ("trash.csv", 3));
        let e = parse::<Piece>("x,y\n").expect_err("other header");
        assert_eq!(e.line, 1);
    }
}
