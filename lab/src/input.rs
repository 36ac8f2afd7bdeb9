//! Reading what a user hands the lab: a file read only up to a bound and only if it is a
//! regular file, a scenario file validated with its line named, and the error that says a
//! value given was wrong (`UsageError`, which the binary reports with exit code 2).

use std::fmt;
use std::path::Path;

use anyhow::Result;
use nodswarm_world_core::{Scenario, ScenarioError};

/// A bad flag or scenario value: reported on one line, exit code 2.
#[derive(Debug)]
pub struct UsageError(pub String);

impl fmt::Display for UsageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

/// The most a scenario file, a chaos plan, a sweep spec or a Zenoh configuration may
/// hold (a run's own files have their own bound, `nodswarm_monitor_files::MAX_TABLE_BYTES`): the largest
/// shipped scenario is under 10 KiB, and a file past this is not one (`/dev/zero`, a log
/// named by mistake), which must be refused before it is read into memory.
pub const MAX_INPUT_BYTES: u64 = 1 << 20;

/// The text of the file at `path`, read only up to `MAX_INPUT_BYTES`: the reason in words
/// when it cannot be read, is not a regular file, is longer, or is not UTF-8.
pub fn read_bounded(path: &Path) -> std::result::Result<String, String> {
    read_at_most(path, MAX_INPUT_BYTES)
}

/// The text of the regular file at `path`, at most `max` bytes. A FIFO or a device is
/// refused before it is opened (opening a FIFO waits for a writer; a device may never
/// end), and the read stops at `max` whatever the file's length says (it may grow).
pub fn read_at_most(path: &Path, max: u64) -> std::result::Result<String, String> {
    use std::io::Read as _;
    let cannot = |e: std::io::Error| format!("cannot read {}: {e}", path.display());
    let meta = std::fs::metadata(path).map_err(cannot)?;
    let longer = || {
        format!(
            "{} is longer than {max} bytes, the most such a file may hold",
            path.display()
        )
    };
    if !meta.is_file() {
        return Err(format!(
            "{} is not a regular file (a FIFO, a device or a folder)",
            path.display()
        ));
    }
    if meta.len() > max {
        return Err(longer());
    }
    let file = std::fs::File::open(path).map_err(cannot)?;
    let mut bytes = Vec::new();
    file.take(max + 1).read_to_end(&mut bytes).map_err(cannot)?;
    if bytes.len() as u64 > max {
        return Err(longer());
    }
    String::from_utf8(bytes).map_err(|_| format!("{} is not UTF-8 text", path.display()))
}

/// The scenario in the file at `path`, validated. A refusal that has a line names the
/// file too: the line is of that file.
pub fn read_scenario(path: &Path) -> Result<Scenario> {
    let text = read_bounded(path)
        .map_err(|why| UsageError(format!("scenario: cannot use scenario file: {why}")))?;
    Ok(Scenario::from_toml(&text).map_err(|e| {
        let file = path.display();
        UsageError(match e {
            ScenarioError::Refused {
                field,
                reason,
                line: Some(line),
            } => format!("scenario: {field}: {reason} ({file}, line {line})"),
            ScenarioError::Parse(why) => format!("scenario: {file} is not valid TOML: {why}"),
            e => format!("scenario: {e}"),
        })
    })?)
}
