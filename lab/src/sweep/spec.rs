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
//! A `[tune]` section adds tuning runs (settings of some policies tried on tuning seeds)
//! after the ordinary runs, and held-out runs (each winner on `seeds`) after those: see
//! `TuneIdentity` and `sweep::tune`.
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
    /// Tuning: settings of some policies tried on tuning seeds, the winner run on `seeds`.
    #[serde(default)]
    tune: Option<TuneFile>,
}

/// `[tune]` as written (`TuneSpec` once checked).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TuneFile {
    /// A count N (seeds 1001 to 1000 + N) or a list: read by hand, so that a bad one is named.
    seeds: toml::Value,
    objective: String,
    direction: String,
    budget: i64,
    /// Policy name to its table of keys, each with the list of values to try.
    #[serde(default)]
    policy: toml::Table,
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
    /// The stage of the sweep the run belongs to (`Stage::Ordinary` without `[tune]`).
    pub stage: Stage,
    /// The tuned setting the run tries, as its `tuned` cell writes it (empty if none).
    pub tuned: String,
}

/// Which stage of a sweep a run belongs to: its cell in the `stage` column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// A run of the spec's cases, grid and seeds (an empty cell).
    Ordinary,
    /// A setting of a tuned policy tried on a tuning seed (`tuning`).
    Tuning,
    /// The winning setting on a held-out seed (`held-out`).
    HeldOut,
}

impl Stage {
    /// The run's cell in the `stage` column.
    pub fn cell(self) -> &'static str {
        match self {
            Stage::Ordinary => "",
            Stage::Tuning => "tuning",
            Stage::HeldOut => "held-out",
        }
    }
}

/// Which way the tuning objective is better.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    Lower,
    Higher,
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
    /// The ordinary runs, then the tuning runs; the held-out runs are made once the
    /// winners are known (`Plan::held_out`).
    pub runs: Vec<Planned>,
    /// A checksum of every run's scenario and faults: two plans with the same are the
    /// same sweep (shards of one sweep must agree on it to be merged).
    pub fingerprint: String,
    /// What names each run in its row, by run number.
    pub identity: Identity,
    /// What the held-out runs are made from, with a `[tune]` section.
    pub tune: Option<TunePlan>,
}

/// Each tuned case and grid point's settings, ready to run on the held-out seeds.
#[derive(Debug, Clone)]
pub struct TunePlan {
    /// By tuned point (in `TuneIdentity::points` order), each setting in the order drawn.
    candidates: Vec<Vec<AtPoint>>,
}

impl Plan {
    /// The number of runs of the sweep, held-out runs included.
    pub fn runs_total(&self) -> usize {
        self.identity.runs_total()
    }

    /// The held-out runs: each tuned point's setting `winners[point]` (an index into the
    /// settings drawn) on every held-out seed; none without `[tune]`.
    pub fn held_out(&self, winners: &[usize]) -> Result<Vec<Planned>> {
        let Some(tune) = &self.tune else {
            return Ok(Vec::new());
        };
        let mut runs = Vec::new();
        for (point, candidates) in tune.candidates.iter().enumerate() {
            let winner = winners.get(point).copied().unwrap_or(usize::MAX);
            let at = candidates.get(winner).with_context(|| {
                format!("tuned point {point}: no setting {winner} among those drawn")
            })?;
            for (i, &seed) in self.identity.seeds.iter().enumerate() {
                runs.push(planned(at, seed, self.identity.held_out_run(point, i)));
            }
        }
        Ok(runs)
    }
}

/// What names each run of a sweep in its row of `runs.csv` (run number, case, grid
/// values, seed), kept in the results folder so that a resume or a merge can tell a row
/// of this sweep from one edited or brought from elsewhere: runs are numbered case by
/// case, point by point (the last key fastest), seed by seed.
///
/// With `[tune]`, the ordinary runs are followed by the tuning runs (tuned point by
/// point, setting by setting in the order drawn, tuning seed by tuning seed), then the
/// held-out runs (tuned point by point, held-out seed by seed), and every row has the
/// cells `stage` and `tuned` before its seed.
#[derive(Debug, Clone, PartialEq, serde::Serialize, Deserialize)]
pub struct Identity {
    pub cases: Vec<String>,
    /// Each grid key's values, as the table writes them.
    pub grid: Vec<Vec<String>>,
    /// The seeds of the ordinary runs, and of the held-out runs with `[tune]`.
    pub seeds: Vec<u64>,
    /// The tuning, with a `[tune]` section (absent from `sweep.json` without one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tune: Option<Box<TuneIdentity>>,
}

/// What a sweep's `[tune]` asks for, as `sweep.json` keeps it: enough to name every
/// tuning and held-out run and to choose the winners from the rows.
#[derive(Debug, Clone, PartialEq, serde::Serialize, Deserialize)]
pub struct TuneIdentity {
    /// The `runs.csv` column the settings are judged on.
    pub objective: String,
    pub direction: Direction,
    /// Settings tried per tuned point.
    pub budget: usize,
    /// The tuning seeds.
    pub seeds: Vec<u64>,
    /// The tuned cases and grid points, in the order of their ordinary runs.
    pub points: Vec<TunedPoint>,
}

/// A case and grid point whose policy is tuned, and the settings tried there.
#[derive(Debug, Clone, PartialEq, serde::Serialize, Deserialize)]
pub struct TunedPoint {
    pub case: String,
    /// The grid's values, as the table writes them.
    pub point: Vec<String>,
    pub policy: String,
    /// The settings tried, in the order drawn, as the `tuned` column writes them.
    pub settings: Vec<String>,
}

/// Where a run beyond the ordinary ones lies: its tuned point, its setting (None for a
/// held-out run, whose setting is the winner) and its seed.
struct TunedRun {
    point: usize,
    setting: Option<usize>,
    seed: u64,
}

impl TuneIdentity {
    fn tuning_runs(&self) -> usize {
        self.points.len() * self.budget * self.seeds.len()
    }

    /// The `j`-th run after the ordinary ones, `held_out` the held-out seeds.
    fn locate(&self, j: usize, held_out: &[u64]) -> Option<TunedRun> {
        let per_point = self.budget * self.seeds.len();
        if j < self.tuning_runs() {
            let within = j % per_point;
            return Some(TunedRun {
                point: j / per_point,
                setting: Some(within / self.seeds.len()),
                seed: self.seeds[within % self.seeds.len()],
            });
        }
        let k = j - self.tuning_runs();
        let point = k / held_out.len().max(1);
        (point < self.points.len()).then(|| TunedRun {
            point,
            setting: None,
            seed: held_out[k % held_out.len()],
        })
    }
}

impl Identity {
    fn ordinary_runs(&self) -> usize {
        self.cases.len() * self.grid.iter().map(Vec::len).product::<usize>() * self.seeds.len()
    }

    /// The number of runs: the ordinary ones, then the tuning and held-out runs.
    pub fn runs_total(&self) -> usize {
        self.ordinary_runs()
            + self
                .tune
                .as_ref()
                .map_or(0, |t| t.tuning_runs() + t.points.len() * self.seeds.len())
    }

    /// The number of the first held-out run (the number of runs without `[tune]`).
    pub fn first_held_out_run(&self) -> usize {
        self.ordinary_runs() + self.tune.as_ref().map_or(0, |t| t.tuning_runs())
    }

    /// The run of tuned point `point`'s setting `setting` on tuning seed number `seed`.
    pub fn tuning_run(&self, point: usize, setting: usize, seed: usize) -> usize {
        let (budget, seeds) = self
            .tune
            .as_ref()
            .map_or((0, 0), |t| (t.budget, t.seeds.len()));
        self.ordinary_runs() + (point * budget + setting) * seeds + seed
    }

    /// The held-out run of tuned point `point` on held-out seed number `seed`.
    pub fn held_out_run(&self, point: usize, seed: usize) -> usize {
        self.first_held_out_run() + point * self.seeds.len() + seed
    }

    /// The first cells of run `run`'s row (run, case, one per grid key, then with
    /// `[tune]` its stage and setting, then its seed), or None if the sweep has no such
    /// run. A held-out run's setting is the winner, chosen from the rows: its cell here
    /// is empty, and `names` takes any of the settings tried at its point.
    pub fn cells(&self, run: usize) -> Option<Vec<String>> {
        let ordinary = self.ordinary_runs();
        if run < ordinary {
            let mut cells = self.ordinary_cells(run)?;
            if self.tune.is_some() {
                let seed = cells.len() - 1;
                cells.splice(seed..seed, [String::new(), String::new()]);
            }
            return Some(cells);
        }
        let tune = self.tune.as_ref()?;
        let at = tune.locate(run - ordinary, &self.seeds)?;
        let point = &tune.points[at.point];
        let mut cells = vec![run.to_string(), point.case.clone()];
        cells.extend(point.point.iter().cloned());
        match at.setting {
            Some(s) => cells.extend([Stage::Tuning.cell().into(), point.settings[s].clone()]),
            None => cells.extend([Stage::HeldOut.cell().into(), String::new()]),
        }
        cells.push(at.seed.to_string());
        Some(cells)
    }

    /// Whether `found`, the first cells of a row numbered `run`, name that run of this
    /// sweep (`cells`; a held-out run's setting may be any of those tried at its point).
    pub fn names(&self, run: usize, found: &[String]) -> bool {
        let Some(cells) = self.cells(run) else {
            return false;
        };
        if cells.len() != found.len() {
            return false;
        }
        let held_out = self.tune.as_ref().and_then(|t| {
            let at = t.locate(run.checked_sub(self.ordinary_runs())?, &self.seeds)?;
            at.setting.is_none().then(|| &t.points[at.point].settings)
        });
        let tuned = cells.len() - 2;
        cells
            .iter()
            .zip(found)
            .enumerate()
            .all(|(i, (want, got))| match held_out {
                Some(settings) if i == tuned => settings.contains(got),
                _ => want == got,
            })
    }

    fn ordinary_cells(&self, run: usize) -> Option<Vec<String>> {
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
    let tune = spec
        .tune
        .as_ref()
        .map(|t| tune_of(t, &seeds, &grid))
        .transpose()?;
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
    let parts = SpecParts {
        base: &base,
        set: &spec.set,
        cases: &cases,
        grid: &grid,
        seeds: &seeds,
        named_cases,
        match_random_rate: spec.match_random_rate && !random_rate_in_grid,
    };
    let tuned_at = plan_ordinary(&mut runs, &parts, tune.as_ref())?;
    let tuning = match &tune {
        Some(t) => Some(plan_tuning(&mut runs, &parts, t, tuned_at)?),
        None => None,
    };
    let Runs {
        runs, mut hasher, ..
    } = runs;
    hasher.update(format!("{}", spec.match_random_rate).as_bytes());
    let (tune_identity, tune_plan) = tuning.unzip();
    if let Some(t) = &tune_identity {
        // The objective, the direction, the seeds and each point's settings: the winners
        // and the held-out runs follow from these and the tuning runs' scenarios.
        hasher.update(serde_json::to_string(t)?.as_bytes());
    }
    let identity = Identity {
        cases: cases.iter().map(|c| c.name.clone()).collect(),
        grid: grid
            .iter()
            .map(|(_, values)| values.iter().map(cell).collect())
            .collect(),
        seeds,
        tune: tune_identity.map(Box::new),
    };
    Ok(Plan {
        fingerprint: format!("{:08x}-{}", hasher.finalize(), identity.runs_total()),
        identity,
        grid_keys: grid.into_iter().map(|(k, _)| k).collect(),
        runs,
        tune: tune_plan,
    })
}

/// What the runs of a spec are planned from, checked.
struct SpecParts<'a> {
    base: &'a toml::Table,
    set: &'a toml::Table,
    cases: &'a [CaseFile],
    grid: &'a [(String, Vec<toml::Value>)],
    /// The seeds of the ordinary runs (and the held-out seeds).
    seeds: &'a [u64],
    /// The number of `[[case]]`s written.
    named_cases: usize,
    /// Whether random runs match NOD's rate, unless a case sets the rate itself.
    match_random_rate: bool,
}

/// Plans the ordinary runs into `runs`: case by case, point by point, seed by seed.
/// Returns the points whose policy `tune` tunes, in that order.
fn plan_ordinary(
    runs: &mut Runs,
    parts: &SpecParts<'_>,
    tune: Option<&TuneSpec>,
) -> Result<Vec<TunedAt>> {
    let mut tuned_at = Vec::new();
    for (case_i, case) in parts.cases.iter().enumerate() {
        for point in points(parts.grid) {
            let settings = settings_at(parts.set, case, parts.grid, &point);
            let (scenario, kill_share, kill_at_s) = realize_at(
                parts.base,
                &settings,
                case,
                parts.grid,
                &point,
                parts.named_cases,
            )?;
            let at_point = AtPoint {
                case: case.name.clone(),
                point: point.iter().map(cell).collect(),
                scenario,
                kill_share,
                kill_at_s,
                match_random_rate: parts.match_random_rate
                    && !case.set.contains_key("model.random_rate_per_s"),
                stage: Stage::Ordinary,
                tuned: String::new(),
            };
            for &seed in parts.seeds {
                runs.push_seed(&at_point, seed)?;
            }
            let policy = at_point.scenario.model.policy;
            if let Some(t) = tune.and_then(|t| t.policy_index(policy)) {
                tuned_at.push(TunedAt {
                    case: case_i,
                    point,
                    settings,
                    policy: t,
                    match_random_rate: at_point.match_random_rate,
                });
            }
        }
    }
    Ok(tuned_at)
}

/// `realize` at `point` of `case`; a refusal names the case and the point, unless it
/// says all there is to say: no grid, and no case named or the refusal names its case
/// already.
fn realize_at(
    base: &toml::Table,
    settings: &BTreeMap<String, Setting>,
    case: &CaseFile,
    grid: &[(String, Vec<toml::Value>)],
    point: &[toml::Value],
    named_cases: usize,
) -> Result<(Scenario, Option<f64>, f64)> {
    realize(base, settings).map_err(|e| {
        let own = format!("case \"{}\" set ", case.name);
        let whole = grid.is_empty() && (named_cases == 0 || e.to_string().starts_with(&own));
        if whole {
            e
        } else {
            e.context(point_label(case, grid, point))
        }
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
    lists_of(table, "grid")
}

/// The keys of `table` with their lists of values, in the order written: each a non-empty
/// list, no value listed twice; a refusal names the key as in `where_` ("grid").
fn lists_of(table: &toml::Table, where_: &str) -> Result<Vec<(String, Vec<toml::Value>)>> {
    let mut grid: Vec<(String, Vec<toml::Value>)> = Vec::new();
    for (key, values) in table {
        let values = match values {
            toml::Value::Array(a) if !a.is_empty() => a.clone(),
            other => anyhow::bail!(
                "{where_} key \"{key}\": value {other} is not a non-empty list; a {where_} key \
                 takes the list of values its runs take, as [{other}]"
            ),
        };
        if let Some((i, v)) = values
            .iter()
            .enumerate()
            .find(|(i, v)| values[..*i].contains(v))
        {
            anyhow::bail!(
                "{where_} key \"{key}\": value {v} is listed twice (entry {i}); its runs would \
                 be the same runs counted twice"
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

/// One case at one grid point (and one tuned setting), its scenario built: what each of
/// its seeds' runs is made from.
#[derive(Debug, Clone)]
struct AtPoint {
    case: String,
    /// The grid's values, as the table writes them.
    point: Vec<String>,
    scenario: Scenario,
    kill_share: Option<f64>,
    kill_at_s: f64,
    match_random_rate: bool,
    stage: Stage,
    tuned: String,
}

/// The run numbered `index`: `at`'s scenario with `seed`, its kill drawn from the seed.
fn planned(at: &AtPoint, seed: u64, index: usize) -> Planned {
    let scenario = Scenario {
        seed,
        ..at.scenario.clone()
    };
    let kill = at
        .kill_share
        .map(|share| kill_of(&scenario, share, at.kill_at_s));
    Planned {
        index,
        case: at.case.clone(),
        point: at.point.clone(),
        seed,
        scenario,
        kill,
        match_random_rate: at.match_random_rate,
        stage: at.stage,
        tuned: at.tuned.clone(),
    }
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
    fn push_seed(&mut self, at: &AtPoint, seed: u64) -> Result<()> {
        let run = planned(at, seed, self.runs.len());
        let canonical = toml::to_string(&run.scenario).context("scenario to TOML")?;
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
        self.hasher.update(format!("{:?}", run.kill).as_bytes());
        self.runs.push(run);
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
    /// A setting tried for this policy (`[tune.policy.NAME]`).
    Tune(&'static str),
}

impl std::fmt::Display for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Source::Set => f.write_str("set"),
            Source::Case(name) => write!(f, "case \"{name}\" set"),
            Source::Grid => f.write_str("grid"),
            Source::Tune(policy) => write!(f, "tune policy \"{policy}\""),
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
pub(crate) fn kill_of(scenario: &Scenario, share: f64, at_s: f64) -> Kill {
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

/// One setting drawn from a tuned policy's search space: (key, value) pairs, in the order
/// of its keys.
type Drawn = Vec<(String, toml::Value)>;

/// `[tune]`, checked: the tuning seeds, the objective, and per tuned policy the settings
/// drawn from its search space.
#[derive(Debug)]
struct TuneSpec {
    seeds: Vec<u64>,
    objective: String,
    direction: Direction,
    budget: usize,
    /// Per tuned policy, in the order written, its `budget` settings in the order drawn,
    /// each as (key, value) pairs.
    policies: Vec<(Policy, Vec<Drawn>)>,
}

impl TuneSpec {
    fn policy_index(&self, policy: Policy) -> Option<usize> {
        self.policies.iter().position(|(p, _)| *p == policy)
    }
}

/// The first tuning seed of `[tune] seeds = N`, less one: N means seeds 1001 to 1000 + N.
const TUNE_SEEDS_FROM: u64 = 1000;

/// Checks `[tune]` against the held-out `seeds` and the grid, and draws each policy's
/// settings.
fn tune_of(
    file: &TuneFile,
    held_out: &[u64],
    grid: &[(String, Vec<toml::Value>)],
) -> Result<TuneSpec> {
    let seeds = tune_seeds_of(&file.seeds)?;
    let both: Vec<String> = seeds
        .iter()
        .filter(|s| held_out.contains(s))
        .map(u64::to_string)
        .collect();
    if !both.is_empty() {
        anyhow::bail!(
            "tune.seeds: seed{} {} {} also held-out (`seeds`): a setting would be judged on a \
             seed it was chosen on; take tuning seeds apart from the held-out ones",
            if both.len() > 1 { "s" } else { "" },
            both.join(", "),
            if both.len() > 1 { "are" } else { "is" },
        );
    }
    if !crate::sweep::metrics::COLUMNS.contains(&file.objective.as_str()) {
        anyhow::bail!(
            "tune.objective: \"{}\" is not a figure of runs.csv (one of {})",
            file.objective,
            crate::sweep::metrics::COLUMNS.join(", ")
        );
    }
    let direction = match file.direction.as_str() {
        "lower" => Direction::Lower,
        "higher" => Direction::Higher,
        other => anyhow::bail!("tune.direction: \"{other}\" is not \"lower\" or \"higher\""),
    };
    let budget = usize::try_from(file.budget)
        .ok()
        .filter(|b| (1..=MAX_RUNS).contains(b))
        .with_context(|| {
            format!(
                "tune.budget: value {} is not a number of settings from 1 to {MAX_RUNS}",
                file.budget
            )
        })?;
    if file.policy.is_empty() {
        anyhow::bail!(
            "tune: no policy to tune; add [tune.policy.NAME] with a list of values per key"
        );
    }
    let mut policies = Vec::new();
    for (name, table) in &file.policy {
        policies.push(tuned_policy(name, table, budget, grid)?);
    }
    Ok(TuneSpec {
        seeds,
        objective: file.objective.clone(),
        direction,
        budget,
        policies,
    })
}

/// `[tune] seeds`: a count N, seeds 1001 to 1000 + N, or a list as `seeds` takes.
fn tune_seeds_of(value: &toml::Value) -> Result<Vec<u64>> {
    match value {
        toml::Value::Integer(n) if (1..=MAX_SEEDS as i64).contains(n) => {
            Ok((TUNE_SEEDS_FROM + 1..=TUNE_SEEDS_FROM + *n as u64).collect())
        }
        toml::Value::Integer(n) => anyhow::bail!(
            "tune.seeds: value {n} is not a count from 1 to {MAX_SEEDS} (seeds 1001 to \
             1000 + N) or a list of seeds"
        ),
        other => seeds_of(other).map_err(|e| anyhow::anyhow!("tune.{e:#}")),
    }
}

/// One `[tune.policy.NAME]`: the policy, and `budget` settings drawn from the product of
/// its lists by a shuffle seeded from its name (the whole space, shuffled, when it has
/// exactly `budget` points).
fn tuned_policy(
    name: &str,
    table: &toml::Value,
    budget: usize,
    grid: &[(String, Vec<toml::Value>)],
) -> Result<(Policy, Vec<Drawn>)> {
    let all: Vec<&str> = Policy::ALL.iter().map(|p| p.name()).collect();
    let policy = Policy::from_name(name).with_context(|| {
        format!(
            "tune.policy: \"{name}\" is not a policy (one of {})",
            all.join(", ")
        )
    })?;
    let where_ = format!("tune policy \"{name}\"");
    let table = table
        .as_table()
        .with_context(|| format!("{where_}: not a table of keys, each with a list of values"))?;
    let space = lists_of(&flattened(table.clone()), &where_)?;
    if space.is_empty() {
        anyhow::bail!("{where_}: no key to tune");
    }
    for (key, _) in &space {
        if key == "model.policy" {
            anyhow::bail!("{where_} key \"{key}\": the policy is what is tuned, not a setting");
        }
        if grid.iter().any(|(k, _)| k == key) {
            anyhow::bail!(
                "{where_} key \"{key}\": is a grid key too; a setting tried would replace the \
                 grid point's value"
            );
        }
    }
    let sizes: Vec<String> = space.iter().map(|(_, v)| v.len().to_string()).collect();
    let size = space
        .iter()
        .try_fold(1usize, |n, (_, v)| n.checked_mul(v.len()))
        .filter(|n| *n <= u32::MAX as usize)
        .with_context(|| {
            format!(
                "{where_}: a search space of {} points is too large",
                sizes.join(" x ")
            )
        })?;
    if size < budget {
        anyhow::bail!(
            "{where_}: its search space has {size} settings ({} values), fewer than the \
             budget of {budget}: every tuned policy tries `budget` settings; give it more \
             values or lower the budget",
            sizes.join(" x ")
        );
    }
    let mut rng = ChaCha8Rng::seed_from_u64(u64::from(crc32fast::hash(name.as_bytes())));
    let mut picks = rand::seq::index::sample(&mut rng, size, budget).into_vec();
    rand::seq::SliceRandom::shuffle(picks.as_mut_slice(), &mut rng);
    let drawn = picks.into_iter().map(|i| space_point(&space, i)).collect();
    Ok((policy, drawn))
}

/// Point `index` of the product of `space`'s lists, the last key varying fastest.
fn space_point(
    space: &[(String, Vec<toml::Value>)],
    mut index: usize,
) -> Vec<(String, toml::Value)> {
    let mut point: Vec<(String, toml::Value)> = space
        .iter()
        .rev()
        .map(|(key, values)| {
            let v = values[index % values.len()].clone();
            index /= values.len();
            (key.clone(), v)
        })
        .collect();
    point.reverse();
    point
}

/// A setting as the `tuned` column writes it: `key = value` pairs joined by ", ".
fn tuned_label(setting: &[(String, toml::Value)]) -> String {
    let pairs: Vec<String> = setting
        .iter()
        .map(|(k, v)| format!("{k} = {}", cell(v)))
        .collect();
    pairs.join(", ")
}

/// An ordinary case and grid point whose policy is tuned.
struct TunedAt {
    case: usize,
    point: Vec<toml::Value>,
    settings: BTreeMap<String, Setting>,
    /// Its policy's index in `TuneSpec::policies`.
    policy: usize,
    match_random_rate: bool,
}

/// Plans the tuning runs after the ordinary ones in `runs`: at each tuned point, each
/// setting drawn, each tuning seed; returns what names them and the held-out runs'
/// makings.
fn plan_tuning(
    runs: &mut Runs,
    ctx: &SpecParts<'_>,
    tune: &TuneSpec,
    tuned_at: Vec<TunedAt>,
) -> Result<(TuneIdentity, TunePlan)> {
    for (i, (policy, _)) in tune.policies.iter().enumerate() {
        if !tuned_at.iter().any(|t| t.policy == i) {
            anyhow::bail!(
                "tune policy \"{}\": no run of the spec has this policy (model.policy)",
                policy.name()
            );
        }
    }
    let per_point = tune.budget * tune.seeds.len() + ctx.seeds.len();
    let total = tuned_at
        .len()
        .checked_mul(per_point)
        .and_then(|n| n.checked_add(runs.runs.len()))
        .filter(|n| *n <= MAX_RUNS);
    runs.runs_n = total.with_context(|| {
        format!(
            "the spec asks for {} ordinary runs and {} tuned points of {per_point} runs \
             each; at most {MAX_RUNS} runs in one sweep",
            runs.runs.len(),
            tuned_at.len()
        )
    })?;
    let mut points = Vec::new();
    let mut candidates = Vec::new();
    for t in tuned_at {
        let (policy, drawn) = &tune.policies[t.policy];
        let case = &ctx.cases[t.case];
        let mut at_point = Vec::new();
        for setting in drawn {
            let at = candidate(ctx, &t, *policy, setting)?;
            for &seed in &tune.seeds {
                runs.push_seed(&at, seed)?;
            }
            at_point.push(AtPoint {
                stage: Stage::HeldOut,
                ..at
            });
        }
        points.push(TunedPoint {
            case: case.name.clone(),
            point: t.point.iter().map(cell).collect(),
            policy: policy.name().to_string(),
            settings: at_point.iter().map(|a| a.tuned.clone()).collect(),
        });
        candidates.push(at_point);
    }
    let identity = TuneIdentity {
        objective: tune.objective.clone(),
        direction: tune.direction,
        budget: tune.budget,
        seeds: tune.seeds.clone(),
        points,
    };
    Ok((identity, TunePlan { candidates }))
}

/// The tuned point `t` with `setting` applied over its own settings: a tuning run's
/// making, refused as the grid's values are, with the case and the point.
fn candidate(
    ctx: &SpecParts<'_>,
    t: &TunedAt,
    policy: Policy,
    setting: &[(String, toml::Value)],
) -> Result<AtPoint> {
    let case = &ctx.cases[t.case];
    let mut settings = t.settings.clone();
    for (key, value) in setting {
        let s = Setting {
            key: key.clone(),
            value: value.clone(),
            source: Source::Tune(policy.name()),
        };
        settings.insert(key.clone(), s);
    }
    let (scenario, kill_share, kill_at_s) = realize(ctx.base, &settings)
        .map_err(|e| e.context(point_label(case, ctx.grid, &t.point)))?;
    Ok(AtPoint {
        case: case.name.clone(),
        point: t.point.iter().map(cell).collect(),
        scenario,
        kill_share,
        kill_at_s,
        match_random_rate: t.match_random_rate
            && !setting.iter().any(|(k, _)| k == "model.random_rate_per_s"),
        stage: Stage::Tuning,
        tuned: tuned_label(setting),
    })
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
    /// A small spec with a `[tune]` section `tune` (its `[tune.policy.*]` tables after it).
    fn tuned_spec(tune: &str) -> String {
        format!(
            "seeds = [1, 2]\n[set]\nduration_s = 10.0\n[grid]\n\
             \"model.policy\" = [\"nod\", \"threshold\"]\n{tune}"
        )
    }

    const THRESHOLD: &str = "[tune]\nseeds = [11, 12, 13]\nobjective = \"wasted_travel_m\"\n\
         direction = \"lower\"\nbudget = 2\n[tune.policy.threshold]\n\
         \"model.q_min\" = [1.1, 1.3, 1.5]\n";

    #[test]
    fn a_tuned_spec_plans_the_ordinary_runs_as_before_then_the_tuning_runs() {
        let plain = planned(&tuned_spec("")).expect("plans");
        let tuned = planned(&tuned_spec(THRESHOLD)).expect("plans");
        // 2 policies x 2 seeds ordinary; threshold's 2 settings x 3 tuning seeds; its 2
        // held-out seeds.
        assert_eq!(plain.runs_total(), 4);
        assert_eq!(tuned.runs.len(), 4 + 6);
        assert_eq!(tuned.runs_total(), 4 + 6 + 2);
        assert!(plain.identity.tune.is_none() && plain.tune.is_none());
        for (a, b) in plain.runs.iter().zip(&tuned.runs) {
            assert_eq!((a.index, &a.case, a.seed), (b.index, &b.case, b.seed));
            assert_eq!(
                toml::to_string(&a.scenario).ok(),
                toml::to_string(&b.scenario).ok()
            );
            assert_eq!(b.stage, Stage::Ordinary);
            // The same identity, with the two empty cells before the seed.
            let mut cells = plain.identity.cells(a.index).expect("cells");
            cells.splice(3..3, [String::new(), String::new()]);
            assert_eq!(tuned.identity.cells(b.index), Some(cells));
        }
        assert_ne!(plain.fingerprint, tuned.fingerprint);
        let t = tuned.identity.tune.as_ref().expect("tune");
        assert_eq!(t.points.len(), 1);
        assert_eq!(t.points[0].policy, "threshold");
        let settings = &t.points[0].settings;
        assert_eq!(settings.len(), 2);
        assert_ne!(settings[0], settings[1]);
        for (j, r) in tuned.runs[4..].iter().enumerate() {
            // Setting by setting, tuning seed by tuning seed.
            assert_eq!(r.stage, Stage::Tuning);
            assert_eq!(r.tuned, settings[j / 3]);
            assert_eq!(r.seed, [11, 12, 13][j % 3]);
            assert_eq!(r.policy(), Policy::Threshold);
            let q: f64 = r.tuned["model.q_min = ".len()..].parse().expect("a value");
            assert_eq!(r.scenario.model.q_min, q);
            let cells = tuned.identity.cells(r.index).expect("cells");
            assert_eq!(
                cells[3..],
                ["tuning".to_string(), r.tuned.clone(), r.seed.to_string()]
            );
        }
        // The held-out runs take the winner; their row may name any setting tried.
        let held = tuned.held_out(&[1]).expect("held out");
        assert_eq!(
            held.iter().map(|r| (r.index, r.seed)).collect::<Vec<_>>(),
            [(10, 1), (11, 2)]
        );
        assert_eq!(held[0].tuned, settings[1]);
        let mut row = tuned.identity.cells(10).expect("cells");
        row[4] = settings[0].clone();
        assert!(tuned.identity.names(10, &row));
        row[4] = "model.q_min = 9".into();
        assert!(!tuned.identity.names(10, &row));
        // The draw is the spec's: the same again.
        let again = planned(&tuned_spec(THRESHOLD)).expect("plans");
        assert_eq!(again.fingerprint, tuned.fingerprint);
        assert_eq!(again.identity, tuned.identity);
        // A space of exactly `budget` points is tried whole.
        let whole =
            planned(&tuned_spec(&THRESHOLD.replace("budget = 2", "budget = 3"))).expect("plans");
        let mut tried = whole.identity.tune.expect("tune").points[0]
            .settings
            .clone();
        tried.sort();
        assert_eq!(
            tried,
            [
                "model.q_min = 1.1",
                "model.q_min = 1.3",
                "model.q_min = 1.5"
            ]
        );
    }

    #[test]
    fn a_bad_tune_section_is_refused_naming_what_is_wrong() {
        let spec = |tune: &str| tuned_spec(tune);
        let cases = [
            (
                spec(&THRESHOLD.replace("[11, 12, 13]", "[2, 3, 1]")),
                "tune.seeds: seeds 2, 1 are also held-out (`seeds`)".to_string(),
            ),
            (
                spec(&THRESHOLD.replace("budget = 2", "budget = 4")),
                "tune policy \"threshold\": its search space has 3 settings (3 values), fewer \
                 than the budget of 4"
                    .into(),
            ),
            (
                spec(&THRESHOLD.replace("policy.threshold", "policy.greedy")),
                "tune.policy: \"greedy\" is not a policy (one of nod, threshold, \
                 response-threshold, fixed, random)"
                    .into(),
            ),
            (
                spec(&THRESHOLD.replace("wasted_travel_m", "travel")),
                "tune.objective: \"travel\" is not a figure of runs.csv (one of robots,".into(),
            ),
            (
                spec(&THRESHOLD.replace("policy.threshold", "policy.fixed")),
                "tune policy \"fixed\": no run of the spec has this policy".into(),
            ),
            (
                spec(&THRESHOLD.replace("1.3, 1.5", "1.3, -1.0")),
                "case \"base\" at [model.policy = \"threshold\"]: tune policy \"threshold\" key \
                 \"model.q_min\": value -1.0"
                    .into(),
            ),
            (
                spec(&THRESHOLD.replace("1.3, 1.5", "1.3, 1.1")),
                "tune policy \"threshold\" key \"model.q_min\": value 1.1 is listed twice".into(),
            ),
            (
                spec(&THRESHOLD.replace("\"model.q_min\"", "\"model.policy\"")),
                "tune policy \"threshold\" key \"model.policy\": the policy is what is tuned"
                    .into(),
            ),
            (
                spec(&THRESHOLD.replace("\"lower\"", "\"less\"")),
                "tune.direction: \"less\" is not \"lower\" or \"higher\"".into(),
            ),
        ];
        for (text, needle) in &cases {
            let msg = format!("{:#}", planned(text).expect_err(needle));
            assert!(
                msg.contains(needle.as_str()),
                "{text}:\n{msg}\nwants\n{needle}"
            );
        }
    }
}
