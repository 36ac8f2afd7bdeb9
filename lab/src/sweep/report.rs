//! `nodswarm sweep --report`: `report.md` and one plot per figure, from a results folder's
//! `runs.csv`. Runs are grouped by everything that identifies them but the policy and the
//! seed (`Grouping`: the case and the other grid values). Within a group each figure is
//! given per policy as its mean over seeds with a 95 % confidence interval (Student's t;
//! for durations a percentile bootstrap, which stays at or above 0). NOD is set against
//! each baseline paired by seed where both ran the same seeds (the mean of the per-seed
//! differences with its t interval, and Hedges' g_z), by Welch's test where they did not;
//! for times of something that may not happen in a run, the share of runs in which it did
//! is compared by McNemar's exact test. All of a group's p-values are adjusted together by
//! Holm's step-down method, and a difference counts only when its adjusted p is below 0.05.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use nodswarm_protocol::Policy;
use plotters::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use statrs::distribution::{Binomial, ContinuousCDF, DiscreteCDF, StudentsT};

use crate::plots::{plot_err, save_both};
use crate::sweep::table;

/// Which way a figure is better, for the verdicts.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Better {
    Higher,
    Lower,
    /// Neither: reported, not judged.
    Neither,
}

/// A figure the report compares: its column in `runs.csv`, what it is, which way is better.
#[derive(Debug)]
struct Figure {
    column: &'static str,
    what: &'static str,
    better: Better,
}

impl Figure {
    /// A duration (a column in seconds, named `..._s`): its interval stays at or above 0.
    fn is_duration(&self) -> bool {
        self.column.ends_with("_s")
    }

    /// A time of something that may not happen in a run: its mean is over the runs where
    /// it did, and the share of those runs is reported and compared.
    fn is_settling(&self) -> bool {
        SETTLING.contains(&self.column)
    }
}

/// Shorthand for the entries of `FIGURES`.
const fn figure(column: &'static str, what: &'static str, better: Better) -> Figure {
    Figure {
        column,
        what,
        better,
    }
}

/// The figures the report compares, in the order of its tables; those `runs.csv` has no
/// column for (an older sweep's) are left out.
const FIGURES: [Figure; 16] = [
    figure(
        "collection_per_min",
        "pieces collected per minute",
        Better::Higher,
    ),
    figure(
        "allocation_error",
        "allocation error by position, mean over the run",
        Better::Lower,
    ),
    figure(
        "allocation_error_end",
        "allocation error by position, last quarter",
        Better::Lower,
    ),
    figure(
        "allocation_error_opinion",
        "allocation error counted by opinion",
        Better::Lower,
    ),
    figure("intake_regret", "intake regret", Better::Lower),
    figure(
        "intake_regret_after_event",
        "intake regret after the trash event",
        Better::Lower,
    ),
    figure("pieces_per_m", "pieces collected per metre", Better::Higher),
    figure(
        "event_collected_30s",
        "event pieces collected within 30 s",
        Better::Higher,
    ),
    figure(
        "event_collected_60s",
        "event pieces collected within 60 s",
        Better::Higher,
    ),
    figure(
        "event_first_arrival_s",
        "first arrival at the trash event (s)",
        Better::Lower,
    ),
    figure(
        "patch_switches_per_robot_min",
        "patch switches per robot per minute",
        Better::Neither,
    ),
    figure(
        "wasted_travel_m",
        "travel between the patches per robot (m)",
        Better::Lower,
    ),
    figure(
        "first_switch_s",
        "a robot's first opinion switch (s)",
        Better::Neither,
    ),
    figure(
        "realloc_after_event_s",
        "re-allocation after the trash event (s)",
        Better::Lower,
    ),
    figure(
        "realloc_after_kill_s",
        "re-allocation after the kill (s)",
        Better::Lower,
    ),
    figure(
        "dispersal_s",
        "dispersal of the start cluster (s)",
        Better::Lower,
    ),
];

/// The figures that are times of something that may not happen in a run (an empty cell
/// where it did not).
const SETTLING: [&str; 4] = [
    "realloc_after_event_s",
    "realloc_after_kill_s",
    "event_first_arrival_s",
    "first_switch_s",
];

/// The level below which an adjusted p-value makes a difference count.
const ALPHA: f64 = 0.05;

/// How many means the bootstrap of a duration's interval resamples.
const BOOTSTRAP_RESAMPLES: usize = 10_000;

/// The bootstrap's fixed seed, so that a report is the same each time it is written.
const BOOTSTRAP_SEED: u64 = 20_240_601;

/// A 95 % confidence interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interval {
    pub lo: f64,
    pub hi: f64,
}

/// A sample's size, mean and standard deviation, and the 95 % interval of its mean (none
/// for a single value).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub n: usize,
    pub mean: f64,
    pub sd: f64,
    pub interval: Option<Interval>,
}

impl Estimate {
    /// The interval's ends, or the mean twice where there is no interval (for the plots).
    fn bounds(&self) -> (f64, f64) {
        self.interval
            .map_or((self.mean, self.mean), |i| (i.lo, i.hi))
    }
}

/// The 97.5 % quantile of Student's t with `df` degrees of freedom.
fn t975(df: f64) -> f64 {
    StudentsT::new(0.0, 1.0, df).map_or(f64::NAN, |t| t.inverse_cdf(0.975))
}

/// The two-sided p-value of the t statistic `t` with `df` degrees of freedom.
fn t_p(t: f64, df: f64) -> f64 {
    StudentsT::new(0.0, 1.0, df).map_or(f64::NAN, |d| 2.0 * d.cdf(-t.abs()))
}

/// Hedges' small-sample correction of a standardised difference with `df` degrees of
/// freedom, in its usual approximation 1 - 3 / (4 df - 1).
fn hedges_correction(df: f64) -> f64 {
    1.0 - 3.0 / (4.0 * df - 1.0)
}

/// Size, mean and sample standard deviation (0 for one value); none for no values.
fn mean_sd(xs: &[f64]) -> Option<(usize, f64, f64)> {
    let n = xs.len();
    if n == 0 {
        return None;
    }
    let mean = xs.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return Some((n, mean, 0.0));
    }
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    Some((n, mean, var.sqrt()))
}

/// The mean with its Student t interval (n - 1 degrees of freedom; none for one value).
pub fn estimate(xs: &[f64]) -> Option<Estimate> {
    let (n, mean, sd) = mean_sd(xs)?;
    let interval = (n >= 2).then(|| {
        let half = t975((n - 1) as f64) * sd / (n as f64).sqrt();
        Interval {
            lo: mean - half,
            hi: mean + half,
        }
    });
    Some(Estimate {
        n,
        mean,
        sd,
        interval,
    })
}

/// The mean of a duration with its percentile bootstrap interval (none for one value):
/// the interval lies within the sample's range, so never below 0 for times.
pub fn duration_estimate(xs: &[f64]) -> Option<Estimate> {
    let (n, mean, sd) = mean_sd(xs)?;
    let interval = (n >= 2).then(|| bootstrap_mean(xs, BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED));
    Some(Estimate {
        n,
        mean,
        sd,
        interval,
    })
}

/// The percentile bootstrap interval of the mean of `xs` (not empty): the 2.5 % and
/// 97.5 % points of the means of `resamples` samples drawn from `xs` with replacement,
/// by a generator seeded with `seed`.
fn bootstrap_mean(xs: &[f64], resamples: usize, seed: u64) -> Interval {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = xs.len();
    let mut means: Vec<f64> = (0..resamples)
        .map(|_| (0..n).map(|_| xs[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    // With 10 000 means: the 251st and the 9750th, 250 outside each end.
    let lo = means[resamples * 25 / 1000];
    let hi = means[(resamples * 975).div_ceil(1000).saturating_sub(1)];
    Interval { lo, hi }
}

/// How NOD and a baseline were compared.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Design {
    /// By seed: the mean of the per-seed differences.
    Paired,
    /// Unpaired: the difference of the means, by Welch's test.
    Welch,
}

/// NOD against a baseline in one figure: the difference (NOD minus baseline) with its
/// 95 % half-width, its two-sided p-value and a standardised effect size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contrast {
    pub design: Design,
    /// The pairs (paired), or NOD's and the baseline's runs (Welch).
    pub n: (usize, usize),
    pub diff: f64,
    pub half: f64,
    /// None when the difference has no spread (a t statistic of 0 / 0 or x / 0).
    pub p: Option<f64>,
    /// Hedges' g_z (paired) or g (Welch); none when the spread is 0 (undefined), or, for
    /// the paired g_z, for fewer than 3 pairs (its correction is 0 at 1 df).
    pub g: Option<f64>,
}

/// NOD against a baseline paired by seed, from the per-seed differences (NOD minus
/// baseline): their mean with its Student t interval (n - 1 df), the paired t test's p,
/// and g_z = mean / sd of the differences times Hedges' correction at n - 1 df.
pub fn paired(diffs: &[f64]) -> Option<Contrast> {
    let (n, mean, sd) = mean_sd(diffs)?;
    if n < 2 {
        return None;
    }
    let df = (n - 1) as f64;
    let se = sd / (n as f64).sqrt();
    let spread = se > 0.0;
    Some(Contrast {
        design: Design::Paired,
        n: (n, n),
        diff: mean,
        half: if spread { t975(df) * se } else { 0.0 },
        p: spread.then(|| t_p(mean / se, df)),
        g: (spread && n >= 3).then(|| mean / sd * hedges_correction(df)),
    })
}

/// NOD (`a`) against a baseline (`b`) unpaired: the difference of the means with its
/// Welch interval (Welch-Satterthwaite df), Welch's p, and Hedges' g (the difference over
/// the pooled standard deviation, times the correction at n1 + n2 - 2 df).
pub fn welch(a: &Estimate, b: &Estimate) -> Option<Contrast> {
    if a.n < 2 || b.n < 2 {
        return None;
    }
    let (na, nb) = (a.n as f64, b.n as f64);
    let (va, vb) = (a.sd * a.sd / na, b.sd * b.sd / nb);
    let diff = a.mean - b.mean;
    let se = (va + vb).sqrt();
    let df = (va + vb).powi(2) / (va * va / (na - 1.0) + vb * vb / (nb - 1.0));
    let spread = se > 0.0;
    let pooled = (((na - 1.0) * a.sd * a.sd + (nb - 1.0) * b.sd * b.sd) / (na + nb - 2.0)).sqrt();
    Some(Contrast {
        design: Design::Welch,
        n: (a.n, b.n),
        diff,
        half: if spread { t975(df) * se } else { 0.0 },
        p: spread.then(|| t_p(diff / se, df)),
        g: (pooled > 0.0).then(|| diff / pooled * hedges_correction(na + nb - 2.0)),
    })
}

/// The share of paired runs in which something happened, NOD against a baseline, and
/// McNemar's exact p of the difference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Share {
    /// The seeds both ran.
    pub pairs: usize,
    /// Of those, the runs in which it happened: NOD's and the baseline's.
    pub settled: (usize, usize),
    pub p: f64,
}

/// McNemar's exact test: the two-sided binomial p (success 1/2) of the discordant pairs,
/// `only_a` in which only the first settled and `only_b` in which only the second did.
pub fn mcnemar_exact(only_a: usize, only_b: usize) -> f64 {
    let n = only_a + only_b;
    if n == 0 {
        return 1.0;
    }
    let fewer = only_a.min(only_b) as u64;
    Binomial::new(0.5, n as u64).map_or(f64::NAN, |b| (2.0 * b.cdf(fewer)).min(1.0))
}

/// Holm's step-down adjustment of `ps`, in their order: the i-th smallest of the m
/// p-values (i from 1) times m - i + 1, at most 1, and never below the adjusted value of
/// a smaller one.
pub fn holm(ps: &[f64]) -> Vec<f64> {
    let m = ps.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&i, &j| ps[i].total_cmp(&ps[j]));
    let mut adjusted = vec![1.0; m];
    let mut floor: f64 = 0.0;
    for (rank, &i) in order.iter().enumerate() {
        floor = floor.max(((m - rank) as f64 * ps[i]).min(1.0));
        adjusted[i] = floor;
    }
    adjusted
}

/// "better", "worse", "higher", "lower" or "no clear difference" for NOD, by the sign of
/// the difference and its adjusted p-value; "no test" where there is no p.
fn verdict(diff: f64, p_adjusted: Option<f64>, better: Better) -> &'static str {
    let Some(p) = p_adjusted else {
        return "no test";
    };
    if p >= ALPHA || p.is_nan() {
        return "no clear difference";
    }
    match better {
        Better::Neither if diff > 0.0 => "NOD higher",
        Better::Neither => "NOD lower",
        Better::Higher if diff > 0.0 => "**NOD better**",
        Better::Lower if diff < 0.0 => "**NOD better**",
        _ => "**NOD worse**",
    }
}

/// A group of runs: the case and the grid values other than the policy.
type Group = String;

/// Each policy's estimate of one figure in one group.
type PolicyEstimates = Vec<(Policy, Estimate)>;

/// One policy's runs in a group.
type PolicyRuns<'a> = (Policy, Vec<&'a table::Record>);

/// Runs by group, then by policy (in `Policy::ALL` order).
type Grouped<'a> = BTreeMap<Group, BTreeMap<usize, PolicyRuns<'a>>>;

/// A grid key other than the policy that `runs.csv` has a column for: (column, key).
type OtherKey<'a> = (usize, &'a String);

/// A figure the report shows in a group: its entry in `FIGURES` and its column.
type Present = (&'static Figure, usize);

/// Each group's figures by policy, in the order of the groups' first runs: what the plots
/// are drawn from.
type Estimates = BTreeMap<&'static str, Vec<(Group, PolicyEstimates)>>;

/// The end of a tuned group's label: the held-out runs of the tuned settings, with the
/// ordinary runs of the policies that have nothing tuned.
const TUNED_GROUP: &str = ", tuned (held-out seeds)";

/// How runs are grouped: which columns name a run's group, and which runs are left out.
/// The one place that decides a run's group from the manifest's columns.
#[derive(Debug)]
struct Grouping<'m> {
    case: usize,
    policy: usize,
    /// The seed's column: runs are paired by it.
    seed: Option<usize>,
    /// The grid keys besides the case and the policy.
    others: Vec<OtherKey<'m>>,
    /// A tuned spec's `stage` column (sweep/tune.rs): tuning runs are left out, and the
    /// runs of a tuned setting on the held-out seeds are a group of their own, so that
    /// tuned runs are compared with tuned runs.
    stage: Option<usize>,
}

impl<'m> Grouping<'m> {
    /// The grouping of the manifest's runs: by case and every grid key but the policy.
    fn new(m: &'m table::Manifest) -> Result<Self> {
        Ok(Grouping {
            case: column(&m.columns, "case").context("runs.csv: no case column")?,
            policy: column(&m.columns, "policy").context("runs.csv: no policy column")?,
            seed: column(&m.columns, "seed"),
            others: other_grid_keys(m),
            stage: column(&m.columns, "stage"),
        })
    }

    /// Whether run `r` is a tuning run.
    fn is_tuning(&self, r: &table::Record) -> bool {
        self.stage.is_some_and(|s| r[s] == "tuning")
    }

    /// Whether run `r` ran a tuned setting on a held-out seed.
    fn is_held_out(&self, r: &table::Record) -> bool {
        self.stage.is_some_and(|s| r[s] == "held-out")
    }

    /// Run `r`'s group, or none for a run the report leaves out (a tuning run).
    fn key(&self, r: &table::Record) -> Option<Group> {
        if self.is_tuning(r) {
            return None;
        }
        let mut label = r[self.case].clone();
        for (i, k) in &self.others {
            let _ = write!(label, ", {k} = {}", r[*i]);
        }
        if self.is_held_out(r) {
            label.push_str(TUNED_GROUP);
        }
        Some(label)
    }

    /// What the introduction says the runs are grouped by.
    fn described(&self) -> String {
        let mut s = "case".to_string();
        for (_, k) in &self.others {
            let _ = write!(s, ", `{k}`");
        }
        s
    }
}

/// Writes `out/report.md` and its plots from `out`'s `runs.csv`.
pub fn write(out: &Path) -> Result<()> {
    let (m, all_rows) = table::read(out)?;
    let grouping = Grouping::new(&m)?;
    // Tuning (`[tune]`, sweep/tune.rs): the tuning runs are left out of the comparison
    // (`Grouping::key`) and of the plots against a grid key.
    let rows: BTreeMap<usize, table::Record> = all_rows
        .iter()
        .filter(|(_, r)| !grouping.is_tuning(r))
        .map(|(k, r)| (*k, r.clone()))
        .collect();
    let held_out = rows.values().any(|r| grouping.is_held_out(r));
    let (order, grouped) = group_runs(&rows, &grouping)?;
    let runs = grouped
        .values()
        .flat_map(|g| g.values())
        .map(|(_, rs)| rs.len())
        .sum();
    let mut md = introduction(runs, &m.fingerprint, &grouping);
    let mut estimates: Estimates = BTreeMap::new();
    for label in &order {
        let section = Section {
            columns: &m.columns,
            seed: grouping.seed,
            label,
            by_policy: &grouped[label],
        };
        group_section(&mut md, &mut estimates, &section);
    }
    plots_by_group(&mut md, out, &estimates)?;
    // One numeric grid key besides the policy (a loss rate, a count): each figure against
    // it, case by case, a line per policy.
    if let [(key_column, key)] = grouping.others[..] {
        let numeric = rows.values().all(|r| r[key_column].parse::<f64>().is_ok());
        // (Tuning: not with held-out runs, which these plots would pool with the ordinary.)
        if numeric && !held_out {
            let against = Against {
                rows: &rows,
                grouped: &grouped,
                columns: &m.columns,
                case: grouping.case,
                key_column,
                key,
            };
            plots_against_key(&mut md, out, &against)?;
        }
    }
    // Tuning: the settings tried and the winners (sweep/tune.rs).
    if let Some(section) = crate::sweep::tune::summary(&m, &all_rows)? {
        md.push_str(&section);
    }
    let path = out.join("report.md");
    std::fs::write(&path, md).with_context(|| format!("cannot write {}", path.display()))?;
    println!("report: {}", path.display());
    Ok(())
}

/// The position of column `name` in `runs.csv`.
fn column(columns: &[String], name: &str) -> Option<usize> {
    columns.iter().position(|c| c == name)
}

/// A run's figure in `column`, if it has one (an empty cell is an undefined figure).
fn value(r: &table::Record, column: usize) -> Option<f64> {
    r[column].parse::<f64>().ok()
}

/// The grid keys that group the runs besides the case: all but the policy.
fn other_grid_keys(m: &table::Manifest) -> Vec<OtherKey<'_>> {
    m.grid_keys
        .iter()
        .filter(|k| k.as_str() != "model.policy")
        .filter_map(|k| column(&m.columns, k).map(|i| (i, k)))
        .collect()
}

/// The runs by group and policy, and the groups in the order of their first run.
fn group_runs<'a>(
    rows: &'a BTreeMap<usize, table::Record>,
    grouping: &Grouping<'_>,
) -> Result<(Vec<Group>, Grouped<'a>)> {
    let mut order: Vec<Group> = Vec::new();
    let mut grouped: Grouped = BTreeMap::new();
    for r in rows.values() {
        let Some(label) = grouping.key(r) else {
            continue;
        };
        if !order.contains(&label) {
            order.push(label.clone());
        }
        let name = &r[grouping.policy];
        let p = Policy::from_name(name)
            .with_context(|| format!("runs.csv: unknown policy {name:?}"))?;
        let rank = Policy::ALL
            .iter()
            .position(|q| *q == p)
            .unwrap_or(usize::MAX);
        grouped
            .entry(label)
            .or_default()
            .entry(rank)
            .or_insert((p, Vec::new()))
            .1
            .push(r);
    }
    // A policy with nothing tuned (no held-out runs in a tuned group) joins the tuned group
    // with its ordinary runs: the same scenario on the same seeds, at its only setting.
    for label in &order {
        let Some(base) = label.strip_suffix(TUNED_GROUP) else {
            continue;
        };
        let untuned: Vec<(usize, PolicyRuns<'a>)> = grouped.get(base).map_or(Vec::new(), |b| {
            b.iter()
                .filter(|(rank, _)| !grouped[label].contains_key(rank))
                .map(|(rank, runs)| (*rank, runs.clone()))
                .collect()
        });
        grouped.entry(label.clone()).or_default().extend(untuned);
    }
    Ok((order, grouped))
}

/// The report's title and the paragraph on how to read it.
fn introduction(runs: usize, fingerprint: &str, grouping: &Grouping<'_>) -> String {
    format!(
        "# Sweep report\n\n{runs} runs of sweep `{fingerprint}`, grouped by {}.\n\n\
         Each figure, per policy: the mean over seeds [95 % confidence interval: Student's \
         t with n - 1 df; for durations, the figures in seconds, the 2.5 % and 97.5 % \
         points of a percentile bootstrap of the mean, 10 000 resamples from a fixed seed, \
         so never below 0]; `[-]` for a single run. Runs where a figure is undefined are \
         left out of its mean: `n = k` counts those that have it, and for the times of \
         something that may not happen (re-allocation, first arrival at the event, first \
         switch) `k/n` is how many of the n runs it happened in.\n\n\
         NOD against each baseline, paired by seed where both ran at least 2 of the same \
         seeds with the figure: the mean of the per-seed differences (NOD minus baseline) \
         [95 % t interval, n - 1 df] and g_z, the mean over the standard deviation of the \
         differences times Hedges' correction 1 - 3 / (4 df - 1) (df = n - 1; at least 3 \
         pairs). Otherwise Welch: the difference of the means [Welch interval] and Hedges' \
         g (over the pooled standard deviation, df = n1 + n2 - 2). An effect size whose \
         spread is 0 is undefined. For the times that may not happen, the share of paired \
         runs in which it did is compared by McNemar's exact test (two-sided binomial on \
         the discordant pairs). The p shown is adjusted by Holm's step-down method over \
         all of a group's comparisons (every figure and share against every baseline); a \
         verdict (better, worse, higher, lower) needs an adjusted p below 0.05, and a \
         difference with no spread has no test. Figure definitions: \
         docs/experiments.md.\n",
        grouping.described()
    )
}

/// What a group's section is made from.
struct Section<'s, 'a> {
    columns: &'s [String],
    seed: Option<usize>,
    label: &'s Group,
    by_policy: &'s BTreeMap<usize, PolicyRuns<'a>>,
}

/// One group's section: its table of estimates per policy, then NOD against each
/// baseline; each estimate is kept in `estimates` for the plots.
fn group_section(md: &mut String, estimates: &mut Estimates, s: &Section<'_, '_>) {
    let _ = writeln!(md, "## {}\n", s.label);
    let present = figures_present(s.columns, s.by_policy);
    estimates_table(md, estimates, s, &present);
    let nod = s.by_policy.values().find(|(p, _)| *p == Policy::Nod);
    if let Some((_, nod_runs)) = nod {
        let nod = Side::new(nod_runs, s.seed);
        contrasts_table(md, &present, &nod, s);
    }
    let _ = writeln!(md);
}

/// The figures a group shows: those in `runs.csv` that at least one of its runs has.
fn figures_present(
    columns: &[String],
    by_policy: &BTreeMap<usize, PolicyRuns<'_>>,
) -> Vec<Present> {
    FIGURES
        .iter()
        .filter_map(|f| column(columns, f.column).map(|c| (f, c)))
        .filter(|(_, c)| {
            by_policy
                .values()
                .any(|(_, rs)| rs.iter().any(|r| value(r, *c).is_some()))
        })
        .collect()
}

/// A table header: `first` columns, then one per heading.
fn header(md: &mut String, first: &str, rule: &str, headings: &[String]) {
    let _ = write!(md, "{first}");
    for h in headings {
        let _ = write!(md, " {h} |");
    }
    let _ = writeln!(md, "\n{rule}{}", "---|".repeat(headings.len()));
}

/// The estimate of figure `f` from its values: a duration's by the bootstrap.
fn estimate_of(f: &Figure, xs: &[f64]) -> Option<Estimate> {
    if f.is_duration() {
        duration_estimate(xs)
    } else {
        estimate(xs)
    }
}

/// The values of the figure in column `c` of the runs that have it.
fn values(runs: &[&table::Record], c: usize) -> Vec<f64> {
    runs.iter().filter_map(|r| value(r, c)).collect()
}

/// Four significant digits, the interval, and how many runs have the figure.
fn estimate_cell(f: &Figure, e: Option<&Estimate>, runs: usize) -> String {
    let mut cell = match e {
        None => "-".to_string(),
        Some(e) => match e.interval {
            Some(i) => format!("{} [{}, {}]", num(e.mean), num(i.lo), num(i.hi)),
            None => format!("{} [-]", num(e.mean)),
        },
    };
    let k = e.map_or(0, |e| e.n);
    if f.is_settling() {
        let _ = write!(cell, ", {k}/{runs}");
    } else if e.is_some() && k < runs {
        let _ = write!(cell, " n = {k}");
    }
    cell
}

/// The group's table of each policy's mean over seeds with its interval, figure by
/// figure; each estimate is kept in `estimates` for the plots.
fn estimates_table(
    md: &mut String,
    estimates: &mut Estimates,
    s: &Section<'_, '_>,
    present: &[Present],
) {
    let headings: Vec<String> = present.iter().map(|(f, _)| f.what.to_string()).collect();
    header(md, "| policy | runs |", "|---|---|", &headings);
    for (p, runs) in s.by_policy.values() {
        let _ = write!(md, "| {p} | {} |", runs.len());
        for (f, c) in present {
            let e = estimate_of(f, &values(runs, *c));
            let _ = write!(md, " {} |", estimate_cell(f, e.as_ref(), runs.len()));
            if let Some(e) = e {
                let slot = estimates.entry(f.column).or_default();
                match slot.iter_mut().find(|(g, _)| g == s.label) {
                    Some((_, v)) => v.push((*p, e)),
                    None => slot.push((s.label.clone(), vec![(*p, e)])),
                }
            }
        }
        let _ = writeln!(md);
    }
}

/// One policy's runs in a group, and the same by seed where its seeds name its runs
/// (none without a seed column or with a seed run twice: then it cannot be paired).
struct Side<'r, 'a> {
    runs: &'r [&'a table::Record],
    by_seed: Option<BTreeMap<&'a str, &'a table::Record>>,
}

impl<'r, 'a> Side<'r, 'a> {
    fn new(runs: &'r [&'a table::Record], seed: Option<usize>) -> Self {
        let by_seed = seed.and_then(|s| {
            let mut by: BTreeMap<&'a str, &'a table::Record> = BTreeMap::new();
            runs.iter()
                .all(|r| by.insert(r[s].as_str(), *r).is_none())
                .then_some(by)
        });
        Side { runs, by_seed }
    }

    /// This side's and `other`'s runs of the seeds both ran, if both can be paired.
    fn pairs(&self, other: &Side<'_, 'a>) -> Option<Vec<(&'a table::Record, &'a table::Record)>> {
        let (a, b) = (self.by_seed.as_ref()?, other.by_seed.as_ref()?);
        Some(
            a.iter()
                .filter_map(|(s, ra)| b.get(s).map(|rb| (*ra, *rb)))
                .collect(),
        )
    }
}

/// NOD against a baseline in the figure in column `c`: paired by seed on the seeds where
/// both have it if there are at least 2, else Welch over all their runs that have it.
fn value_contrast(
    f: &Figure,
    nod: &Side<'_, '_>,
    base: &Side<'_, '_>,
    c: usize,
) -> Option<Contrast> {
    if let Some(pairs) = nod.pairs(base) {
        let diffs: Vec<f64> = pairs
            .iter()
            .filter_map(|(a, b)| Some(value(a, c)? - value(b, c)?))
            .collect();
        if diffs.len() >= 2 {
            return paired(&diffs);
        }
    }
    welch(
        &estimate_of(f, &values(nod.runs, c))?,
        &estimate_of(f, &values(base.runs, c))?,
    )
}

/// NOD against a baseline in how often the time in column `c` happened, on the seeds both
/// ran; none if they cannot be paired or share no seed.
fn share_contrast(nod: &Side<'_, '_>, base: &Side<'_, '_>, c: usize) -> Option<Share> {
    let pairs = nod.pairs(base)?;
    if pairs.is_empty() {
        return None;
    }
    let happened: Vec<(bool, bool)> = pairs
        .iter()
        .map(|(a, b)| (value(a, c).is_some(), value(b, c).is_some()))
        .collect();
    let count = |want: (bool, bool)| happened.iter().filter(|h| **h == want).count();
    let (only_nod, only_base) = (count((true, false)), count((false, true)));
    Some(Share {
        pairs: pairs.len(),
        settled: (
            happened.iter().filter(|h| h.0).count(),
            happened.iter().filter(|h| h.1).count(),
        ),
        p: mcnemar_exact(only_nod, only_base),
    })
}

/// One column of the contrasts table: a figure's values, or the share of runs in which
/// a time happened.
#[derive(Debug, Clone, Copy)]
enum Test {
    Value,
    Share,
}

/// One cell of the contrasts table.
#[derive(Debug)]
enum Outcome {
    /// NOD or the baseline has no value.
    Missing,
    /// Values, too few to compare.
    TooFew,
    Value(Contrast),
    Share(Share),
}

impl Outcome {
    /// The unadjusted p-value, for Holm's family.
    fn p(&self) -> Option<f64> {
        match self {
            Outcome::Value(c) => c.p,
            Outcome::Share(s) => Some(s.p),
            _ => None,
        }
    }
}

/// The cell of `test` of figure `f` (column `c`), NOD against a baseline.
fn outcome(test: Test, f: &Figure, nod: &Side<'_, '_>, base: &Side<'_, '_>, c: usize) -> Outcome {
    match test {
        Test::Share => share_contrast(nod, base, c).map_or(Outcome::Missing, Outcome::Share),
        Test::Value => {
            if values(nod.runs, c).is_empty() || values(base.runs, c).is_empty() {
                Outcome::Missing
            } else {
                value_contrast(f, nod, base, c).map_or(Outcome::TooFew, Outcome::Value)
            }
        }
    }
}

/// The p-value as shown: three decimals, or "< 0.001".
fn p_text(p: f64) -> String {
    if p < 0.001 {
        "< 0.001".into()
    } else {
        format!("{p:.3}")
    }
}

/// A cell's text, with its Holm-adjusted p-value.
fn outcome_cell(o: &Outcome, f: &Figure, p_adjusted: Option<f64>) -> String {
    let p = p_adjusted.map_or("none (no spread)".to_string(), p_text);
    match o {
        Outcome::Missing => "-".into(),
        Outcome::TooFew => "too few runs".into(),
        Outcome::Value(c) => {
            let (design, g) = match c.design {
                Design::Paired => (format!("paired, {} seeds", c.n.0), "g_z"),
                Design::Welch => (format!("Welch, {} and {} runs", c.n.0, c.n.1), "g"),
            };
            format!(
                "{} [{}, {}], {design}, {g} = {}, p = {p}, {}",
                num(c.diff),
                num(c.diff - c.half),
                num(c.diff + c.half),
                c.g.map_or("undefined".to_string(), num),
                verdict(c.diff, p_adjusted, f.better)
            )
        }
        Outcome::Share(s) => {
            // Happening is better where a shorter time is; otherwise neither.
            let better = match f.better {
                Better::Lower => Better::Higher,
                _ => Better::Neither,
            };
            let diff = s.settled.0 as f64 - s.settled.1 as f64;
            format!(
                "{}/{n} against {}/{n}, McNemar p = {p}, {}",
                s.settled.0,
                s.settled.1,
                verdict(diff, p_adjusted, better),
                n = s.pairs
            )
        }
    }
}

/// The group's table of NOD against each baseline, figure by figure (and for the times
/// that may not happen, the share that happened), the p-values adjusted together.
fn contrasts_table(md: &mut String, present: &[Present], nod: &Side<'_, '_>, s: &Section<'_, '_>) {
    let mut tests: Vec<(Test, &Figure, usize)> = Vec::new();
    for (f, c) in present {
        tests.push((Test::Value, f, *c));
        if f.is_settling() {
            tests.push((Test::Share, f, *c));
        }
    }
    let baselines: Vec<(Policy, Vec<Outcome>)> = s
        .by_policy
        .values()
        .filter(|(p, _)| *p != Policy::Nod)
        .map(|(p, runs)| {
            let base = Side::new(runs, s.seed);
            let cells = tests
                .iter()
                .map(|(t, f, c)| outcome(*t, f, nod, &base, *c))
                .collect();
            (*p, cells)
        })
        .collect();
    let raw: Vec<f64> = baselines
        .iter()
        .flat_map(|(_, cells)| cells.iter().filter_map(Outcome::p))
        .collect();
    let mut adjusted = holm(&raw).into_iter();
    let _ = writeln!(
        md,
        "\nNOD against each baseline (difference [95 % interval], design, effect size, \
         Holm-adjusted p, verdict; for the times that may not happen, also how many of the \
         paired seeds it happened in, NOD against the baseline):\n"
    );
    let headings: Vec<String> = tests
        .iter()
        .map(|(t, f, _)| match t {
            Test::Value => f.what.to_string(),
            Test::Share => format!("{}: happened", f.what),
        })
        .collect();
    header(md, "| baseline |", "|---|", &headings);
    for (p, cells) in &baselines {
        let _ = write!(md, "| {p} |");
        for (o, (_, f, _)) in cells.iter().zip(&tests) {
            // Holm's values come in the order the raw p-values were collected.
            let p_adjusted = o.p().and_then(|_| adjusted.next());
            let _ = write!(md, " {} |", outcome_cell(o, f, p_adjusted));
        }
        let _ = writeln!(md);
    }
}

/// The plots section: one plot per figure any group has, across the groups.
fn plots_by_group(md: &mut String, out: &Path, estimates: &Estimates) -> Result<()> {
    let _ = writeln!(md, "## Plots\n");
    for f in &FIGURES {
        let (name, what) = (f.column, f.what);
        if let Some(groups) = estimates.get(name) {
            plot(out, name, what, groups)?;
            let _ = writeln!(md, "![{what}](report-{name}.png)\n");
        }
    }
    Ok(())
}

/// What the plots against the one numeric grid key besides the policy are drawn from.
struct Against<'a> {
    rows: &'a BTreeMap<usize, table::Record>,
    grouped: &'a Grouped<'a>,
    columns: &'a [String],
    case: usize,
    key_column: usize,
    key: &'a str,
}

/// Each figure against the numeric grid key, case by case (in the order of their first
/// run), a line per policy that has at least two of its values.
fn plots_against_key(md: &mut String, out: &Path, a: &Against<'_>) -> Result<()> {
    let cases: Vec<String> = a.rows.values().fold(Vec::new(), |mut v, r| {
        if !v.contains(&r[a.case]) {
            v.push(r[a.case].clone());
        }
        v
    });
    for c in &cases {
        for f in &FIGURES {
            let (name, what) = (f.column, f.what);
            let Some(fcol) = column(a.columns, name) else {
                continue;
            };
            let lines = lines_against_key(a, c, f, fcol);
            if lines.is_empty() {
                continue;
            }
            let key = a.key;
            let stem = format!("report-{c}-{name}-vs-{}", key.replace(['.', '/'], "_"));
            plot_against(out, &stem, key, what, &lines)?;
            let _ = writeln!(md, "![{what} against {key}, {c}]({stem}.png)\n");
        }
    }
    Ok(())
}

/// Per policy (in `Policy::ALL` order), the estimate of the figure in `fcol` at each value
/// of the grid key, in case `c`, sorted by that value; policies with fewer than two values
/// are left out.
fn lines_against_key(
    a: &Against<'_>,
    c: &str,
    f: &Figure,
    fcol: usize,
) -> Vec<(Policy, Vec<(f64, Estimate)>)> {
    let mut lines: BTreeMap<usize, (Policy, Vec<(f64, Estimate)>)> = BTreeMap::new();
    for (rank, (p, runs)) in a.grouped.values().flat_map(|g| g.iter()) {
        let mut by_x: BTreeMap<u64, (f64, Vec<f64>)> = BTreeMap::new();
        for r in runs.iter().filter(|r| r[a.case] == c) {
            let (Ok(x), Some(y)) = (r[a.key_column].parse::<f64>(), value(r, fcol)) else {
                continue;
            };
            by_x.entry(x.to_bits()).or_insert((x, Vec::new())).1.push(y);
        }
        for (x, ys) in by_x.into_values() {
            if let Some(e) = estimate_of(f, &ys) {
                lines
                    .entry(*rank)
                    .or_insert((*p, Vec::new()))
                    .1
                    .push((x, e));
            }
        }
    }
    lines
        .into_values()
        .map(|(p, mut pts)| {
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            (p, pts)
        })
        .filter(|(_, pts)| pts.len() >= 2)
        .collect()
}

/// Four significant digits, without trailing zeros.
fn num(x: f64) -> String {
    if !x.is_finite() {
        return format!("{x}");
    }
    if x == 0.0 {
        return "0".into();
    }
    let digits = (3 - x.abs().log10().floor() as i32).clamp(0, 6) as usize;
    let s = format!("{x:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// The colour of a policy in every plot.
fn colour(p: Policy) -> RGBColor {
    match p {
        Policy::Nod => RGBColor(0, 0, 0),
        Policy::Threshold => RGBColor(200, 40, 40),
        Policy::ResponseThreshold => RGBColor(40, 90, 200),
        Policy::Fixed => RGBColor(120, 120, 120),
        Policy::Random => RGBColor(220, 150, 0),
    }
}

/// One figure across the groups: a dot per policy at its mean with its interval, the
/// policies side by side within each group.
fn plot(out: &Path, name: &str, what: &str, groups: &[(Group, PolicyEstimates)]) -> Result<()> {
    let (lo, hi) = groups.iter().flat_map(|(_, v)| v.iter()).fold(
        (f64::INFINITY, f64::NEG_INFINITY),
        |(a, b), (_, e)| {
            let (lo, hi) = e.bounds();
            (a.min(lo), b.max(hi))
        },
    );
    let pad = ((hi - lo) * 0.1).max(1e-9);
    let (lo, hi) = (lo.min(0.0) - pad * 0.2, hi + pad);
    let n = groups.len();
    let width = (240 + 110 * n as u32).min(2400);
    save_both!(out, format!("report-{name}"), (width, 520), |root| {
        draw(&root, what, groups, lo, hi)
    })
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    what: &str,
    groups: &[(Group, PolicyEstimates)],
    lo: f64,
    hi: f64,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let n = groups.len();
    let mut chart = ChartBuilder::on(root)
        .caption(what, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(60)
        .y_label_area_size(60)
        .build_cartesian_2d(-0.5..(n as f64 - 0.5), lo..hi)
        .map_err(plot_err)?;
    let labels: Vec<String> = groups.iter().map(|(g, _)| g.clone()).collect();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(n.max(1))
        .x_label_formatter(&|x| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < labels.len() {
                let l = &labels[i as usize];
                if l.len() > 24 {
                    format!("{}...", &l[..21])
                } else {
                    l.clone()
                }
            } else {
                String::new()
            }
        })
        .y_desc(what)
        .draw()
        .map_err(plot_err)?;
    for p in Policy::ALL {
        let k = Policy::ALL.iter().position(|q| *q == p).unwrap_or(0) as f64;
        let offset = (k - 2.0) * 0.15;
        let points: Vec<(f64, Estimate)> = groups
            .iter()
            .enumerate()
            .filter_map(|(i, (_, v))| {
                v.iter()
                    .find(|(q, _)| *q == p)
                    .map(|(_, e)| (i as f64 + offset, *e))
            })
            .collect();
        if points.is_empty() {
            continue;
        }
        let c = colour(p);
        chart
            .draw_series(points.iter().map(|(x, e)| {
                PathElement::new(
                    vec![(*x, e.bounds().0), (*x, e.bounds().1)],
                    c.stroke_width(2),
                )
            }))
            .map_err(plot_err)?;
        chart
            .draw_series(
                points
                    .iter()
                    .map(|(x, e)| Circle::new((*x, e.mean), 4, c.filled())),
            )
            .map_err(plot_err)?
            .label(p.name())
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, c.filled()));
    }
    crate::plots::legend(&mut chart)
}

/// A figure against a numeric grid key: per policy, its means joined by a line, with
/// their intervals.
fn plot_against(
    out: &Path,
    stem: &str,
    key: &str,
    what: &str,
    lines: &[(Policy, Vec<(f64, Estimate)>)],
) -> Result<()> {
    let pts = || lines.iter().flat_map(|(_, v)| v.iter());
    let (x0, x1) = pts().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (x, _)| {
        (a.min(*x), b.max(*x))
    });
    let (y0, y1) = pts().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (_, e)| {
        let (lo, hi) = e.bounds();
        (a.min(lo), b.max(hi))
    });
    let pad = ((y1 - y0) * 0.1).max(1e-9);
    let (y0, y1) = (y0.min(0.0), y1 + pad);
    let xpad = ((x1 - x0) * 0.05).max(1e-9);
    save_both!(out, stem, (800, 520), |root| {
        draw_against(&root, key, what, lines, (x0 - xpad)..(x1 + xpad), y0..y1)
    })
}

fn draw_against<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    key: &str,
    what: &str,
    lines: &[(Policy, Vec<(f64, Estimate)>)],
    xs: std::ops::Range<f64>,
    ys: std::ops::Range<f64>,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let mut chart = ChartBuilder::on(root)
        .caption(format!("{what} against {key}"), ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(xs, ys)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc(key)
        .y_desc(what)
        .draw()
        .map_err(plot_err)?;
    for (p, pts) in lines {
        let c = colour(*p);
        chart
            .draw_series(pts.iter().map(|(x, e)| {
                PathElement::new(
                    vec![(*x, e.bounds().0), (*x, e.bounds().1)],
                    c.stroke_width(1),
                )
            }))
            .map_err(plot_err)?;
        chart
            .draw_series(LineSeries::new(
                pts.iter().map(|(x, e)| (*x, e.mean)),
                c.stroke_width(2),
            ))
            .map_err(plot_err)?
            .label(p.name())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    crate::plots::legend(&mut chart)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The half-width of an estimate's interval, which is symmetric for Student's t.
    fn half(e: &Estimate) -> f64 {
        let i = e.interval.expect("an interval");
        assert!((i.hi - e.mean - (e.mean - i.lo)).abs() < 1e-9, "{i:?}");
        i.hi - e.mean
    }

    #[test]
    fn an_estimate_and_a_contrast_follow_their_textbook_definitions() {
        // By hand. NOD a = 1, 2, 3: n = 3, mean 2, variance ((1 + 0 + 1) / 2) = 1, sd 1;
        // t(2) = 4.3027 (table), half-width 4.3027 * 1 / sqrt(3) = 2.4841.
        let a = estimate(&[1.0, 2.0, 3.0]).expect("values");
        assert_eq!((a.n, a.mean, a.sd), (3, 2.0, 1.0));
        assert!((half(&a) - 2.4841).abs() < 1e-3, "{a:?}");
        // The baseline b = 2, 4, 6, 8, 10: n = 5, mean 6, variance (16 + 4 + 0 + 4 + 16) / 4
        // = 10; t(4) = 2.7764, half-width 2.7764 * sqrt(10 / 5) = 3.9264.
        let b = estimate(&[2.0, 4.0, 6.0, 8.0, 10.0]).expect("values");
        assert_eq!((b.n, b.mean), (5, 6.0));
        assert!((b.sd - 10f64.sqrt()).abs() < 1e-12);
        assert!((half(&b) - 3.9264).abs() < 1e-3, "{b:?}");
        // Unequal variances and sizes, so that Welch and the pooled test differ.
        // diff = 2 - 6 = -4. Welch: va = 1 / 3, vb = 10 / 5 = 2, se = sqrt(7 / 3) = 1.52753;
        // df = (7/3)^2 / ((1/3)^2 / 2 + 2^2 / 4) = (49/9) / (19/18) = 98/19 = 5.1579;
        // t(5.1579), interpolated in 1/df between t(5) = 2.5706 and t(6) = 2.4469:
        // 1/5.1579 = 0.19388, (0.2 - 0.19388) / (0.2 - 0.16667) = 0.1837, so
        // 2.5706 - 0.1837 * 0.1237 = 2.548 (to within 0.001); half = 2.548 * 1.52753 = 3.892.
        // The pooled test would give s_p^2 = (2 * 1 + 4 * 10) / 6 = 7, half =
        // t(6) sqrt(7 (1/3 + 1/5)) = 2.4469 * 1.93218 = 4.728; Welch's se with the pooled
        // df, 2.4469 * 1.52753 = 3.738.
        let c = welch(&a, &b).expect("enough runs");
        assert_eq!((c.design, c.n, c.diff), (Design::Welch, (3, 5), -4.0));
        assert!((c.half - 3.892).abs() < 0.005, "{}", c.half);
        // Hedges' g: diff / s_p with s_p = sqrt(7) = 2.64575, times the correction
        // 1 - 3 / (4 (3 + 5) - 9) = 1 - 3/23 = 0.869565: -4 / 2.64575 * 0.869565 = -1.31466.
        assert!((c.g.expect("g") - (-1.31466)).abs() < 1e-4, "{:?}", c.g);
        // t = 4 / 1.52753 = 2.6186 lies between the 97.5 % point at this df (2.548) and the
        // 99 % points of t(5) = 3.365 and t(6) = 3.143: 0.02 < p < 0.05, a clear difference
        // by Welch (the pooled half-width 4.728 would say none).
        let p = c.p.expect("a p-value");
        assert!(0.02 < p && p < 0.05, "{p}");
        assert_eq!(verdict(c.diff, c.p, Better::Lower), "**NOD better**");
        assert_eq!(verdict(c.diff, c.p, Better::Higher), "**NOD worse**");
        assert_eq!(verdict(c.diff, c.p, Better::Neither), "NOD lower");
        // b shifted down by 1 (1, 3, 5, 7, 9): diff -3, the same half-width 3.892, not clear:
        // t = 3 / 1.52753 = 1.964 < 2.548, so p > 0.05.
        let near = estimate(&[1.0, 3.0, 5.0, 7.0, 9.0]).expect("values");
        let c = welch(&a, &near).expect("enough runs");
        assert_eq!(c.diff, -3.0);
        assert!(c.p.expect("a p-value") > 0.05, "{c:?}");
        assert_eq!(verdict(c.diff, c.p, Better::Lower), "no clear difference");
        assert!(welch(&estimate(&[1.0]).expect("one"), &b).is_none());
    }

    /// A table row of run `run`: its seed, its policy and its figure `x` (empty for none).
    fn row(run: usize, seed: u64, policy: &str, x: &str) -> table::Record {
        [
            run.to_string(),
            "plain".into(),
            seed.to_string(),
            policy.into(),
            x.into(),
        ]
        .into()
    }

    #[test]
    fn runs_on_the_same_seeds_are_compared_pair_by_pair_not_by_welch() {
        // Seeds that differ much (10 to 23) and policies whose spreads differ: NOD 10, 12,
        // 15, 20, 23 (mean 16, variance (36 + 16 + 1 + 16 + 49) / 4 = 29.5) and the baseline
        // 9, 10, 14, 17, 21 on the same seeds (mean 14.2, variance (27.04 + 17.64 + 0.04 +
        // 7.84 + 46.24) / 4 = 24.7). Differences 1, 2, 1, 3, 2: mean 1.8, variance (0.64 +
        // 0.04 + 0.64 + 1.44 + 0.04) / 4 = 0.7, sd 0.83666, se 0.83666 / sqrt(5) = 0.374166;
        // t(4) = 2.7764, half 1.03884: [0.76116, 2.83884]. t = 1.8 / 0.374166 = 4.8107,
        // between t(4)'s 99.5 % point 4.604 and 99.75 % point 5.598: 0.005 < p < 0.01.
        // g_z = 1.8 / 0.83666 = 2.15141, times Hedges' 1 - 3 / (4 * 4 - 1) = 0.8: 1.72113.
        let (nod, base) = (
            [10.0, 12.0, 15.0, 20.0, 23.0],
            [9.0, 10.0, 14.0, 17.0, 21.0],
        );
        let diffs: Vec<f64> = nod.iter().zip(&base).map(|(a, b)| a - b).collect();
        let c = paired(&diffs).expect("pairs");
        assert_eq!((c.design, c.n), (Design::Paired, (5, 5)));
        assert!((c.diff - 1.8).abs() < 1e-12);
        assert!((c.half - 1.03884).abs() < 1e-4, "{c:?}");
        let p = c.p.expect("a p-value");
        assert!(0.005 < p && p < 0.01, "{p}");
        assert!((c.g.expect("g_z") - 1.72113).abs() < 1e-4, "{c:?}");
        // Welch on the same values ignores the seeds: se = sqrt(29.5 / 5 + 24.7 / 5) =
        // sqrt(10.84) = 3.29241, df = 10.84^2 / ((5.9^2 + 4.94^2) / 4) = 7.94, t(7.94) about
        // 2.31: half about 7.6, and t = 1.8 / 3.29241 = 0.547, p about 0.6, no difference.
        let w = welch(
            &estimate(&nod).expect("values"),
            &estimate(&base).expect("values"),
        )
        .expect("enough runs");
        assert!((w.diff - 1.8).abs() < 1e-12);
        assert!(w.half > 7.4 && w.half < 7.8, "{w:?}");
        assert!(w.p.expect("a p-value") > 0.5, "{w:?}");

        // From the table: the baseline's rows in another order are still paired by seed.
        let f = &FIGURES[0];
        let nod_rows: Vec<table::Record> = (0..5)
            .map(|i| row(i, i as u64 + 1, "nod", &nod[i].to_string()))
            .collect();
        let base_rows: Vec<table::Record> = (0..5)
            .rev()
            .map(|i| row(5 + i, i as u64 + 1, "threshold", &base[i].to_string()))
            .collect();
        let (nod_refs, base_refs): (Vec<_>, Vec<_>) =
            (nod_rows.iter().collect(), base_rows.iter().collect());
        let (a, b) = (
            Side::new(&nod_refs, Some(2)),
            Side::new(&base_refs, Some(2)),
        );
        assert_eq!(value_contrast(f, &a, &b, 4), Some(c));
        // A seed run twice by the baseline: its runs cannot be paired, so Welch.
        let mut twice = base_refs.clone();
        twice[0] = base_refs[1];
        let b = Side::new(&twice, Some(2));
        let unpaired = value_contrast(f, &a, &b, 4).expect("enough runs");
        assert_eq!(unpaired.design, Design::Welch);
        // No seed column: Welch.
        let b = Side::new(&base_refs, None);
        assert_eq!(value_contrast(f, &a, &b, 4), Some(w));
    }

    #[test]
    fn holm_multiplies_the_ordered_p_values_and_keeps_them_in_order() {
        // p = 0.01, 0.04, 0.03, 0.005 (m = 4). Ordered: 0.005 * 4 = 0.02; 0.01 * 3 = 0.03;
        // 0.03 * 2 = 0.06; 0.04 * 1 = 0.04, raised to the 0.06 before it (step-down, never
        // below a smaller p's adjusted value). In the input's order: 0.03, 0.06, 0.06, 0.02.
        let adjusted = holm(&[0.01, 0.04, 0.03, 0.005]);
        let want = [0.03, 0.06, 0.06, 0.02];
        for (got, want) in adjusted.iter().zip(want) {
            assert!((got - want).abs() < 1e-12, "{adjusted:?}");
        }
        // Capped at 1: 0.5 * 2 = 1, 0.6 * 1 = 0.6 raised to 1.
        assert_eq!(holm(&[0.5, 0.6]), vec![1.0, 1.0]);
        assert!(holm(&[]).is_empty());
        // 0.04 alone would count; adjusted to 0.06 it does not.
        assert_eq!(verdict(-1.0, Some(0.04), Better::Lower), "**NOD better**");
        assert_eq!(
            verdict(-1.0, Some(0.06), Better::Lower),
            "no clear difference"
        );
    }

    #[test]
    fn mcnemar_exact_is_the_two_sided_binomial_of_the_discordant_pairs() {
        // 6 pairs where only NOD settled, 1 where only the baseline did: n = 7 discordant,
        // P(X <= 1) for X ~ Bin(7, 1/2) = (1 + 7) / 128 = 0.0625, two-sided 0.125.
        assert!((mcnemar_exact(6, 1) - 0.125).abs() < 1e-12);
        assert!((mcnemar_exact(1, 6) - 0.125).abs() < 1e-12);
        // 5 to 0: 2 * 1/32 = 0.0625. 3 to 3: 2 * (1 + 6 + 15 + 20) / 64 > 1, so 1.
        assert!((mcnemar_exact(5, 0) - 0.0625).abs() < 1e-12);
        assert_eq!(mcnemar_exact(3, 3), 1.0);
        assert_eq!(mcnemar_exact(0, 0), 1.0);
        // From the table: seeds 1 to 4; NOD settled in all, the baseline in seeds 1 and 3
        // (its rows in another order): 4/4 against 2/4, discordant 2 to 0, p = 2 / 4 = 0.5.
        let nod: Vec<table::Record> = (1..=4).map(|s| row(s, s as u64, "nod", "12")).collect();
        let base: Vec<table::Record> = [3, 2, 1, 4]
            .map(|s| {
                row(
                    10 + s,
                    s as u64,
                    "fixed",
                    if s % 2 == 1 { "20" } else { "" },
                )
            })
            .into();
        let (nod, base): (Vec<_>, Vec<_>) = (nod.iter().collect(), base.iter().collect());
        let share = share_contrast(&Side::new(&nod, Some(2)), &Side::new(&base, Some(2)), 4)
            .expect("paired");
        assert_eq!((share.pairs, share.settled), (4, (4, 2)));
        assert!((share.p - 0.5).abs() < 1e-12);
    }

    #[test]
    fn a_single_run_has_no_interval() {
        let one = estimate(&[4.0]).expect("a value");
        assert_eq!((one.n, one.mean, one.interval), (1, 4.0, None));
        assert_eq!(duration_estimate(&[4.0]).expect("a value").interval, None);
        // Shown as a dash, not as [4, 4].
        assert_eq!(estimate_cell(&FIGURES[0], Some(&one), 1), "4 [-]");
        assert!(paired(&[1.0]).is_none());
    }

    #[test]
    fn an_effect_size_without_spread_is_undefined() {
        // Every pair differs by 2: sd 0, so g_z = 2 / 0 and t = 2 / 0 are undefined, and the
        // interval is the point 2.
        let c = paired(&[2.0, 2.0, 2.0]).expect("pairs");
        assert_eq!((c.diff, c.half, c.p, c.g), (2.0, 0.0, None, None));
        let cell = outcome_cell(&Outcome::Value(c), &FIGURES[0], None);
        assert!(cell.contains("g_z = undefined"), "{cell}");
        assert!(cell.ends_with("no test"), "{cell}");
        // Two samples without spread: the pooled sd is 0, g undefined.
        let same = estimate(&[1.0, 1.0, 1.0]).expect("values");
        assert_eq!(welch(&same, &same).expect("runs").g, None);
        // Two pairs: Hedges' correction at 1 df is 1 - 3 / 3 = 0, so g_z is not given.
        assert_eq!(paired(&[1.0, 2.0]).expect("pairs").g, None);
    }

    #[test]
    fn a_duration_interval_never_goes_below_zero() {
        // 0, 0, 0.1, 0, 5 s: mean 1.02, variance (3 * 1.0404 + 0.8464 + 15.8404) / 4 = 4.952,
        // sd 2.2253; Student's t would give 1.02 - 2.7764 * 2.2253 / sqrt(5) = -1.743 s.
        let xs = [0.0, 0.0, 0.1, 0.0, 5.0];
        let t = estimate(&xs).expect("values").interval.expect("interval");
        assert!((t.lo - (-1.743)).abs() < 1e-3, "{t:?}");
        // The bootstrap's means are means of these values, so within [0, 5].
        let e = duration_estimate(&xs).expect("values");
        let i = e.interval.expect("interval");
        assert!((e.mean - 1.02).abs() < 1e-12);
        assert!(
            0.0 <= i.lo && i.lo <= e.mean && e.mean <= i.hi && i.hi <= 5.0,
            "{i:?}"
        );
        // The fixed seed: the same interval every time.
        assert_eq!(duration_estimate(&xs).expect("values").interval, Some(i));
        // The durations' figures by name.
        let durations: Vec<&str> = FIGURES
            .iter()
            .filter(|f| f.is_duration())
            .map(|f| f.column)
            .collect();
        assert_eq!(
            durations,
            [
                "event_first_arrival_s",
                "first_switch_s",
                "realloc_after_event_s",
                "realloc_after_kill_s",
                "dispersal_s"
            ]
        );
    }
}
