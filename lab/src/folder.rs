//! The one rule for every folder a command writes results into (`run`, `sim`, `sweep`
//! and `sweep --merge`, `chaos`, `bench scale` with `--out`, `world --state-dir`): a
//! command writes only into a folder that holds no results, or that it resumes as the
//! same run (a sweep's same part, a world's own state); a folder holding another run's
//! results is refused, naming the folder and what it holds, unless `--replace`, which
//! removes those results first, so that no old table or picture is left mixed in. Only
//! entries of the kinds nodswarm writes count and are removed (`is_result`); anything
//! else in the folder (a launcher's own log, a user's notes) is neither a reason to refuse
//! nor touched. `claim` decides before anything is written (in `config`); `Claim::prepare`
//! does the removal and creates the folder, when the command starts.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::input::UsageError;

/// The flag that says to replace a folder's results, the same for every command.
pub const REPLACE: &str = "--replace";

/// Files nodswarm writes by name.
const RESULT_FILES: &[&str] = &[
    "scenario.toml",
    "summary.json",
    "sweep.json",
    "resources.json",
    "realtime.json",
    "bench.json",
    "report.md",
    "events.log",
];
/// ... by extension: tables, pictures, snapshots and checkpoints, files being replaced.
const RESULT_EXTENSIONS: &[&str] = &["csv", "png", "svg", "snap", "tmp"];
/// ... and the folders of a run (its logs and states), a campaign and a benchmark.
const RESULT_DIRS: &[&str] = &[
    "logs",
    "world-state",
    "agent-state",
    "without-faults",
    "runs",
];

/// Whether the entry `name` of a results folder is of nodswarm's making.
fn is_result(name: &str, is_dir: bool) -> bool {
    if is_dir {
        return RESULT_DIRS.contains(&name) || name.starts_with("seed-");
    }
    RESULT_FILES.contains(&name)
        || Path::new(name)
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| RESULT_EXTENSIONS.contains(&e))
}

/// The entries that say best what a folder holds, named first in a refusal.
const TELLING: &[&str] = &[
    "summary.json",
    "sweep.json",
    "runs.csv",
    "events.log",
    "world-state",
    "bench.json",
];

/// The results in `dir`, the telling ones first, then by name (none if it does not
/// exist).
pub fn results_in(dir: &Path) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut found: Vec<String> = entries
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let is_dir = e.file_type().is_ok_and(|t| t.is_dir());
            is_result(&name, is_dir).then_some(name)
        })
        .collect();
    found.sort_by_key(|name| {
        let rank = TELLING.iter().position(|t| t == name);
        (rank.unwrap_or(TELLING.len()), name.clone())
    });
    found
}

/// Whether the command resumes what the folder holds.
#[derive(Debug, Clone, PartialEq)]
pub enum Resumes {
    /// It never does (`run`, `sim`, a fresh world).
    Never,
    /// The folder holds this same run: it is continued, not replaced.
    Same,
    /// The folder holds results this command cannot continue, for this reason.
    Other(String),
}

/// A folder a command may write into, and what must go first.
#[derive(Debug, Clone, PartialEq)]
pub struct Claim {
    dir: PathBuf,
    /// The old results to remove (with `--replace`), by name.
    remove: Vec<String>,
}

/// The rule, checked before anything is written: `dir` (given as `flag`) may be written
/// into if it holds no results, or holds this same run (`Resumes::Same`); with
/// `replace`, whatever results it holds are removed first.
pub fn claim(dir: &Path, flag: &str, replace: bool, resumes: Resumes) -> Result<Claim> {
    let found = results_in(dir);
    let claim = |remove| Claim {
        dir: dir.to_owned(),
        remove,
    };
    if found.is_empty() || replace {
        return Ok(claim(found));
    }
    let why = match resumes {
        Resumes::Same => return Ok(claim(Vec::new())),
        Resumes::Never => String::new(),
        Resumes::Other(why) => format!(", {why}"),
    };
    let shown: Vec<&str> = found.iter().take(5).map(String::as_str).collect();
    Err(UsageError(format!(
        "{flag} {}: holds another run's results ({}{}){why}; choose another folder, or add \
         {REPLACE} to remove them first",
        dir.display(),
        shown.join(", "),
        if found.len() > shown.len() {
            format!(" and {} more", found.len() - shown.len())
        } else {
            String::new()
        },
    ))
    .into())
}

impl Claim {
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Removes the old results and creates the folder: the command may write now.
    pub fn prepare(&self) -> Result<()> {
        for name in &self.remove {
            let path = self.dir.join(name);
            let removed = if path.is_dir() {
                std::fs::remove_dir_all(&path)
            } else {
                std::fs::remove_file(&path)
            };
            match removed {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                    return Err(e)
                        .with_context(|| format!("{REPLACE}: cannot remove {}", path.display()))
                }
                _ => {}
            }
        }
        std::fs::create_dir_all(&self.dir)
            .with_context(|| format!("cannot create {}", self.dir.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_with_results_is_refused_unless_replaced_and_other_files_are_kept() {
        let root = tempfile::tempdir().expect("tempdir");
        let dir = root.path().join("out");
        // Missing or holding no results: taken as it is.
        assert!(claim(&dir, "--out", false, Resumes::Never).is_ok());
        std::fs::create_dir_all(dir.join("logs")).expect("mkdir");
        std::fs::write(dir.join("launcher.log"), "mine").expect("write");
        std::fs::write(dir.join("notes.txt"), "mine").expect("write");
        let only_logs = claim(&dir, "--out", false, Resumes::Never);
        let m = format!("{:#}", only_logs.expect_err("logs are a run's"));
        assert!(m.contains("(logs)"), "{m}");
        std::fs::remove_dir(dir.join("logs")).expect("rmdir");
        claim(&dir, "--out", false, Resumes::Never).expect("no results in it");
        for f in [
            "summary.json",
            "allocation.png",
            "allocation.svg",
            "trash.csv",
        ] {
            std::fs::write(dir.join(f), "old").expect("write");
        }
        std::fs::create_dir_all(dir.join("world-state")).expect("mkdir");
        std::fs::write(dir.join("world-state/events.log"), "old").expect("write");
        let e = claim(&dir, "--out", false, Resumes::Never).expect_err("refused");
        assert!(e.downcast_ref::<UsageError>().is_some());
        assert_eq!(
            e.to_string(),
            format!(
                "--out {}: holds another run's results (summary.json, world-state, \
                 allocation.png, allocation.svg, trash.csv); choose another folder, or add \
                 --replace to remove them first",
                dir.display()
            )
        );
        let e = claim(&dir, "--out", false, Resumes::Other("a sweep's".into()));
        assert!(e
            .expect_err("refused")
            .to_string()
            .contains("), a sweep's;"));
        // The same run resumes; --replace removes the results and nothing else.
        let same = claim(&dir, "--out", false, Resumes::Same).expect("resumed");
        same.prepare().expect("nothing to do");
        assert_eq!(results_in(&dir).len(), 5);
        let c = claim(&dir, "--out", true, Resumes::Never).expect("replaced");
        assert_eq!(results_in(&dir).len(), 5, "the check removed something");
        c.prepare().expect("removed");
        assert!(results_in(&dir).is_empty());
        let mut left: Vec<String> = std::fs::read_dir(&dir)
            .expect("dir")
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(left, ["launcher.log", "notes.txt"]);
    }
}
