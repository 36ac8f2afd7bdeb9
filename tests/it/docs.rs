//! The examples of the documentation run as written, and its links lead somewhere.
//!
//! Every fenced block of `README.md` and `docs/*.md` is taken by its info string:
//!
//! - `sh`: every `nodswarm ...` and `cargo run [--release] -- ...` command in it (lines
//!   joined at a trailing `\`, `#` comments dropped; other commands such as `bash` or
//!   `kubectl` are not ours to run) runs with the `nodswarm` binary under test, in a
//!   scratch folder that holds the checkout's `deploy/` (so that shipped paths resolve and
//!   outputs land in the scratch folder), and must succeed. The same overrides keep every
//!   command short: `run` gets at most 12 agents, `chaos` one seed, `sweep SPEC` adds
//!   `--plan` (every run's scenario is built and validated, none run) and `bench scale`
//!   and `bench realtime` add `--quick`. A command for other machines, one that names an endpoint other than
//!   loopback (`tcp/10.0.0.5:7447`), cannot run here: it is parsed by the binary's own
//!   parser, so that a flag or value it would refuse is caught.
//! - `toml`: a sweep spec (it sets `seeds`) is saved at the top of the scratch folder
//!   (as if at the top of the checkout) and planned with `sweep --plan`; a whole scenario
//!   (it sets `name`) is run by `sim`; anything else is a part of a scenario, appended to
//!   the shipped default and run by `sim`.
//! - `text` or no info string: output, diagrams and listings, shown and not run.
//! - `python`: run by the Python package's tests (`python/tests/test_docs.py`, in
//!   `.ci/run`), against the installed package; not here.
//!
//! Any other info string is an error, so that no example goes unchecked by accident, and
//! so is a command to run here that names an absolute path (it would write outside the
//! scratch folder). `deploy/kubernetes/README.md` is a cluster's recipe (it writes to
//! `/etc`): only its links are checked.

use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::Parser as _;

use crate::harness::*;

fn root() -> &'static Path {
    repo()
}

/// A fenced block: where it is, its info string and its text.
#[derive(Debug)]
struct Block {
    page: String,
    line: usize,
    info: String,
    body: String,
}

fn blocks(page: &str) -> Vec<Block> {
    let text = std::fs::read_to_string(root().join(page)).expect("page exists");
    let mut out = Vec::new();
    let mut open: Option<Block> = None;
    for (i, line) in text.lines().enumerate() {
        let trimmed = line.trim_start();
        if let Some(info) = trimmed.strip_prefix("```") {
            match open.take() {
                Some(b) => out.push(b),
                None => {
                    open = Some(Block {
                        page: page.to_owned(),
                        line: i + 1,
                        info: info.trim().to_owned(),
                        body: String::new(),
                    })
                }
            }
        } else if let Some(b) = &mut open {
            b.body.push_str(line);
            b.body.push('\n');
        }
    }
    assert!(open.is_none(), "{page}: a block is not closed");
    out
}

/// The shell words of `text`: quotes ('...', "...") kept together and removed, a `#` at
/// the start of a word ends the line.
fn words(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut word: Option<String> = None;
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        match c {
            '\'' | '"' => {
                let w = word.get_or_insert_with(String::new);
                for d in chars.by_ref() {
                    if d == c {
                        break;
                    }
                    w.push(d);
                }
            }
            '#' if word.is_none() => break,
            c if c.is_whitespace() => out.extend(word.take()),
            c => word.get_or_insert_with(String::new).push(c),
        }
    }
    out.extend(word);
    out
}

/// The `nodswarm` commands of a shell block, as the arguments after `nodswarm`.
fn commands(body: &str) -> Vec<Vec<String>> {
    let joined = body.replace("\\\n", " ");
    joined
        .lines()
        .filter_map(|line| {
            let w = words(line);
            match w.first().map(String::as_str) {
                Some("nodswarm") => Some(w[1..].to_vec()),
                Some("cargo") if w.get(1).map(String::as_str) == Some("run") => {
                    let dashes = w.iter().position(|a| a == "--")?;
                    Some(w[dashes + 1..].to_vec())
                }
                _ => None,
            }
        })
        .collect()
}

/// Whether `args` name an endpoint of another machine.
fn for_other_machines(args: &[String]) -> bool {
    args.iter().any(|a| {
        let Some((link, rest)) = a.split_once('/') else {
            return false;
        };
        let host = rest.rsplit_once(':').map_or(rest, |(h, _)| h);
        matches!(link, "tcp" | "tls" | "udp" | "quic")
            && !matches!(host, "127.0.0.1" | "localhost" | "[::1]")
    })
}

/// `args` with the overrides that keep a command short (the module's doc).
fn shortened(mut args: Vec<String>) -> Vec<String> {
    let set = |args: &mut Vec<String>, flag: &str, most: u64| {
        if let Some(i) = args.iter().position(|a| a == flag) {
            let n: u64 = args[i + 1].parse().expect("a count");
            args[i + 1] = n.min(most).to_string();
        }
    };
    match args.first().map(String::as_str) {
        Some("run") => set(&mut args, "--agents", 12),
        Some("chaos") => set(&mut args, "--seeds", 1),
        Some("sweep") if !args.iter().any(|a| a == "--plan") => args.push("--plan".into()),
        Some("bench")
            if matches!(args.get(1).map(String::as_str), Some("scale" | "realtime"))
                && !args.iter().any(|a| a == "--quick") =>
        {
            args.push("--quick".into())
        }
        _ => {}
    }
    args
}

/// A scratch folder holding the checkout's `deploy/`.
fn scratch() -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("tempdir");
    std::os::unix::fs::symlink(root().join("deploy"), dir.path().join("deploy"))
        .expect("link deploy/");
    dir
}

fn run_in(dir: &Path, args: &[String], what: &str) {
    let logs = dir.join("example-logs");
    let mut cmd = nodswarm();
    cmd.current_dir(dir).args(args);
    let name = format!("cmd-{}", std::process::id());
    let child = spawn_logged(cmd, &logs, &name);
    let r = finish(child, &logs, &name, Duration::from_secs(900));
    assert!(
        r.status.success(),
        "{what}: `nodswarm {}` failed ({}):\n{}",
        args.join(" "),
        r.status,
        r.stderr
    );
}

fn check_shell(b: &Block) {
    let what = format!("{}:{}", b.page, b.line);
    for args in commands(&b.body) {
        if for_other_machines(&args) {
            let line = std::iter::once("nodswarm".to_owned()).chain(args.iter().cloned());
            if let Err(e) = nodswarm::cli::Cli::try_parse_from(line) {
                panic!("{what}: `nodswarm {}` does not parse:\n{e}", args.join(" "));
            }
            continue;
        }
        // Everything a command writes stays in its scratch folder.
        let outside: Vec<&String> = args.iter().filter(|a| a.starts_with('/')).collect();
        assert!(outside.is_empty(), "{what}: an absolute path {outside:?}");
        let dir = scratch();
        run_in(dir.path(), &shortened(args), &what);
    }
}

fn check_toml(b: &Block) {
    let what = format!("{}:{}", b.page, b.line);
    let table: toml::Table = b
        .body
        .parse()
        .unwrap_or_else(|e| panic!("{what}: not TOML: {e}"));
    let dir = scratch();
    let d = dir.path();
    if table.contains_key("seeds") {
        std::fs::write(d.join("spec.toml"), &b.body).expect("write");
        run_in(
            d,
            &["sweep".into(), "spec.toml".into(), "--plan".into()],
            &what,
        );
        return;
    }
    let text = if table.contains_key("name") {
        b.body.clone()
    } else {
        let default = std::fs::read_to_string(root().join("deploy/scenarios/default.toml"))
            .expect("the default scenario");
        format!("{default}\n{}", b.body)
    };
    std::fs::write(d.join("example.toml"), text).expect("write");
    let args = ["sim", "--scenario", "example.toml", "--out", "out/example"];
    run_in(d, &args.map(String::from), &what);
}

fn check_page(page: &str) {
    let found = blocks(page);
    for b in &found {
        match b.info.as_str() {
            "sh" => check_shell(b),
            "toml" => check_toml(b),
            // python/tests/test_docs.py runs these against the installed package.
            "text" | "" | "python" => {}
            other => panic!(
                "{}:{}: info string {other:?}: use sh, toml, python or text (docs.rs says \
                 how each is checked)",
                b.page, b.line
            ),
        }
    }
}

/// Every page whose examples are checked; `every_page_is_checked` keeps it complete.
const PAGES: [&str; 13] = [
    "README.md",
    "docs/claims.md",
    "docs/deploying.md",
    "docs/experiments.md",
    "docs/failures.md",
    "docs/model.md",
    "docs/performance.md",
    "docs/python.md",
    "docs/running.md",
    "docs/safety.md",
    "docs/scenarios.md",
    "docs/security.md",
    "docs/testing.md",
];

#[test]
fn every_page_is_checked() {
    let mut pages: Vec<String> = std::fs::read_dir(root().join("docs"))
        .expect("docs/")
        .map(|e| format!("docs/{}", e.expect("entry").file_name().to_string_lossy()))
        .filter(|p| p.ends_with(".md"))
        .collect();
    pages.push("README.md".into());
    pages.sort();
    let mut listed: Vec<String> = PAGES.iter().map(|p| p.to_string()).collect();
    listed.sort();
    assert_eq!(pages, listed, "a page is missing from docs.rs's PAGES");
    // The extraction itself: a command over lines, comments dropped, quotes kept whole.
    let cmds = commands("a # b\nnodswarm run --x \\\n  \"a b\" # note\ncargo run -- sim\n");
    assert_eq!(cmds, [vec!["run", "--x", "a b"], vec!["sim"]]);
    assert!(for_other_machines(&[
        "--connect".into(),
        "tcp/10.0.0.5:7447".into()
    ]));
    assert!(!for_other_machines(&[
        "--listen".into(),
        "tcp/127.0.0.1:7447".into()
    ]));
}

#[test]
fn the_readme_examples_run_as_written() {
    check_page("README.md");
}

#[test]
fn the_examples_of_docs_experiments_md_run_as_written() {
    check_page("docs/experiments.md");
}

#[test]
fn every_column_of_a_sweeps_figures_is_defined_in_docs_experiments_md() {
    let dir = tempfile::tempdir().expect("tempdir");
    let run = sim(&["--duration", "5", "--agents", "3"]);
    let mut measure = nodswarm();
    measure.args(["sweep", "--measure"]).arg(run.path());
    let r = finish(
        spawn_logged(measure, dir.path(), "measure"),
        dir.path(),
        "measure",
        Duration::from_secs(120),
    );
    assert!(r.status.success(), "{}", r.stderr);
    let header = r.stdout.lines().next().expect("a header").to_owned();
    let page = std::fs::read_to_string(root().join("docs/experiments.md")).expect("page");
    // The first cell of each row of the figures' table names its columns in backquotes.
    let defined: Vec<&str> = page
        .lines()
        .filter_map(|l| l.strip_prefix("| `"))
        .flat_map(|l| l.split(" |").next().unwrap_or("").split('`'))
        .collect();
    let missing: Vec<&str> = header.split(',').filter(|c| !defined.contains(c)).collect();
    assert!(
        missing.is_empty(),
        "columns without a definition: {missing:?}"
    );
}

#[test]
fn the_examples_of_docs_failures_md_run_as_written() {
    check_page("docs/failures.md");
}

#[test]
fn the_examples_of_docs_performance_md_run_as_written() {
    check_page("docs/performance.md");
}

#[test]
fn the_examples_of_docs_running_md_run_as_written() {
    check_page("docs/running.md");
}

#[test]
fn the_examples_of_the_other_pages_run_as_written() {
    for page in [
        "docs/claims.md",
        "docs/deploying.md",
        "docs/model.md",
        "docs/python.md",
        "docs/safety.md",
        "docs/scenarios.md",
        "docs/security.md",
        "docs/testing.md",
    ] {
        check_page(page);
    }
}

/// GitHub's anchor of a heading: lower case, letters, digits, `-` and `_` kept, spaces
/// made `-`, everything else dropped.
fn anchor(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

fn anchors(page: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(page).unwrap_or_default();
    let mut in_block = false;
    text.lines()
        .filter(|l| {
            if l.trim_start().starts_with("```") {
                in_block = !in_block;
            }
            !in_block
        })
        .filter_map(|l| l.strip_prefix('#'))
        .map(|h| anchor(h.trim_start_matches('#')))
        .collect()
}

/// The targets of `[text](target)` links in markdown `text`.
fn markdown_links(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find("](") {
        let after = &rest[i + 2..];
        let Some(end) = after.find(')') else { break };
        out.push(after[..end].trim().to_owned());
        rest = &after[end..];
    }
    out
}

/// The names of markdown files a non-markdown file refers to (`see secrets.md`).
fn named_pages(text: &str) -> Vec<String> {
    text.split(|c: char| !(c.is_alphanumeric() || "._/-#".contains(c)))
        .map(|w| w.trim_end_matches('.'))
        .filter(|w| w.split('#').next().is_some_and(|p| p.ends_with(".md")))
        .map(str::to_owned)
        .collect()
}

fn files_under(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).expect("readable folder").flatten() {
        let p = e.path();
        if p.is_dir() {
            files_under(&p, out);
        } else {
            out.push(p);
        }
    }
}

#[test]
fn every_relative_link_of_the_docs_and_the_deploy_files_leads_to_a_file_that_exists() {
    let mut files: Vec<PathBuf> = ["README.md", "ARCHITECTURE.md"]
        .iter()
        .map(|p| root().join(p))
        .collect();
    files_under(&root().join("docs"), &mut files);
    // The deploy files, not the binary's source (which names the files a run writes).
    files_under(&root().join("deploy"), &mut files);
    files.retain(|f| !f.starts_with(root().join("deploy/src")));
    let mut broken = Vec::new();
    for file in files {
        let Ok(text) = std::fs::read_to_string(&file) else {
            continue; // images and other binaries
        };
        let is_md = file.extension().is_some_and(|e| e == "md");
        let targets = if is_md {
            markdown_links(&text)
        } else {
            named_pages(&text)
        };
        let here = file.parent().expect("a folder");
        for target in targets {
            if target.contains("://") || target.starts_with("mailto:") || target.is_empty() {
                continue;
            }
            let (path, fragment) = match target.split_once('#') {
                Some((p, f)) => (p, Some(f)),
                None => (target.as_str(), None),
            };
            let resolved = if path.is_empty() {
                file.clone()
            } else {
                // A page named in a comment may be named from the checkout's top.
                [here.join(path), root().join(path)]
                    .into_iter()
                    .find(|p| p.exists())
                    .unwrap_or_else(|| here.join(path))
            };
            let shown = file.strip_prefix(root()).unwrap_or(&file).display();
            if !resolved.exists() {
                broken.push(format!("{shown}: {target}: no such file"));
            } else if let Some(f) =
                fragment.filter(|_| resolved.extension().is_some_and(|e| e == "md"))
            {
                if !anchors(&resolved).iter().any(|a| a == f) {
                    broken.push(format!("{shown}: {target}: no such heading"));
                }
            }
        }
    }
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
}
