//! A sweep's results folder: `sweep.json` (which sweep, which part, which columns) and
//! `runs.csv`, one row per finished run, appended as runs finish and sorted by run number
//! once the part is complete. A folder is resumed only by the same part of the same sweep;
//! a row cut short by a kill is dropped and its run done again. Parts are merged into one
//! table after checking that every run is in exactly one of them.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::{File, OpenOptions};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::run_files::write_atomic;
use crate::sweep::spec::{Identity, Shard};

pub const RUNS: &str = "runs.csv";
pub const MANIFEST: &str = "sweep.json";

/// What identifies a results folder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// The plan's fingerprint: the same for every part of one sweep.
    pub fingerprint: String,
    pub runs_total: usize,
    pub shard: Shard,
    pub grid_keys: Vec<String>,
    pub columns: Vec<String>,
    /// What names each run in its row: a row that names another run is not this sweep's.
    pub identity: Identity,
}

/// One finished run's row, its cells in the manifest's column order; cell 0 is the run
/// number.
pub type Record = Vec<String>;

fn run_of(record: &Record, path: &Path) -> Result<usize> {
    record
        .first()
        .and_then(|c| c.parse().ok())
        .with_context(|| format!("{}: a row without a run number", path.display()))
}

/// The most `sweep.json` or `runs.csv` may hold: 100 000 runs of a few hundred bytes.
const MAX_TABLE_BYTES: u64 = 256 << 20;

/// Reads `dir`'s manifest.
pub fn manifest(dir: &Path) -> Result<Manifest> {
    let path = dir.join(MANIFEST);
    let text = crate::input::read_at_most(&path, MAX_TABLE_BYTES).map_err(anyhow::Error::msg)?;
    serde_json::from_str(&text).with_context(|| format!("{}: not a sweep manifest", path.display()))
}

/// The complete rows of `dir/runs.csv` by run number, and whether the file must be
/// written again: it ended in a row cut short (no line end), which is left out, or it
/// has no whole header line yet (emptied, or cut while the header was written), which a
/// resume would otherwise take its first row for. A header other than the manifest's
/// columns is another table's, and a row that does not name the run of its number as
/// the manifest does (its case, grid values and seed) was edited or brought from
/// another sweep: both are refused.
fn rows(dir: &Path, m: &Manifest) -> Result<(BTreeMap<usize, Record>, bool)> {
    let columns = &m.columns;
    let path = dir.join(RUNS);
    let text = crate::input::read_at_most(&path, MAX_TABLE_BYTES).map_err(anyhow::Error::msg)?;
    let complete = text.rfind('\n').map_or("", |end| &text[..=end]);
    if complete.is_empty() {
        return Ok((BTreeMap::new(), true));
    }
    let cut = complete.len() < text.len();
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .from_reader(complete.as_bytes());
    let header = reader
        .headers()
        .with_context(|| format!("{}: its header", path.display()))?;
    if !header.iter().eq(columns.iter().map(String::as_str)) {
        bail!(
            "{}: its header is not this sweep's columns (found {:?}): it is another table; \
             use another --out",
            path.display(),
            header.iter().collect::<Vec<_>>().join(","),
        );
    }
    let columns = columns.len();
    let mut out = BTreeMap::new();
    for (i, record) in reader.records().enumerate() {
        let record = record.with_context(|| format!("{}: row {}", path.display(), i + 1))?;
        if record.len() != columns {
            bail!(
                "{}: row {} has {} cells, the header {columns}",
                path.display(),
                i + 1,
                record.len()
            );
        }
        let record: Record = record.iter().map(str::to_string).collect();
        let run = run_of(&record, &path)?;
        let named = m.identity.cells(run);
        let found = &record[..named.as_ref().map_or(1, Vec::len).min(record.len())];
        if !m.identity.names(run, found) {
            bail!(
                "{}: row {} names run {run} as {}, which is not run {run} of this sweep ({}): \
                 the row was edited or comes from another sweep",
                path.display(),
                i + 1,
                found.join(","),
                named.map_or("there is none".into(), |c| c.join(",")),
            );
        }
        if out.insert(run, record).is_some() {
            bail!("{}: run {run} is there twice", path.display());
        }
    }
    Ok((out, cut))
}

/// `records` as CSV text, one line each.
fn csv_text<'a>(records: impl IntoIterator<Item = &'a Record>) -> Result<Vec<u8>> {
    let mut w = csv::WriterBuilder::new()
        .has_headers(false)
        .from_writer(Vec::new());
    for r in records {
        w.write_record(r)?;
    }
    w.into_inner().context("rendering CSV rows")
}

/// Writes `rows` (sorted by run number) under the header of `m` to `dir/runs.csv`.
fn write_all(dir: &Path, m: &Manifest, rows: &BTreeMap<usize, Record>) -> Result<()> {
    let header: Record = m.columns.clone();
    let text = csv_text(std::iter::once(&header).chain(rows.values()))?;
    write_atomic(&dir.join(RUNS), &text)
}

fn write_manifest(dir: &Path, m: &Manifest) -> Result<()> {
    let text = serde_json::to_string_pretty(m)? + "\n";
    write_atomic(&dir.join(MANIFEST), text.as_bytes())
}

/// Appends finished runs to a results folder, each row whole or not at all.
#[derive(Debug)]
pub struct Appender {
    path: PathBuf,
    file: File,
    /// The file's length: it ends on a whole row here.
    len: u64,
}

impl Appender {
    pub fn append(&mut self, record: &Record) -> Result<()> {
        use std::io::Write as _;
        let text = csv_text([record])?;
        if let Err(e) = self.file.write_all(&text) {
            // A part of the row may be on disk (a full disk): cut it off again.
            let _ = self.file.set_len(self.len);
            return Err(e).with_context(|| format!("cannot write {}", self.path.display()));
        }
        self.len += text.len() as u64;
        Ok(())
    }
}

/// Opens `dir` for the part `m`: a new or empty folder gets `m` and a header; a folder of
/// the same part of the same sweep is resumed. Returns the appender and the runs already
/// done.
pub fn open(dir: &Path, m: &Manifest) -> Result<(Appender, BTreeSet<usize>)> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let done = if dir.join(MANIFEST).is_file() {
        let found = manifest(dir)?;
        if found.fingerprint != m.fingerprint || found.columns != m.columns {
            bail!(
                "{} holds the results of another sweep (fingerprint {}, this one {}): \
                 use another --out",
                dir.display(),
                found.fingerprint,
                m.fingerprint
            );
        }
        if found.shard != m.shard {
            bail!(
                "{} holds part {}/{} of this sweep, not {}/{}: use another --out",
                dir.display(),
                found.shard.index,
                found.shard.count,
                m.shard.index,
                m.shard.count
            );
        }
        if dir.join(RUNS).is_file() {
            let (rows, rewrite) = rows(dir, m)?;
            if rewrite {
                tracing::warn!(
                    "{}: {RUNS} ended in a line cut short (a row, or the header); it is \
                     written again and a cut run is done again",
                    dir.display()
                );
                write_all(dir, m, &rows)?;
            }
            for run in rows.keys() {
                if !m.shard.holds(*run) || *run >= m.runs_total {
                    bail!("{}: run {run} does not belong to this part", dir.display());
                }
            }
            rows.into_keys().collect()
        } else {
            write_all(dir, m, &BTreeMap::new())?;
            BTreeSet::new()
        }
    } else {
        write_manifest(dir, m)?;
        write_all(dir, m, &BTreeMap::new())?;
        BTreeSet::new()
    };
    let path = dir.join(RUNS);
    let file = OpenOptions::new()
        .append(true)
        .open(&path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    let len = file
        .metadata()
        .with_context(|| format!("cannot read {}", path.display()))?
        .len();
    Ok((Appender { path, file, len }, done))
}

/// Sorts a finished part's table by run number.
pub fn sort(dir: &Path, m: &Manifest) -> Result<()> {
    let (rows, _) = rows(dir, m)?;
    write_all(dir, m, &rows)
}

/// The rows of a results folder, by run number, with its manifest.
pub fn read(dir: &Path) -> Result<(Manifest, BTreeMap<usize, Record>)> {
    let m = manifest(dir)?;
    let (rows, _) = rows(dir, &m)?;
    Ok((m, rows))
}

/// Joins the parts' folders into `out`: they must be parts of one sweep, and every run of
/// it must be in exactly one of them. `prepare` makes `out` ready once they are read and
/// checked, before anything is written.
pub fn merge(
    parts: &[PathBuf],
    out: &Path,
    prepare: impl FnOnce() -> Result<()>,
) -> Result<(Manifest, usize)> {
    let mut first: Option<(PathBuf, Manifest)> = None;
    let mut all: BTreeMap<usize, (PathBuf, Record)> = BTreeMap::new();
    for part in parts {
        let (m, rows) = read(part)?;
        match &first {
            None => first = Some((part.clone(), m)),
            Some((p0, m0)) => {
                if m.fingerprint != m0.fingerprint
                    || m.columns != m0.columns
                    || m.identity != m0.identity
                {
                    bail!(
                        "{} and {} are parts of different sweeps (fingerprints {} and {})",
                        p0.display(),
                        part.display(),
                        m0.fingerprint,
                        m.fingerprint
                    );
                }
            }
        }
        for (run, record) in rows {
            if let Some((other, _)) = all.get(&run) {
                bail!(
                    "run {run} is in both {} and {}: a part was run twice or overlaps",
                    other.display(),
                    part.display()
                );
            }
            all.insert(run, (part.clone(), record));
        }
    }
    let (_, m0) = first.context("--merge: no parts")?;
    let missing: Vec<usize> = (0..m0.runs_total)
        .filter(|r| !all.contains_key(r))
        .collect();
    if !missing.is_empty() {
        let shown: Vec<String> = missing.iter().take(10).map(|r| r.to_string()).collect();
        bail!(
            "{} of {} runs are in no part (runs {}{}): a part is missing or unfinished",
            missing.len(),
            m0.runs_total,
            shown.join(", "),
            if missing.len() > 10 { ", ..." } else { "" }
        );
    }
    let merged = Manifest {
        shard: Shard::WHOLE,
        ..m0
    };
    prepare()?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let rows: BTreeMap<usize, Record> = all.into_iter().map(|(k, (_, r))| (k, r)).collect();
    write_manifest(out, &merged)?;
    write_all(out, &merged, &rows)?;
    let n = rows.len();
    Ok((merged, n))
}

/// Appends one line to a file, for tests that cut a table short.
#[cfg(test)]
fn append_raw(path: &Path, text: &str) {
    use std::io::Write;
    let mut f = OpenOptions::new().append(true).open(path).expect("opens");
    f.write_all(text.as_bytes()).expect("writes");
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest_of(shard: Shard) -> Manifest {
        Manifest {
            fingerprint: "abc-6".into(),
            runs_total: 6,
            shard,
            grid_keys: vec![],
            columns: vec!["run".into(), "case".into(), "seed".into(), "x".into()],
            identity: Identity {
                cases: vec!["base, with a comma".into()],
                grid: vec![],
                seeds: (1..=6).collect(),
                tune: None,
            },
        }
    }

    fn record(run: usize) -> Record {
        vec![
            run.to_string(),
            "base, with a comma".into(),
            (run + 1).to_string(),
            format!("{}", run * 10),
        ]
    }

    #[test]
    fn a_part_resumes_with_its_finished_rows_and_drops_a_row_cut_short() {
        let dir = tempfile::tempdir().expect("tempdir");
        let m = manifest_of(Shard::WHOLE);
        let (mut a, done) = open(dir.path(), &m).expect("opens");
        assert!(done.is_empty());
        a.append(&record(2)).expect("appends");
        a.append(&record(0)).expect("appends");
        drop(a);
        append_raw(&dir.path().join(RUNS), "5,\"base, with a comma\",6,5");
        let (mut a, done) = open(dir.path(), &m).expect("resumes");
        assert_eq!(done.into_iter().collect::<Vec<_>>(), [0, 2]);
        a.append(&record(5)).expect("appends");
        drop(a);
        sort(dir.path(), &m).expect("sorts");
        let (_, rows) = read(dir.path()).expect("reads");
        assert_eq!(rows.keys().copied().collect::<Vec<_>>(), [0, 2, 5]);
        assert_eq!(rows[&5], record(5));
        // Another sweep, or another part of this one, is refused.
        let other = Manifest {
            fingerprint: "def-6".into(),
            ..m.clone()
        };
        let err = open(dir.path(), &other)
            .expect_err("another sweep")
            .to_string();
        assert!(err.contains("another sweep"), "{err}");
        let part = manifest_of(Shard { index: 1, count: 2 });
        let err = open(dir.path(), &part)
            .expect_err("another part")
            .to_string();
        assert!(err.contains("part 0/1"), "{err}");
    }

    #[test]
    fn an_emptied_table_resumes_with_every_run_to_do_and_a_foreign_header_is_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let m = manifest_of(Shard::WHOLE);
        let runs = dir.path().join(RUNS);
        let (mut a, _) = open(dir.path(), &m).expect("opens");
        a.append(&record(1)).expect("appends");
        drop(a);
        // Emptied (`: > runs.csv`), or cut inside its header: no run is done, and the
        // first row written after the resume must not become the header.
        for left in ["", "run,ca"] {
            std::fs::write(&runs, left).expect("write");
            let (mut a, done) = open(dir.path(), &m).expect("resumes");
            assert!(done.is_empty(), "{left:?}: {done:?}");
            a.append(&record(3)).expect("appends");
            drop(a);
            let (_, rows) = read(dir.path()).expect("reads");
            assert_eq!(rows.keys().copied().collect::<Vec<_>>(), [3], "{left:?}");
            assert_eq!(rows[&3], record(3));
        }
        // A header of other columns is another table, not this sweep's.
        std::fs::write(&runs, "run,policy,y\n0,nod,1\n").expect("write");
        let err = format!("{:#}", open(dir.path(), &m).expect_err("a foreign header"));
        assert!(err.contains("header is not this sweep's columns"), "{err}");
    }

    #[test]
    fn a_row_that_names_another_run_is_refused_on_resume_and_on_merge() {
        let root = tempfile::tempdir().expect("tempdir");
        let m = manifest_of(Shard::WHOLE);
        let dir = root.path().join("whole");
        let (a, _) = open(&dir, &m).expect("opens");
        drop(a);
        // A row of another sweep with this header, numbered 0: not run 0 of this one.
        append_raw(&dir.join(RUNS), "0,other,1,0\n");
        let err = format!("{:#}", open(&dir, &m).expect_err("a foreign row resumed"));
        assert!(
            err.contains(
                "row 1 names run 0 as 0,other,1, which is not run 0 of this sweep \
                 (0,base, with a comma,1)"
            ),
            "{err}"
        );
        // A part whose row had its seed changed is not merged.
        let part = |i: usize, runs: &[usize]| {
            let dir = root.path().join(format!("part{i}"));
            let m = manifest_of(Shard { index: i, count: 2 });
            let (mut a, _) = open(&dir, &m).expect("opens");
            for r in runs {
                a.append(&record(*r)).expect("appends");
            }
            dir
        };
        let (p0, p1) = (part(0, &[0, 2, 4]), part(1, &[1, 3, 5]));
        let text = std::fs::read_to_string(p1.join(RUNS)).expect("reads");
        let edited = text.replace(
            "\n3,\"base, with a comma\",4,",
            "\n3,\"base, with a comma\",9,",
        );
        assert_ne!(edited, text);
        std::fs::write(p1.join(RUNS), edited).expect("write");
        let err = format!(
            "{:#}",
            merge(&[p0, p1], &root.path().join("all"), || Ok(()))
                .expect_err("an edited seed merged")
        );
        assert!(err.contains("row 2 names run 3 as"), "{err}");
        assert!(err.contains("which is not run 3 of this sweep"), "{err}");
        assert!(!root.path().join("all").join(RUNS).exists());
    }

    #[test]
    fn a_merge_takes_every_run_once_and_refuses_a_gap_or_a_double() {
        let root = tempfile::tempdir().expect("tempdir");
        let part = |i: usize, runs: &[usize]| {
            let dir = root.path().join(format!("part{i}"));
            let m = manifest_of(Shard { index: i, count: 2 });
            let (mut a, _) = open(&dir, &m).expect("opens");
            for r in runs {
                a.append(&record(*r)).expect("appends");
            }
            dir
        };
        let (p0, p1) = (part(0, &[0, 2, 4]), part(1, &[5, 3, 1]));
        let out = root.path().join("all");
        let (m, n) = merge(&[p0.clone(), p1.clone()], &out, || Ok(())).expect("merges");
        assert_eq!((n, m.shard), (6, Shard::WHOLE));
        let (_, rows) = read(&out).expect("reads");
        assert_eq!(rows.keys().copied().collect::<Vec<_>>(), [0, 1, 2, 3, 4, 5]);
        let err = merge(std::slice::from_ref(&p0), &out, || Ok(()))
            .expect_err("a gap")
            .to_string();
        assert!(
            err.contains("3 of 6 runs are in no part (runs 1, 3, 5)"),
            "{err}"
        );
        let err = merge(&[p0.clone(), p0.clone(), p1], &out, || Ok(()))
            .expect_err("a double")
            .to_string();
        assert!(err.contains("run 0 is in both"), "{err}");
    }
}
