//! A full disk: `run` and `sweep` writing into a real 2 MiB tmpfs, filled but for a few
//! pages. Every process must fail cleanly (no panic), say which file could not be written,
//! and leave what it wrote before whole: tables end on a whole row, no temporary file is
//! left, a summary is whole or absent. The tmpfs needs root (as in CI); without it the
//! tests fail and say so.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use crate::harness::*;

/// A tmpfs of 2 MiB mounted on a fresh folder, unmounted when dropped (also when the test
/// fails).
struct Tmpfs {
    dir: tempfile::TempDir,
}

impl Tmpfs {
    fn mount() -> Self {
        let dir = tempfile::tempdir().expect("tempdir");
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", "size=2m", "tmpfs"])
            .arg(dir.path())
            .output()
            .expect("mount runs");
        assert!(
            out.status.success(),
            "cannot mount a 2 MiB tmpfs on {} ({}): these tests need root, as in CI: {}",
            dir.path().display(),
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
        Tmpfs { dir }
    }

    fn path(&self) -> &Path {
        self.dir.path()
    }

    /// Fills the file system with `filler` until a write fails, then frees `pages` pages
    /// of 4 KiB (tmpfs counts whole pages): that much room is left.
    fn fill_but(&self, pages: u64) -> PathBuf {
        let filler = self.path().join("filler");
        let mut f = std::fs::File::create(&filler).expect("filler");
        let chunk = vec![0u8; 4096];
        while f.write_all(&chunk).is_ok() {}
        drop(f);
        let len = std::fs::metadata(&filler).expect("filler").len() / 4096 * 4096;
        let f = std::fs::OpenOptions::new()
            .write(true)
            .open(&filler)
            .expect("filler");
        f.set_len(len.saturating_sub(pages * 4096))
            .expect("free some pages");
        filler
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let done = Command::new("umount").arg(self.dir.path()).status();
        if !done.is_ok_and(|s| s.success()) {
            // Still busy (a process that has not ended yet): detach it now.
            let _ = Command::new("umount")
                .arg("-l")
                .arg(self.dir.path())
                .status();
        }
    }
}

/// Every file under `dir`, recursively.
fn files(dir: &Path) -> Vec<PathBuf> {
    let mut all = Vec::new();
    for e in std::fs::read_dir(dir).expect("readable").flatten() {
        let path = e.path();
        if path.is_dir() {
            all.extend(files(&path));
        } else {
            all.push(path);
        }
    }
    all
}

/// `path` is empty or ends on a whole line, and every line has the header's number of
/// cells (none of these tables quotes a cell).
fn assert_whole_rows(path: &Path) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    if text.is_empty() {
        return;
    }
    assert!(
        text.ends_with('\n'),
        "{} ends mid-row: {:?}",
        path.display(),
        &text[text.len().saturating_sub(80)..]
    );
    let mut lines = text.lines();
    let cells = lines.next().expect("a header").split(',').count();
    for (i, line) in lines.enumerate() {
        assert_eq!(
            line.split(',').count(),
            cells,
            "{} row {}: {line:?}",
            path.display(),
            i + 1
        );
    }
}

fn assert_no_tmp(dir: &Path) {
    let tmp: Vec<PathBuf> = files(dir)
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e == "tmp"))
        .collect();
    assert!(tmp.is_empty(), "temporary files left behind: {tmp:?}");
}

#[test]
fn a_full_disk_under_run_fails_naming_the_role_and_the_file_and_leaves_whole_tables() {
    let disk = Tmpfs::mount();
    disk.fill_but(48);
    let out = disk.path().join("run");
    let logs = tempfile::tempdir().expect("tempdir");
    let mut cmd = nodswarm();
    // Long enough that the tables outgrow the room left, at any speed.
    cmd.args([
        "run",
        "--agents",
        "4",
        "--duration",
        "2000",
        "--quiet",
        "--out",
    ])
    .arg(&out);
    let child = spawn_logged(cmd, logs.path(), "launcher");
    let r = finish(child, logs.path(), "launcher", Duration::from_secs(600));
    assert!(!r.status.success(), "a run on a full disk succeeded");
    // The launcher says which role failed and why, with the file, even though the role's
    // own log could not hold it.
    let said = &r.stderr;
    assert!(
        said.contains("the monitor exited") || said.contains("the world exited"),
        "{said}"
    );
    assert!(said.contains("No space left on device"), "{said}");
    assert!(said.contains(&out.display().to_string()), "{said}");
    assert!(
        !said.contains("exit status: 101"),
        "a role panicked: {said}"
    );
    for f in files(&out.join("logs")) {
        let text = std::fs::read_to_string(&f).unwrap_or_default();
        assert!(!text.contains("panicked"), "{}: {text}", f.display());
    }
    // What was written before stays whole.
    for table in ["timeseries.csv", "trajectories.csv"] {
        assert_whole_rows(&out.join(table));
    }
    assert_no_tmp(&out);
    if let Ok(text) = std::fs::read_to_string(out.join("summary.json")) {
        serde_json::from_str::<serde_json::Value>(&text).expect("a whole summary");
    }
}

#[test]
fn a_full_disk_under_sweep_names_the_file_keeps_whole_rows_and_the_sweep_resumes() {
    let disk = Tmpfs::mount();
    let work = tempfile::tempdir().expect("tempdir");
    let spec = work.path().join("spec.toml");
    std::fs::write(
        &spec,
        "seeds = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]\n[set]\nduration_s = 2.0\n\
         \"robots.count\" = 2\n[grid]\n\"model.policy\" = [\"nod\", \"threshold\", \"fixed\", \
         \"random\"]\n",
    )
    .expect("write the spec");
    // Room for the manifest and the table's first page only: 40 rows do not fit.
    let filler = disk.fill_but(2);
    let out = disk.path().join("sweep");
    let sweep = |name: &str| {
        let mut cmd = nodswarm();
        cmd.arg("sweep")
            .arg(&spec)
            .arg("--out")
            .arg(&out)
            .args(["--jobs", "2"]);
        let child = spawn_logged(cmd, work.path(), name);
        finish(child, work.path(), name, Duration::from_secs(600))
    };
    let r = sweep("full");
    assert_eq!(r.status.code(), Some(1), "{}", r.stderr);
    let runs = out.join("runs.csv");
    assert!(
        r.stderr
            .contains(&format!("cannot write {}", runs.display()))
            && r.stderr.contains("No space left on device"),
        "{}",
        r.stderr
    );
    assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
    assert_whole_rows(&runs);
    assert_no_tmp(&out);
    let kept = std::fs::read_to_string(&runs)
        .expect("runs.csv")
        .lines()
        .count()
        - 1;
    assert!(kept < 40, "{kept} rows fit in a page");
    // With room again, the same command finishes the sweep from the rows it kept.
    std::fs::remove_file(filler).expect("free the disk");
    let r = sweep("again");
    assert!(r.status.success(), "{}", r.stderr);
    assert!(
        r.stderr
            .contains(&format!("40 runs, {kept} done, {} to run", 40 - kept)),
        "{}",
        r.stderr
    );
    let rows = csv_rows(&runs);
    assert_eq!(rows.len(), 40);
    let mut numbers: Vec<u64> = rows
        .iter()
        .map(|r| r["run"].parse().expect("a run number"))
        .collect();
    numbers.dedup();
    assert_eq!(numbers, (0..40).collect::<Vec<_>>());
}
