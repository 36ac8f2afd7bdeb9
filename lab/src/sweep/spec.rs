//! A sweep's specification (TOML) and its plan: every run it asks for, numbered, each with
//! its scenario built and validated before the first run starts. A run is one case, one
//! point of the grid and one seed; runs are numbered case by case, then point by point
//! (the grid's keys in the order written, the last varying fastest), then seed by seed.
//!
//! ```toml
//! scenario = "default.toml"     # relative to this file; the built-in default if absent
//! seeds = 10                    # seeds 1 to 10, or a list: [3, 7]
//! [set]                         # every run: any scenario field, as "section.key"
//! duration_s = 120.0
//! [grid]                        # every combination
//! "model.policy" = ["nod", "threshold", "response-threshold", "fixed", "random"]
//! [[case]]                      # optional; without cases, one case "base"
//! name = "killed"
//! set = { "sweep.kill_share" = 0.2, "sweep.kill_at_s" = 60.0 }
//! ```
//!
//! Besides scenario fields, four keys belong to the sweep: `sweep.robots` (the scenario at
//! this many robots and its own density, `Scenario::at_density`), `sweep.kill_share` (the
//! share of the agents removed, chosen by the run's seed), `sweep.kill_at_s` (when) and
//! `sweep.link_loss` (Bernoulli loss of this probability on both links, `[links]`).
//!
//! A refused value is reported as the user wrote it: the section it was written in
//! (`[set]`, a case's `set`, `[grid]`), the key, the value and what is allowed, and, when
//! it fails only at some runs, the case and the grid point. The scenario every run is built
//! from is never shown as TOML text: the user did not write it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use nodswarm_protocol::Policy;
use nodswarm_world_core::scenario::{DEFAULT_SCENARIO_TOML, MAX_ROBOTS};
use nodswarm_world_core::{Scenario, ScenarioError};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;

use crate::input::UsageError;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SpecFile {
    scenario: Option<PathBuf>,
    /// A count or a list (`seeds_of`): read by hand, so that a bad one is named.
    seeds: toml::Value,
    #[serde(default)]
    set: toml::Table,
    #[serde(default)]
    grid: toml::Table,
    #[serde(default, rename = "case")]
    cases: Vec<CaseFile>,
    /// Random-policy runs switch at the rate NOD's twin run measured (same scenario and
    /// seed under NOD), unless this is false or the grid sets `model.random_rate_per_s`.
    #[serde(default = "yes")]
    match_random_rate: bool,
}

fn yes() -> bool {
    true
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CaseFile {
    name: String,
    #[serde(default)]
    set: toml::Table,
}

/// Agents removed from a run: `ids` at `tick`.
#[derive(Debug, Clone, PartialEq)]
pub struct Kill {
    pub at_s: f64,
    pub tick: u64,
    pub ids: Vec<u32>,
}

/// One run of the sweep, ready to simulate.
#[derive(Debug, Clone)]
pub struct Planned {
    pub index: usize,
    pub case: String,
    /// The grid's values at this run, as written in the table (key order of the grid).
    pub point: Vec<String>,
    pub seed: u64,
    pub scenario: Scenario,
    pub kill: Option<Kill>,
    /// Whether the random policy's rate is to be matched to NOD's twin run.
    pub match_random_rate: bool,
}

impl Planned {
    /// The policy of the swarm (`model.policy`; per-robot overrides aside).
    pub fn policy(&self) -> Policy {
        self.scenario.model.policy
    }
}

/// Every run of a spec, and what identifies the sweep.
#[derive(Debug, Clone)]
pub struct Plan {
    pub grid_keys: Vec<String>,
    pub runs: Vec<Planned>,
    /// A checksum of every run's scenario and faults: two plans with the same are the
    /// same sweep (shards of one sweep must agree on it to be merged).
    pub fingerprint: String,
    /// What names each run in its row, by run number.
    pub identity: Identity,
}

/// What names each run of a sweep in its row of `runs.csv` (run number, case, grid
/// values, seed), kept in the results folder so that a resume or a merge can tell a row
/// of this sweep from one edited or brought from elsewhere: runs are numbered case by
/// case, point by point (the last key fastest), seed by seed.
#[derive(Debug, Clone, PartialEq, serde::Serialize, Deserialize)]
pub struct Identity {
    pub cases: Vec<String>,
    /// Each grid key's values, as the table writes them.
    pub grid: Vec<Vec<String>>,
    pub seeds: Vec<u64>,
}

impl Identity {
    /// The first cells of run `run`'s row (run, case, one per grid key, seed), or None
    /// if the sweep has no such run.
    pub fn cells(&self, run: usize) -> Option<Vec<String>> {
        let seeds = self.seeds.len();
        let per_case = self.grid.iter().map(Vec::len).product::<usize>() * seeds;
        if per_case == 0 {
            return None;
        }
        let case = self.cases.get(run / per_case)?;
        let mut point = (run % per_case) / seeds;
        let mut values = vec![String::new(); self.grid.len()];
        for (cell, key) in values.iter_mut().zip(&self.grid).rev() {
            *cell = key[point % key.len()].clone();
            point /= key.len();
        }
        let mut cells = vec![run.to_string(), case.clone()];
        cells.extend(values);
        cells.push(self.seeds[run % seeds].to_string());
        Some(cells)
    }
}

/// Part `index` of `count` disjoint parts of a sweep: the runs whose number is `index`
/// modulo `count` (dealt out in turn, so that every part gets a share of every case).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// "I/N" with 0 <= I < N; the error says what is wrong, not the text (its caller
    /// names the flag and the value).
    pub fn parse(text: &str) -> Result<Self, String> {
        let allowed = "a part I/N, I from 0 to N-1 of N parts";
        let (i, n) = text
            .split_once('/')
            .ok_or_else(|| format!("is not {allowed}"))?;
        let index: usize = i
            .trim()
            .parse()
            .map_err(|_| format!("is not {allowed}: {i:?} is not a part number"))?;
        let count: usize = n
            .trim()
            .parse()
            .map_err(|_| format!("is not {allowed}: {n:?} is not a number of parts"))?;
        if count == 0 || index >= count {
            return Err(format!(
                "is not {allowed}: part {index} of {count} is not one of them"
            ));
        }
        Ok(Self { index, count })
    }

    pub fn holds(&self, run: usize) -> bool {
        run % self.count == self.index
    }
}

const SWEEP_KEYS: [&str; 4] = [
    "sweep.robots",
    "sweep.kill_share",
    "sweep.kill_at_s",
    "sweep.link_loss",
];

/// Reads and plans the spec at `path`.
pub fn load(path: &Path) -> Result<Plan> {
    let text = crate::input::read_bounded(path)
        .map_err(|why| UsageError(format!("sweep spec {}: {why}", path.display())))?;
    let base_dir = path.parent().unwrap_or(Path::new("."));
    plan(&text, base_dir).map_err(|e| {
        let message = format!("sweep spec {}: {e:#}", path.display());
        UsageError(message).into()
    })
}

/// Plans the spec `text`, whose scenario path is relative to `base_dir`.
pub fn plan(text: &str, base_dir: &Path) -> Result<Plan> {
    let spec: SpecFile = toml::from_str(text).context("not a sweep spec")?;
    let base = base_scenario(&spec, base_dir)?;
    let spec = with_flattened_tables(spec);
    let seeds = seeds_of(&spec.seeds)?;
    let grid = grid_of(&spec.grid)?;
    let runs_n = bounded_run_count(&grid, spec.cases.len(), seeds.len())?;
    let named_cases = spec.cases.len();
    let cases = cases_of(spec.cases)?;
    let random_rate_in_grid = spec.set.contains_key("model.random_rate_per_s")
        || grid.iter().any(|(k, _)| k == "model.random_rate_per_s");

    let mut runs = Runs {
        runs: Vec::new(),
        plan_bytes: 0,
        hasher: crc32fast::Hasher::new(),
        runs_n,
    };
    for case in &cases {
        for point in points(&grid) {
            let settings = settings_at(&spec.set, case, &grid, &point);
            // The case and the point, unless the refusal says all there is to say: no
            // grid, and no case named or the refusal names its case already.
            let (scenario, kill_share, kill_at_s) = realize(&base, &settings).map_err(|e| {
                let own = format!("case \"{}\" set ", case.name);
                let whole =
                    grid.is_empty() && (named_cases == 0 || e.to_string().starts_with(&own));
                if whole {
                    e
                } else {
                    e.context(point_label(case, &grid, &point))
                }
            })?;
            let at_point = AtPoint {
                case: &case.name,
                point: &point,
                scenario,
                kill_share,
                kill_at_s,
                match_random_rate: spec.match_random_rate
                    && !random_rate_in_grid
                    && !case.set.contains_key("model.random_rate_per_s"),
            };
            for &seed in &seeds {
                runs.push_seed(&at_point, seed)?;
            }
        }
    }
    let Runs {
        runs, mut hasher, ..
    } = runs;
    hasher.update(format!("{}", spec.match_random_rate).as_bytes());
    let identity = Identity {
        cases: cases.iter().map(|c| c.name.clone()).collect(),
        grid: grid
            .iter()
            .map(|(_, values)| values.iter().map(cell).collect())
            .collect(),
        seeds,
    };
    Ok(Plan {
        identity,
        grid_keys: grid.into_iter().map(|(k, _)| k).collect(),
        fingerprint: format!("{:08x}-{}", hasher.finalize(), runs.len()),
        runs,
    })
}

/// The base scenario as a table. It must be one by itself: its refusals then name lines
/// of the file the user wrote, not of a scenario the sweep made up.
fn base_scenario(spec: &SpecFile, base_dir: &Path) -> Result<toml::Table> {
    let base_text = match &spec.scenario {
        Some(p) => {
            let path = base_dir.join(p);
            let text = crate::input::read_bounded(&path)
                .map_err(|why| anyhow::anyhow!("scenario: {why}"))?;
            Scenario::from_toml(&text).with_context(|| format!("scenario {}", path.display()))?;
            text
        }
        None => DEFAULT_SCENARIO_TOML.to_string(),
    };
    toml::from_str(&base_text).context("scenario: not TOML")
}

/// The spec with its `[set]`, `[grid]` and cases' `set` as dotted keys (`flattened`).
fn with_flattened_tables(spec: SpecFile) -> SpecFile {
    SpecFile {
        set: flattened(spec.set),
        grid: flattened(spec.grid),
        cases: spec
            .cases
            .into_iter()
            .map(|c| CaseFile {
                set: flattened(c.set),
                ..c
            })
            .collect(),
        ..spec
    }
}

/// The grid's keys with their values, in the order written: each a non-empty list, no
/// value listed twice.
fn grid_of(table: &toml::Table) -> Result<Vec<(String, Vec<toml::Value>)>> {
    let mut grid: Vec<(String, Vec<toml::Value>)> = Vec::new();
    for (key, values) in table {
        let values = match values {
            toml::Value::Array(a) if !a.is_empty() => a.clone(),
            other => anyhow::bail!(
                "grid key \"{key}\": value {other} is not a non-empty list; a grid key takes \
                 the list of values its runs take, as [{other}]"
            ),
        };
        if let Some((i, v)) = values
            .iter()
            .enumerate()
            .find(|(i, v)| values[..*i].contains(v))
        {
            anyhow::bail!(
                "grid key \"{key}\": value {v} is listed twice (entry {i}); its runs would be \
                 the same runs counted twice"
            );
        }
        grid.push((key.clone(), values));
    }
    Ok(grid)
}

/// The number of runs (cases x grid points x seeds), counted before any run is built (the
/// plan holds every run's scenario): at most `MAX_CASES` cases and `MAX_RUNS` runs.
fn bounded_run_count(
    grid: &[(String, Vec<toml::Value>)],
    cases: usize,
    seeds: usize,
) -> Result<usize> {
    if cases > MAX_CASES {
        anyhow::bail!("case: at most {MAX_CASES} cases (got {cases})");
    }
    let points_n = grid
        .iter()
        .try_fold(1usize, |n, (_, v)| n.checked_mul(v.len()));
    let runs_n = points_n
        .and_then(|p| p.checked_mul(cases.max(1)))
        .and_then(|n| n.checked_mul(seeds))
        .filter(|n| *n <= MAX_RUNS);
    runs_n.ok_or_else(|| {
        let product: f64 = grid.iter().map(|(_, v)| v.len() as f64).product::<f64>()
            * cases.max(1) as f64
            * seeds as f64;
        anyhow::anyhow!(
            "the spec asks for {product} runs (cases x grid points x seeds); at most \
             {MAX_RUNS} runs in one sweep"
        )
    })
}

/// The spec's cases, or the one case "base" without any; each name non-empty, without
/// commas or quotes (it is a cell of the table), and none twice.
fn cases_of(cases: Vec<CaseFile>) -> Result<Vec<CaseFile>> {
    let cases = if cases.is_empty() {
        vec![CaseFile {
            name: "base".into(),
            set: toml::Table::new(),
        }]
    } else {
        cases
    };
    for (i, c) in cases.iter().enumerate() {
        if c.name.is_empty() || c.name.contains([',', '"', '\n']) {
            anyhow::bail!(
                "case[{i}].name: {:?} must be non-empty, without commas or quotes",
                c.name
            );
        }
        if cases[..i].iter().any(|d| d.name == c.name) {
            anyhow::bail!("case[{i}].name: case \"{}\" is listed twice", c.name);
        }
    }
    Ok(cases)
}

/// What a run at `point` of `case` sets, by key: `[set]`, then the case's `set`, then the
/// grid point, later layers overriding earlier ones; each setting keeps where it was
/// written.
fn settings_at(
    set: &toml::Table,
    case: &CaseFile,
    grid: &[(String, Vec<toml::Value>)],
    point: &[toml::Value],
) -> BTreeMap<String, Setting> {
    let mut settings: BTreeMap<String, Setting> = BTreeMap::new();
    let layers = [
        (Source::Set, set.iter().collect::<Vec<_>>()),
        (Source::Case(case.name.clone()), case.set.iter().collect()),
        (
            Source::Grid,
            grid.iter().map(|(k, _)| k).zip(point.iter()).collect(),
        ),
    ];
    for (source, layer) in layers {
        for (key, value) in layer {
            let setting = Setting {
                key: key.clone(),
                value: value.clone(),
                source: source.clone(),
            };
            settings.insert(key.clone(), setting);
        }
    }
    settings
}

/// `case "NAME" at [key = value, ...]`, or `case "NAME"` without a grid: where a refusal
/// at some runs only happened.
fn point_label(
    case: &CaseFile,
    grid: &[(String, Vec<toml::Value>)],
    point: &[toml::Value],
) -> String {
    let values: Vec<String> = grid
        .iter()
        .zip(point)
        .map(|((k, _), v)| format!("{k} = {v}"))
        .collect();
    if values.is_empty() {
        format!("case \"{}\"", case.name)
    } else {
        format!("case \"{}\" at [{}]", case.name, values.join(", "))
    }
}

/// One case at one grid point, its scenario built: what each of its seeds' runs is made
/// from.
struct AtPoint<'a> {
    case: &'a str,
    point: &'a [toml::Value],
    scenario: Scenario,
    kill_share: Option<f64>,
    kill_at_s: f64,
    match_random_rate: bool,
}

/// The runs planned so far, and what is counted over all of them: the scenario bytes the
/// plan holds (at most `MAX_PLAN_BYTES`) and the fingerprint's checksum.
struct Runs {
    runs: Vec<Planned>,
    plan_bytes: usize,
    hasher: crc32fast::Hasher,
    /// The number of runs the spec asks for, for the refusal.
    runs_n: usize,
}

impl Runs {
    /// The next run: `at`'s scenario with `seed`, its kill drawn from the seed.
    fn push_seed(&mut self, at: &AtPoint<'_>, seed: u64) -> Result<()> {
        let scenario = Scenario {
            seed,
            ..at.scenario.clone()
        };
        let kill = at
            .kill_share
            .map(|share| kill_of(&scenario, share, at.kill_at_s));
        let index = self.runs.len();
        let canonical = toml::to_string(&scenario).context("scenario to TOML")?;
        self.plan_bytes += canonical.len();
        if self.plan_bytes > MAX_PLAN_BYTES {
            anyhow::bail!(
                "the spec's {} runs hold more than {MAX_PLAN_BYTES} bytes of scenario \
                 in all (this one {} bytes as TOML): fewer runs, or smaller lists in \
                 the scenario",
                self.runs_n,
                canonical.len()
            );
        }
        self.hasher.update(canonical.as_bytes());
        self.hasher.update(format!("{kill:?}").as_bytes());
        self.runs.push(Planned {
            index,
            case: at.case.to_string(),
            point: at.point.iter().map(cell).collect(),
            seed,
            scenario,
            kill,
            match_random_rate: at.match_random_rate,
        });
        Ok(())
    }
}

/// `table` with its sub-tables spelled out as dotted keys: `[set] model.u = 1.1` (a table
/// `model` in TOML) means `"model.u" = 1.1`, as does `[set.model] u = 1.1`.
fn flattened(table: toml::Table) -> toml::Table {
    let mut flat = toml::Table::new();
    for (key, value) in table {
        match value {
            toml::Value::Table(sub) => {
                for (k, v) in flattened(sub) {
                    flat.insert(format!("{key}.{k}"), v);
                }
            }
            other => {
                flat.insert(key, other);
            }
        }
    }
    flat
}

/// Every combination of the grid's values, the last key varying fastest.
fn points(grid: &[(String, Vec<toml::Value>)]) -> Vec<Vec<toml::Value>> {
    let mut points = vec![Vec::new()];
    for (_, values) in grid {
        points = points
            .into_iter()
            .flat_map(|p| {
                values.iter().map(move |v| {
                    let mut q = p.clone();
                    q.push(v.clone());
                    q
                })
            })
            .collect();
    }
    points
}

/// A value as the results table writes it: strings bare, the rest as TOML.
pub fn cell(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// The most seeds a sweep may name (`seeds = N` or a list).
pub const MAX_SEEDS: usize = 100_000;
/// The most runs a sweep may plan: cases times grid points times seeds.
pub const MAX_RUNS: usize = 100_000;
/// The most `[[case]]`s.
pub const MAX_CASES: usize = 1_000;
/// The most scenario a plan may hold, every run's counted as its TOML text: the plan
/// keeps each run's scenario in memory until the run is done.
pub const MAX_PLAN_BYTES: usize = 256 << 20;

/// The seeds of `seeds = N` (1 to N) or `seeds = [a, b]`: at most `MAX_SEEDS`, none twice
/// (the same seed twice is the same run, which the report would count as two samples).
fn seeds_of(value: &toml::Value) -> Result<Vec<u64>> {
    let allowed = format!(
        "a count from 1 to {MAX_SEEDS} (seeds 1 to N) or a non-empty list of at most \
         {MAX_SEEDS} different whole numbers >= 0"
    );
    let seed = |v: &toml::Value| v.as_integer().and_then(|i| u64::try_from(i).ok());
    match value {
        toml::Value::Integer(n) if (1..=MAX_SEEDS as i64).contains(n) => {
            Ok((1..=*n as u64).collect())
        }
        toml::Value::Array(list) if !list.is_empty() && list.len() <= MAX_SEEDS => {
            let mut seen = std::collections::BTreeSet::new();
            list.iter()
                .map(|v| {
                    let s = seed(v).with_context(|| {
                        format!("seeds: {v} in the list is not a seed ({allowed})")
                    })?;
                    if !seen.insert(s) {
                        anyhow::bail!(
                            "seeds: {s} is in the list twice; the same seed is the same run"
                        );
                    }
                    Ok(s)
                })
                .collect()
        }
        toml::Value::Array(list) if list.len() > MAX_SEEDS => {
            anyhow::bail!("seeds: a list of {} seeds is not {allowed}", list.len())
        }
        other => anyhow::bail!("seeds: value {other} is not {allowed}"),
    }
}

/// Where the spec wrote a setting, as a refusal names it.
#[derive(Debug, Clone, PartialEq)]
enum Source {
    Set,
    Case(String),
    Grid,
}

impl std::fmt::Display for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Source::Set => f.write_str("set"),
            Source::Case(name) => write!(f, "case \"{name}\" set"),
            Source::Grid => f.write_str("grid"),
        }
    }
}

/// One value the spec gives a run: its key and value as written, and where.
#[derive(Debug, Clone)]
struct Setting {
    key: String,
    value: toml::Value,
    source: Source,
}

impl Setting {
    /// `grid key "model.policy": value "greedy"`: what a refusal of this setting starts with.
    fn named(&self) -> String {
        format!("{} key \"{}\": value {}", self.source, self.key, self.value)
    }

    /// The refusal of this setting for `reason`, which follows the value as a predicate
    /// ("must be ...", "is not one of ...").
    fn refused(&self, reason: impl std::fmt::Display) -> anyhow::Error {
        anyhow::anyhow!("{} {reason}", self.named())
    }
}

/// The base scenario with `settings` applied, validated, and the sweep's own settings.
fn realize(
    base: &toml::Table,
    settings: &BTreeMap<String, Setting>,
) -> Result<(Scenario, Option<f64>, f64)> {
    let (table, own) = applied(base, settings)?;
    let mut scenario = Scenario::deserialize(toml::Value::Table(table))
        .map_err(|e| not_a_scenario(&e, settings))?;
    // A spec that sets the run's length shortens the base scenario, as `--duration`
    // does: what the base has after the new end is dropped; what the spec itself puts
    // there is checked.
    let timed = ["trash.events", "signals", "report.snapshot_times_s"];
    if settings.contains_key("duration_s") && !timed.iter().any(|k| writer(settings, k).is_some()) {
        scenario.drop_after_end();
    }
    scenario
        .validate()
        .map_err(|e| out_of_range(&e, settings))?;
    if let Some((n, s)) = own.robots {
        scenario = scenario.at_density(n).map_err(|e| {
            s.refused(format_args!(
                "is refused: the scenario at this many robots and its own density has {e}"
            ))
        })?;
    }
    check_kill(&own, &scenario)?;
    Ok((
        scenario,
        own.kill_share.map(|(x, _)| x),
        own.kill_at_s.map_or(0.0, |(t, _)| t),
    ))
}

/// The sweep's own keys a run sets, each checked alone, with the setting that wrote it.
#[derive(Default)]
struct SweepSettings<'a> {
    robots: Option<(u32, &'a Setting)>,
    kill_share: Option<(f64, &'a Setting)>,
    kill_at_s: Option<(f64, &'a Setting)>,
}

/// The base scenario's table with every scenario field of `settings` set (and
/// `sweep.link_loss` as the loss of both links), and the sweep's other keys, checked.
fn applied<'a>(
    base: &toml::Table,
    settings: &'a BTreeMap<String, Setting>,
) -> Result<(toml::Table, SweepSettings<'a>)> {
    let mut table = base.clone();
    let mut own = SweepSettings::default();
    for (key, s) in settings {
        let value = &s.value;
        match key.as_str() {
            "sweep.robots" => {
                let n = value
                    .as_integer()
                    .and_then(|n| u32::try_from(n).ok())
                    .filter(|n| (1..=MAX_ROBOTS).contains(n))
                    .ok_or_else(|| {
                        s.refused(format_args!(
                            "must be a whole number of robots, 1 to {MAX_ROBOTS}"
                        ))
                    })?;
                own.robots = Some((n, s));
            }
            "sweep.kill_share" => {
                let share = number(value)
                    .filter(|x| (0.0..1.0).contains(x))
                    .ok_or_else(|| {
                        s.refused("must be a number in [0, 1), the share of the agents")
                    })?;
                own.kill_share = Some((share, s));
            }
            "sweep.kill_at_s" => {
                let at = number(value)
                    .filter(|t| t.is_finite() && *t >= 0.0)
                    .ok_or_else(|| s.refused("must be a time in seconds, >= 0"))?;
                own.kill_at_s = Some((at, s));
            }
            "sweep.link_loss" => set_link_loss(&mut table, s)?,
            k if k.starts_with("sweep.") => {
                return Err(anyhow::anyhow!(
                    "{} key \"{k}\": not a key of the sweep (those are {})",
                    s.source,
                    SWEEP_KEYS.join(", ")
                ))
            }
            _ => set_path(&mut table, key, value.clone())
                .map_err(|e| s.refused(format_args!("is refused: {e}")))?,
        }
    }
    Ok((table, own))
}

/// `sweep.link_loss`: Bernoulli loss of that probability on both links.
fn set_link_loss(table: &mut toml::Table, s: &Setting) -> Result<()> {
    let p = number(&s.value)
        .filter(|p| (0.0..=1.0).contains(p))
        .ok_or_else(|| s.refused("must be a probability in [0, 1]"))?;
    for direction in ["observations", "commands"] {
        let mut loss = toml::Table::new();
        loss.insert("model".into(), "bernoulli".into());
        loss.insert("loss".into(), p.into());
        set_path(table, &format!("links.{direction}"), loss.into())
            .map_err(|e| s.refused(format_args!("is refused: {e}")))?;
    }
    Ok(())
}

/// A kill needs both its share and its time, and a time before the end of the run.
fn check_kill(own: &SweepSettings<'_>, scenario: &Scenario) -> Result<()> {
    match (own.kill_share, own.kill_at_s) {
        (Some((_, s)), None) => {
            Err(s.refused("needs \"sweep.kill_at_s\" too, the time of the kill"))
        }
        (None, Some((_, s))) => Err(s.refused("needs \"sweep.kill_share\" too, the share killed")),
        (Some(_), Some((at, s))) if at >= scenario.duration_s => Err(s.refused(format_args!(
            "must be before the end of the run (duration_s = {} s)",
            scenario.duration_s
        ))),
        _ => Ok(()),
    }
}

/// A scenario field's type or name refused: the setting that wrote it, when one did.
/// Deserializing a `toml::Value` leaves no span, so the error's text ends with the path
/// of the field (`in \`model.policy\``): that is how the setting is found.
fn not_a_scenario(e: &toml::de::Error, settings: &BTreeMap<String, Setting>) -> anyhow::Error {
    let message = e.message().trim();
    let shown = e.to_string();
    let path = shown
        .lines()
        .find_map(|l| l.strip_prefix("in `")?.strip_suffix('`'))
        .unwrap_or("");
    // "unknown field `nope`, expected one of `u`, `d`": the field the key named.
    let unknown = message
        .strip_prefix("unknown field `")
        .and_then(|m| m.split_once('`'))
        .map(|(field, rest)| (field, rest.trim_start_matches(", ")));
    if let Some((field, allowed)) = unknown {
        let key = if path.is_empty() {
            field.to_string()
        } else {
            format!("{path}.{field}")
        };
        let section = if path.is_empty() {
            "the scenario"
        } else {
            path
        };
        // The key itself, a key that made a section of that name ("modle.sigma"), or a
        // key whose value holds it (an entry of "trash.events").
        let below = format!("{key}.");
        let by = writer(settings, &key)
            .or_else(|| settings.values().find(|s| s.key.starts_with(&below)));
        return match by {
            Some(s) if s.key == key || s.key.starts_with(&below) => anyhow::anyhow!(
                "{} key \"{}\": {field} is not a field of {section} ({allowed})",
                s.source,
                s.key
            ),
            Some(s) => s.refused(format_args!("is refused: {message}")),
            None => anyhow::anyhow!("the scenario with the spec's values: {message} in {section}"),
        };
    }
    // "unknown variant `greedy`, expected one of `nod`, ...": say what the choices are.
    if let Some(s) = writer(settings, path) {
        return match message
            .strip_prefix("unknown variant `")
            .and_then(|m| m.split_once("`, expected one of "))
        {
            Some((_, choices)) => {
                s.refused(format_args!("is not one of {}", choices.replace('`', "")))
            }
            None => s.refused(format_args!("is refused: {message}")),
        };
    }
    // A section the spec made or changed lacks a field: name the keys written into it.
    let at = if path.is_empty() {
        String::new()
    } else {
        format!(" in {path}")
    };
    let written: Vec<String> = settings
        .values()
        .filter(|s| path.is_empty() || s.key.starts_with(&format!("{path}.")))
        .map(|s| format!("{} key \"{}\"", s.source, s.key))
        .collect();
    if written.is_empty() {
        anyhow::anyhow!("the scenario with the spec's values: {message}{at}")
    } else {
        anyhow::anyhow!(
            "the scenario with the spec's values: {message}{at} (written by {})",
            written.join(", ")
        )
    }
}

/// A value out of range: the setting of that field, or, when no setting wrote the field
/// (values valid alone but not together), the settings of the run.
fn out_of_range(e: &ScenarioError, settings: &BTreeMap<String, Setting>) -> anyhow::Error {
    let ScenarioError::Invalid { field, reason } = e else {
        return anyhow::anyhow!("the scenario with the spec's values: {e}");
    };
    let writer = writer(settings, field);
    match writer {
        Some(s) if s.key == *field => s.refused(reason),
        Some(s) => s.refused(format_args!("is refused: {field}: {reason}")),
        None => {
            let all: Vec<String> = settings
                .values()
                .filter(|s| !s.key.starts_with("sweep."))
                .map(|s| format!("\"{}\" = {}", s.key, s.value))
                .collect();
            anyhow::anyhow!(
                "the scenario with the spec's values ({}) is refused: {field}: {reason}",
                all.join(", ")
            )
        }
    }
}

/// The setting that wrote scenario field `field`: its own key, or a key it lies within
/// ("trash.events[0].t_s" was written by "trash.events").
fn writer<'a>(settings: &'a BTreeMap<String, Setting>, field: &str) -> Option<&'a Setting> {
    settings.values().find(|s| {
        field == s.key
            || field
                .strip_prefix(s.key.as_str())
                .is_some_and(|rest| rest.starts_with(['.', '[']))
    })
}

fn number(v: &toml::Value) -> Option<f64> {
    v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
}

/// Sets `path` ("duration_s", "model.policy", "robots.count") in `table`, making the
/// sections on the way; a section in the way that is not a table is an error.
fn set_path(table: &mut toml::Table, path: &str, value: toml::Value) -> Result<(), String> {
    let mut parts: Vec<&str> = path.split('.').collect();
    let last = parts
        .pop()
        .filter(|p| !p.is_empty() && parts.iter().all(|q| !q.is_empty()))
        .ok_or_else(|| "not a field: a key is \"section.field\"".to_string())?;
    let mut here = table;
    for part in parts {
        here = here
            .entry(part)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .ok_or_else(|| format!("{part} is a value of the scenario, not a section"))?;
    }
    here.insert(last.to_string(), value);
    Ok(())
}

/// The agents a kill of `share` removes: round(share n) ids drawn without replacement by a
/// stream of the run's seed that no agent or world uses.
fn kill_of(scenario: &Scenario, share: f64, at_s: f64) -> Kill {
    let n = scenario.robots.count;
    let k = (share * f64::from(n)).round() as usize;
    let mut rng = ChaCha8Rng::seed_from_u64(scenario.seed);
    rng.set_stream(u64::MAX);
    let mut ids: Vec<u32> = rand::seq::index::sample(&mut rng, n as usize, k)
        .into_iter()
        .map(|i| i as u32)
        .collect();
    ids.sort_unstable();
    Kill {
        at_s,
        tick: scenario.tick_at(at_s),
        ids,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn planned(text: &str) -> Result<Plan> {
        plan(text, Path::new("."))
    }

    #[test]
    fn seeds_runs_and_cases_are_bounded_before_any_run_is_built() {
        let e = format!(
            "{:#}",
            planned("seeds = 1000000000\n").expect_err("a billion seeds")
        );
        assert!(
            e.starts_with("seeds: value 1000000000 is not a count from 1 to 100000"),
            "{e}"
        );
        // Within the seeds' bound, but not the runs'.
        let spec = "seeds = 100000\n[grid]\n\"model.u\" = [1.1, 1.2]\n";
        let e = format!("{:#}", planned(spec).expect_err("200000 runs"));
        assert_eq!(
            e,
            "the spec asks for 200000 runs (cases x grid points x seeds); at most 100000 \
             runs in one sweep"
        );
        let cases: String = (0..=MAX_CASES)
            .map(|i| format!("[[case]]\nname = \"c{i}\"\n"))
            .collect();
        let e = format!(
            "{:#}",
            planned(&format!("seeds = 1\n{cases}")).expect_err("cases")
        );
        assert_eq!(e, "case: at most 1000 cases (got 1001)");
        let many: Vec<String> = (0..=MAX_SEEDS).map(|i| i.to_string()).collect();
        let e = format!(
            "{:#}",
            planned(&format!("seeds = [{}]\n", many.join(","))).expect_err("a long list")
        );
        assert!(
            e.starts_with("seeds: a list of 100001 seeds is not "),
            "{e}"
        );
    }

    #[test]
    fn a_seed_or_a_grid_value_listed_twice_is_refused() {
        let e = format!(
            "{:#}",
            planned("seeds = [1, 1]\n").expect_err("two identical runs")
        );
        assert_eq!(
            e,
            "seeds: 1 is in the list twice; the same seed is the same run"
        );
        let e = format!(
            "{:#}",
            planned("seeds = 1\n[grid]\n\"model.u\" = [1.1, 1.2, 1.1]\n").expect_err("twice")
        );
        assert_eq!(
            e,
            "grid key \"model.u\": value 1.1 is listed twice (entry 2); its runs would be the \
             same runs counted twice"
        );
    }

    #[test]
    fn a_spec_or_its_scenario_that_never_ends_is_refused_unread() {
        let e = load(Path::new("/dev/zero")).expect_err("an endless spec");
        assert!(e.downcast_ref::<UsageError>().is_some());
        assert_eq!(
            e.to_string(),
            "sweep spec /dev/zero: /dev/zero is not a regular file (a FIFO, a device or a \
             folder)"
        );
        let e = format!(
            "{:#}",
            plan("seeds = 1\nscenario = \"/dev/zero\"\n", Path::new("."))
                .expect_err("an endless scenario")
        );
        assert!(
            e.contains("scenario: /dev/zero is not a regular file"),
            "{e}"
        );
    }

    #[test]
    fn runs_are_cases_times_grid_points_times_seeds_in_a_fixed_order() {
        let p = planned(
            r#"
            seeds = [4, 5]
            [set]
            duration_s = 10.0
            [grid]
            "model.policy" = ["nod", "fixed"]
            "robots.count" = [2, 3, 4]
            [[case]]
            name = "a"
            [[case]]
            name = "b"
            set = { "model.u" = 1.1 }
            "#,
        )
        .expect("plans");
        assert_eq!(p.runs.len(), 2 * 2 * 3 * 2);
        assert_eq!(p.grid_keys, ["model.policy", "robots.count"]);
        // The grid's keys in the order written, not sorted.
        let reversed = planned("seeds = 1\n[grid]\n\"robots.count\" = [2]\n\"model.d\" = [1.0]\n")
            .expect("plans");
        assert_eq!(reversed.grid_keys, ["robots.count", "model.d"]);
        let r = &p.runs[7];
        assert_eq!((r.index, r.case.as_str(), r.seed), (7, "a", 5));
        // Point 3 of (nod, fixed) x (2, 3, 4), the second seed.
        assert_eq!(r.point, ["fixed", "2"]);
        assert_eq!(r.scenario.model.policy, Policy::Fixed);
        assert_eq!(r.scenario.robots.count, 2);
        assert_eq!(r.scenario.duration_s, 10.0);
        assert_eq!(p.runs[12].case, "b");
        // What names a run in its row follows the same numbering.
        for r in &p.runs {
            let mut cells = vec![r.index.to_string(), r.case.clone()];
            cells.extend(r.point.iter().cloned());
            cells.push(r.seed.to_string());
            assert_eq!(p.identity.cells(r.index), Some(cells));
        }
        assert_eq!(p.identity.cells(p.runs.len()), None);
        assert_eq!(p.runs[12].scenario.model.u, 1.1);
        assert_eq!(p.runs[0].scenario.model.u, 1.3);
        // The same sweep written otherwise (sections in another order, sub-tables for
        // dotted keys) is the same sweep; any change of a run makes another.
        let again = planned(
            r#"
            seeds = [4, 5]
            [grid]
            model.policy = ["nod", "fixed"]
            robots.count = [2, 3, 4]
            [set]
            duration_s = 10.0
            [[case]]
            name = "a"
            [[case]]
            name = "b"
            [case.set.model]
            u = 1.1
            "#,
        )
        .expect("plans");
        assert_eq!(again.fingerprint, p.fingerprint);
        let other = planned("seeds = [4, 5]\n[set]\nduration_s = 11.0\n").expect("plans");
        assert_ne!(other.fingerprint, p.fingerprint);
    }

    #[test]
    fn a_bad_value_is_refused_before_any_run_naming_the_case_the_point_and_the_field() {
        let err = planned(
            r#"
            seeds = 2
            [grid]
            "model.sigma" = [0.1, -1.0]
            "#,
        )
        .expect_err("accepted");
        let msg = format!("{err:#}");
        assert!(
            msg.contains(
                "case \"base\" at [model.sigma = -1.0]: grid key \"model.sigma\": value -1.0 \
                 must be a finite number"
            ),
            "{msg}"
        );
        // Each refusal names the key where the user wrote it, the value and what is
        // allowed; none shows the scenario the sweep built, which the user never wrote.
        refused_as(&[
            (
                "seeds = 1\n[grid]\n\"model.policy\" = [\"nod\", \"no-such-policy\"]",
                "case \"base\" at [model.policy = \"no-such-policy\"]: grid key \
                 \"model.policy\": value \"no-such-policy\" is not one of nod, threshold, \
                 response-threshold, fixed, random",
            ),
            (
                "seeds = 1\n[[case]]\nname = \"k\"\nset = { \"model.policy\" = \"greedy\" }",
                "case \"k\" set key \"model.policy\": value \"greedy\" is not one of nod,",
            ),
            (
                "seeds = 1\n[set]\n\"robots.count\" = \"many\"",
                "set key \"robots.count\": value \"many\" is refused: invalid type: string \
                 \"many\", expected u32",
            ),
            (
                "seeds = 1\n[set]\n\"robots.count\" = 0",
                "set key \"robots.count\": value 0 must be 1 to 10000",
            ),
            (
                "seeds = 1\n[set]\n\"model.nope\" = 1",
                "set key \"model.nope\": nope is not a field of model (expected one of `d`,",
            ),
            (
                "seeds = 1\n[set]\nnope = 1",
                "set key \"nope\": nope is not a field of the scenario (expected one of `name`,",
            ),
            (
                "seeds = 1\n[set]\n\"name.x\" = 1",
                "set key \"name.x\": value 1 is refused: name is a value of the scenario, not \
                 a section",
            ),
        ]);
        // The spec's own text is the user's: there, a line number helps.
        let msg = format!("{:#}", planned("seeds = 1\nfoo = 2").expect_err("foo"));
        assert!(msg.contains("line 2") && msg.contains("foo"), "{msg}");
    }

    /// Each spec `text` is refused with a message containing its `needle`, and none shows
    /// the scenario the sweep built, which the user never wrote.
    fn refused_as(cases: &[(&str, &str)]) {
        for &(text, needle) in cases {
            let msg = format!("{:#}", planned(text).expect_err(text));
            assert!(msg.contains(needle), "{text}:\n{msg}\nwants\n{needle}");
            assert!(!msg.contains("TOML parse error"), "{text}: {msg}");
        }
    }

    #[test]
    fn a_bad_seed_list_grid_value_or_sweep_key_is_refused_naming_it_as_written() {
        refused_as(&[
            (
                "seeds = 0",
                "seeds: value 0 is not a count from 1 to 100000 (seeds 1 to N) or a non-empty list",
            ),
            ("seeds = \"ten\"", "seeds: value \"ten\" is not a count"),
            ("seeds = [1, -2]", "seeds: -2 in the list is not a seed"),
            (
                "seeds = 1\n[grid]\n\"model.u\" = []",
                "grid key \"model.u\": value [] is not a non-empty list",
            ),
            (
                "seeds = 1\n[grid]\n\"model.u\" = 1.1",
                "grid key \"model.u\": value 1.1 is not a non-empty list",
            ),
            (
                "seeds = 1\n[set]\n\"sweep.kill_share\" = 0.2",
                "set key \"sweep.kill_share\": value 0.2 needs \"sweep.kill_at_s\" too",
            ),
            (
                "seeds = 1\n[set]\n\"sweep.kill_share\" = 1.5\n\"sweep.kill_at_s\" = 1.0",
                "set key \"sweep.kill_share\": value 1.5 must be a number in [0, 1)",
            ),
            (
                "seeds = 1\n[grid]\n\"sweep.robots\" = [10, -3]",
                "grid key \"sweep.robots\": value -3 must be a whole number of robots, 1 to \
                 10000",
            ),
            (
                "seeds = 1\n[set]\n\"sweep.link_loss\" = \"half\"",
                "set key \"sweep.link_loss\": value \"half\" must be a probability in [0, 1]",
            ),
            (
                "seeds = 1\n[set]\n\"sweep.speed\" = 1",
                "set key \"sweep.speed\": not a key of the sweep (those are sweep.robots, \
                 sweep.kill_share, sweep.kill_at_s, sweep.link_loss)",
            ),
            // Valid alone, not together: the case and the point where they meet.
            (
                "seeds = 1\n[grid]\nduration_s = [120.0, 30.0]\n[[case]]\nname = \"killed\"\n\
                 set = { \"sweep.kill_share\" = 0.2, \"sweep.kill_at_s\" = 60.0 }",
                "case \"killed\" at [duration_s = 30.0]: case \"killed\" set key \
                 \"sweep.kill_at_s\": value 60.0 must be before the end of the run \
                 (duration_s = 30 s)",
            ),
            (
                "seeds = 1\n[grid]\n\"arena.half_width_m\" = [1.6, 0.5]",
                "case \"base\" at [arena.half_width_m = 0.5]: the scenario with the spec's \
                 values (\"arena.half_width_m\" = 0.5) is refused: patches:",
            ),
        ]);
    }

    #[test]
    fn dotted_keys_and_sub_tables_set_the_same_field_and_shards_partition_the_runs() {
        let quoted = planned("seeds = 1\n[set]\n\"model.u\" = 1.1\n").expect("plans");
        let bare = planned("seeds = 1\n[set]\nmodel.u = 1.1\n").expect("plans");
        let section = planned("seeds = 1\n[set.model]\nu = 1.1\n").expect("plans");
        assert_eq!(quoted.fingerprint, bare.fingerprint);
        assert_eq!(quoted.fingerprint, section.fingerprint);
        assert_eq!(bare.runs[0].scenario.model.u, 1.1);
        // The rest of [model] is the scenario's.
        assert_eq!(bare.runs[0].scenario.model.d, 1.0);
        let shards: Vec<Shard> = (0..3).map(|i| Shard { index: i, count: 3 }).collect();
        for run in 0..20 {
            assert_eq!(shards.iter().filter(|s| s.holds(run)).count(), 1);
        }
        assert_eq!(Shard::parse("2/3"), Ok(shards[2]));
        for bad in ["3/3", "1", "a/2", "0/0"] {
            assert!(Shard::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn link_loss_sets_bernoulli_loss_both_ways() {
        let p = planned("seeds = 1\n[grid]\n\"sweep.link_loss\" = [0.0, 0.25]\n").expect("plans");
        let l = p.runs[1].scenario.links;
        assert_eq!(
            l.observations,
            nodswarm_world_core::scenario::Loss::Bernoulli { loss: 0.25 }
        );
        assert_eq!(l.commands, l.observations);
        assert_eq!(p.runs[1].point, ["0.25"]);
        let err = format!(
            "{:#}",
            planned("seeds = 1\n[set]\n\"sweep.link_loss\" = 2").expect_err("2")
        );
        assert!(err.contains("probability"), "{err}");
    }

    #[test]
    fn a_kill_removes_the_share_of_agents_the_seed_picks_at_the_tick_of_its_time() {
        let p = planned(
            r#"
            seeds = [1, 2]
            [set]
            "sweep.kill_share" = 0.25
            "sweep.kill_at_s" = 60.0
            "sweep.robots" = 100
            "#,
        )
        .expect("plans");
        let (a, b) = (&p.runs[0], &p.runs[1]);
        assert_eq!(a.scenario.robots.count, 100);
        let ka = a.kill.as_ref().expect("a kill");
        assert_eq!((ka.ids.len(), ka.tick), (25, 1200));
        assert!(ka.ids.windows(2).all(|w| w[0] < w[1]) && ka.ids[24] < 100);
        // Another seed, other agents; the same seed, the same ones.
        assert_ne!(ka.ids, b.kill.as_ref().expect("a kill").ids);
        assert_eq!(ka, &kill_of(&a.scenario, 0.25, 60.0));
    }
}
