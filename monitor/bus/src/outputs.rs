//! The run's files in the output folder, and the tables read back from them. `write`
//! writes, each to a temporary file renamed into place so that a reader never sees half
//! a file: `summary.json`, `timeseries.csv`, `agents.csv`, `trajectories.csv`,
//! `events.csv` and `trash.csv`. The columns are those of `nodswarm_monitor_core::tables`;
//! nothing here formats a row. The monitor's snapshots (`monitor-a.snap`, `monitor-b.snap`)
//! are the shell's, not written here.

use std::path::{Path, PathBuf};

use nodswarm_monitor_core::tables::{self, ReadRow, Row, Tables};
use nodswarm_monitor_core::{Aggregator, Summary};

#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    /// Worded as the report's reading always was; the I/O error follows in the chain.
    #[error("reading {}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Table {
        path: PathBuf,
        source: tables::TableError,
    },
}

fn write_file(path: &Path, contents: &[u8]) -> Result<(), OutputError> {
    // Write then rename, so a reader never sees half a file.
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, contents)
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|source| OutputError::Write {
            path: path.to_owned(),
            source,
        })
}

fn write_table<R: Row>(dir: &Path, rows: &[R]) -> Result<(), OutputError> {
    write_file(&dir.join(R::FILE), tables::render(rows).as_bytes())
}

/// Writes the summary and every table of `agg` into `dir` (created if missing).
pub fn write(dir: &Path, agg: &Aggregator, summary: &Summary) -> Result<(), OutputError> {
    std::fs::create_dir_all(dir).map_err(|source| OutputError::Write {
        path: dir.to_owned(),
        source,
    })?;
    let json = serde_json::to_vec_pretty(summary).expect("a summary always serializes");
    write_file(&dir.join("summary.json"), &json)?;
    write_table(dir, agg.samples())?;
    write_table(dir, &agg.agent_rows())?;
    write_table(dir, &agg.trajectory_rows())?;
    write_table(dir, &agg.event_rows())?;
    write_table(dir, agg.pieces())?;
    Ok(())
}

fn read_table<R: ReadRow>(dir: &Path) -> Result<Vec<R>, OutputError> {
    let path = dir.join(R::FILE);
    let text = std::fs::read_to_string(&path).map_err(|source| OutputError::Read {
        path: path.clone(),
        source,
    })?;
    tables::parse(&text).map_err(|source| OutputError::Table { path, source })
}

/// The tables the report draws, read back from the files `write` left in `dir`.
pub fn read_tables(dir: &Path) -> Result<Tables, OutputError> {
    Ok(Tables {
        timeseries: read_table(dir)?,
        trajectories: read_table(dir)?,
        trash: read_table(dir)?,
    })
}
