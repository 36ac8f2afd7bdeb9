//! `nodswarm sweep --report`: `report.md` and one plot per figure, from a results folder's
//! `runs.csv`. Runs are grouped by everything that identifies them but the policy and the
//! seed (the case and the other grid values); within a group each figure is given per
//! policy as its mean over seeds with a 95 % confidence interval (Student's t), and NOD is
//! set against each baseline: the difference of the means with its 95 % interval (Welch)
//! and Hedges' g, the difference in pooled standard deviations. A difference counts only
//! when its interval leaves out zero.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use nodswarm_protocol::Policy;
use plotters::prelude::*;
use statrs::distribution::{ContinuousCDF, StudentsT};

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

/// The figures the report compares: column, what it is, which way is better.
const FIGURES: [(&str, &str, Better); 9] = [
    (
        "collection_per_min",
        "pieces collected per minute",
        Better::Higher,
    ),
    (
        "allocation_error",
        "allocation error, mean over the run",
        Better::Lower,
    ),
    (
        "allocation_error_end",
        "allocation error, last quarter",
        Better::Lower,
    ),
    (
        "patch_switches_per_robot_min",
        "patch switches per robot per minute",
        Better::Neither,
    ),
    (
        "wasted_travel_m",
        "travel between the patches per robot (m)",
        Better::Lower,
    ),
    (
        "first_switch_s",
        "a robot's first opinion switch (s)",
        Better::Neither,
    ),
    (
        "realloc_after_event_s",
        "re-allocation after the trash event (s)",
        Better::Lower,
    ),
    (
        "realloc_after_kill_s",
        "re-allocation after the kill (s)",
        Better::Lower,
    ),
    (
        "dispersal_s",
        "dispersal of the start cluster (s)",
        Better::Lower,
    ),
];

/// Mean and 95 % half-width of a sample (the half-width is 0 for one value).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub n: usize,
    pub mean: f64,
    pub sd: f64,
    pub half: f64,
}

/// The 97.5 % quantile of Student's t with `df` degrees of freedom.
fn t975(df: f64) -> f64 {
    StudentsT::new(0.0, 1.0, df).map_or(f64::NAN, |t| t.inverse_cdf(0.975))
}

pub fn estimate(xs: &[f64]) -> Option<Estimate> {
    let n = xs.len();
    if n == 0 {
        return None;
    }
    let mean = xs.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return Some(Estimate {
            n,
            mean,
            sd: 0.0,
            half: 0.0,
        });
    }
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let sd = var.sqrt();
    Some(Estimate {
        n,
        mean,
        sd,
        half: t975((n - 1) as f64) * sd / (n as f64).sqrt(),
    })
}

/// NOD against a baseline: the difference of the means (NOD minus baseline), the 95 %
/// half-width of that difference (Welch-Satterthwaite degrees of freedom), and Hedges' g.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contrast {
    pub diff: f64,
    pub half: f64,
    pub g: f64,
}

pub fn contrast(a: &Estimate, b: &Estimate) -> Option<Contrast> {
    if a.n < 2 || b.n < 2 {
        return None;
    }
    let (na, nb) = (a.n as f64, b.n as f64);
    let (va, vb) = (a.sd * a.sd / na, b.sd * b.sd / nb);
    let diff = a.mean - b.mean;
    let se = (va + vb).sqrt();
    let half = if se > 0.0 {
        let df = (va + vb).powi(2) / (va * va / (na - 1.0) + vb * vb / (nb - 1.0));
        t975(df) * se
    } else {
        0.0
    };
    let pooled = (((na - 1.0) * a.sd * a.sd + (nb - 1.0) * b.sd * b.sd) / (na + nb - 2.0)).sqrt();
    let correction = 1.0 - 3.0 / (4.0 * (na + nb) - 9.0);
    let g = if pooled > 0.0 {
        diff / pooled * correction
    } else if diff == 0.0 {
        0.0
    } else {
        diff.signum() * f64::INFINITY
    };
    Some(Contrast { diff, half, g })
}

/// "better", "worse" or "no clear difference" for NOD, by the interval of the difference.
fn verdict(c: &Contrast, better: Better) -> &'static str {
    let clear = c.diff.abs() > c.half;
    match (better, clear) {
        (Better::Neither, true) if c.diff > 0.0 => "NOD higher",
        (Better::Neither, true) => "NOD lower",
        (_, false) => "no clear difference",
        (Better::Higher, true) if c.diff > 0.0 => "**NOD better**",
        (Better::Lower, true) if c.diff < 0.0 => "**NOD better**",
        _ => "**NOD worse**",
    }
}

/// A group of runs: the case and the grid values other than the policy.
type Group = String;

/// Each policy's estimate of one figure in one group.
type PolicyEstimates = Vec<(Policy, Estimate)>;

/// Runs by group, then by policy (in `Policy::ALL` order), each run's cells by column.
type Grouped<'a> = BTreeMap<Group, BTreeMap<usize, (Policy, Vec<&'a table::Record>)>>;

/// A grid key other than the policy that `runs.csv` has a column for: (column, key).
type OtherKey<'a> = (usize, &'a String);

/// A figure the report shows in a group: its entry in `FIGURES` and its column.
type Present = (&'static (&'static str, &'static str, Better), usize);

/// Each group's figures by policy, in the order of the groups' first runs: what the plots
/// are drawn from.
type Estimates = BTreeMap<&'static str, Vec<(Group, PolicyEstimates)>>;

pub fn write(out: &Path) -> Result<()> {
    let (m, all_rows) = table::read(out)?;
    // --- Tuning (`[tune]`, sweep/tune.rs): the tuning runs are left out of the
    // comparison, and a held-out run is grouped apart from the ordinary runs (`stage` in
    // the group key), so that tuned runs are compared with tuned runs.
    let stage = column(&m.columns, "stage");
    let rows: BTreeMap<usize, table::Record> = all_rows
        .iter()
        .filter(|(_, r)| stage.is_none_or(|s| r[s] != "tuning"))
        .map(|(k, r)| (*k, r.clone()))
        .collect();
    let held_out = stage.is_some_and(|s| rows.values().any(|r| r[s] == "held-out"));
    // --- end of the tuning change.
    let (case, policy) = (
        column(&m.columns, "case").context("runs.csv: no case column")?,
        column(&m.columns, "policy").context("runs.csv: no policy column")?,
    );
    let others = other_grid_keys(&m);
    let (order, grouped) = group_runs(&rows, case, policy, &others, stage)?;
    let mut md = introduction(rows.len(), &m.fingerprint, &others);
    let mut estimates: Estimates = BTreeMap::new();
    for label in &order {
        group_section(&mut md, &mut estimates, &m.columns, label, &grouped[label]);
    }
    plots_by_group(&mut md, out, &estimates)?;
    // One numeric grid key besides the policy (a loss rate, a count): each figure against
    // it, case by case, a line per policy.
    if let [(key_column, key)] = others[..] {
        let numeric = rows.values().all(|r| r[key_column].parse::<f64>().is_ok());
        // (Tuning: not with held-out runs, which these plots would pool with the ordinary.)
        if numeric && !held_out {
            let against = Against {
                rows: &rows,
                grouped: &grouped,
                columns: &m.columns,
                case,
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

/// The runs by group (the case and the other grid values) and policy, and the groups in
/// the order of their first run.
fn group_runs<'a>(
    rows: &'a BTreeMap<usize, table::Record>,
    case: usize,
    policy: usize,
    others: &[OtherKey<'_>],
    stage: Option<usize>,
) -> Result<(Vec<Group>, Grouped<'a>)> {
    let mut order: Vec<Group> = Vec::new();
    let mut grouped: Grouped = BTreeMap::new();
    for r in rows.values() {
        let mut label = r[case].clone();
        for (i, k) in others {
            let _ = write!(label, ", {k} = {}", r[*i]);
        }
        // Tuning: held-out runs are a group of their own.
        if stage.is_some_and(|s| r[s] == "held-out") {
            label.push_str(", tuned (held-out seeds)");
        }
        if !order.contains(&label) {
            order.push(label.clone());
        }
        let p = Policy::from_name(&r[policy])
            .with_context(|| format!("runs.csv: unknown policy {:?}", r[policy]))?;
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
    Ok((order, grouped))
}

/// The report's title and the paragraph on how to read it.
fn introduction(runs: usize, fingerprint: &str, others: &[OtherKey<'_>]) -> String {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Sweep report\n\n{} runs of sweep `{}`, grouped by case{}. Each figure: mean over \
         seeds [95 % confidence interval]; runs where a figure is undefined (no \
         re-allocation within the run, no trash event) are left out of its mean, and `n` \
         counts those that have it. NOD against a baseline: the difference of the means \
         (NOD minus baseline) with its 95 % interval (Welch) and Hedges' g; a difference \
         counts when its interval leaves out 0. Figure definitions: docs/experiments.md.\n",
        runs,
        fingerprint,
        if others.is_empty() {
            String::new()
        } else {
            format!(
                " and {}",
                others
                    .iter()
                    .map(|(_, k)| format!("`{k}`"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        }
    );
    md
}

/// One group's section: its table of estimates per policy, then NOD against each
/// baseline; each estimate is kept in `estimates` for the plots.
fn group_section(
    md: &mut String,
    estimates: &mut Estimates,
    columns: &[String],
    label: &Group,
    by_policy: &BTreeMap<usize, (Policy, Vec<&table::Record>)>,
) {
    let _ = writeln!(md, "## {label}\n");
    let present = figures_present(columns, by_policy);
    let table_rows = estimates_table(md, estimates, label, by_policy, &present);
    if let Some((_, nod)) = table_rows.iter().find(|(p, _)| *p == Policy::Nod) {
        contrasts_table(md, &present, nod, &table_rows);
    }
    let _ = writeln!(md);
}

/// The figures a group shows: those in `runs.csv` that at least one of its runs has.
fn figures_present(
    columns: &[String],
    by_policy: &BTreeMap<usize, (Policy, Vec<&table::Record>)>,
) -> Vec<Present> {
    FIGURES
        .iter()
        .filter_map(|f| column(columns, f.0).map(|c| (f, c)))
        .filter(|(_, c)| {
            by_policy
                .values()
                .any(|(_, rs)| rs.iter().any(|r| value(r, *c).is_some()))
        })
        .collect()
}

/// A table header: `first` columns, then one per figure present.
fn header(md: &mut String, first: &str, rule: &str, present: &[Present]) {
    let _ = write!(md, "{first}");
    for ((_, what, _), _) in present {
        let _ = write!(md, " {what} |");
    }
    let _ = writeln!(md, "\n{rule}{}", "---|".repeat(present.len()));
}

/// The group's table of each policy's mean over seeds with its interval, figure by
/// figure; returns each policy's estimates, in the order of the figures present.
fn estimates_table(
    md: &mut String,
    estimates: &mut Estimates,
    label: &Group,
    by_policy: &BTreeMap<usize, (Policy, Vec<&table::Record>)>,
    present: &[Present],
) -> Vec<(Policy, Vec<Option<Estimate>>)> {
    header(md, "| policy | runs |", "|---|---|", present);
    let mut table_rows: Vec<(Policy, Vec<Option<Estimate>>)> = Vec::new();
    for (p, runs) in by_policy.values() {
        let _ = write!(md, "| {p} | {} |", runs.len());
        let mut ests = Vec::new();
        for ((name, _, _), c) in present {
            let xs: Vec<f64> = runs.iter().filter_map(|r| value(r, *c)).collect();
            let e = estimate(&xs);
            match e {
                Some(e) => {
                    let _ = write!(
                        md,
                        " {} [{}, {}]{} |",
                        num(e.mean),
                        num(e.mean - e.half),
                        num(e.mean + e.half),
                        if e.n < runs.len() {
                            format!(" n = {}", e.n)
                        } else {
                            String::new()
                        }
                    );
                    let slot = estimates.entry(name).or_default();
                    match slot.iter_mut().find(|(g, _)| g == label) {
                        Some((_, v)) => v.push((*p, e)),
                        None => slot.push((label.clone(), vec![(*p, e)])),
                    }
                }
                None => {
                    let _ = write!(md, " - |");
                }
            }
            ests.push(e);
        }
        let _ = writeln!(md);
        table_rows.push((*p, ests));
    }
    table_rows
}

/// The group's table of NOD against each baseline: the difference, its interval, Hedges'
/// g and the verdict, figure by figure.
fn contrasts_table(
    md: &mut String,
    present: &[Present],
    nod: &[Option<Estimate>],
    table_rows: &[(Policy, Vec<Option<Estimate>>)],
) {
    let _ = writeln!(
        md,
        "\nNOD against each baseline (difference [95 % interval], Hedges' g, verdict):\n"
    );
    header(md, "| baseline |", "|---|", present);
    for (p, ests) in table_rows.iter().filter(|(p, _)| *p != Policy::Nod) {
        let _ = write!(md, "| {p} |");
        for (i, ((_, _, better), _)) in present.iter().enumerate() {
            match (&nod[i], &ests[i]) {
                (Some(a), Some(b)) => match contrast(a, b) {
                    Some(c) => {
                        let _ = write!(
                            md,
                            " {} [{}, {}], g = {}, {} |",
                            num(c.diff),
                            num(c.diff - c.half),
                            num(c.diff + c.half),
                            num(c.g),
                            verdict(&c, *better)
                        );
                    }
                    None => {
                        let _ = write!(md, " too few runs |");
                    }
                },
                _ => {
                    let _ = write!(md, " - |");
                }
            }
        }
        let _ = writeln!(md);
    }
}

/// The plots section: one plot per figure any group has, across the groups.
fn plots_by_group(md: &mut String, out: &Path, estimates: &Estimates) -> Result<()> {
    let _ = writeln!(md, "## Plots\n");
    for (name, what, _) in FIGURES {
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
        for (name, what, _) in FIGURES {
            let Some(fcol) = column(a.columns, name) else {
                continue;
            };
            let lines = lines_against_key(a, c, fcol);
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
fn lines_against_key(a: &Against<'_>, c: &str, fcol: usize) -> Vec<(Policy, Vec<(f64, Estimate)>)> {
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
            if let Some(e) = estimate(&ys) {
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
    let (lo, hi) = groups
        .iter()
        .flat_map(|(_, v)| v.iter())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (_, e)| {
            (a.min(e.mean - e.half), b.max(e.mean + e.half))
        });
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
                    vec![(*x, e.mean - e.half), (*x, e.mean + e.half)],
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
        (a.min(e.mean - e.half), b.max(e.mean + e.half))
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
                    vec![(*x, e.mean - e.half), (*x, e.mean + e.half)],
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

    #[test]
    fn an_estimate_and_a_contrast_follow_their_textbook_definitions() {
        // By hand. NOD a = 1, 2, 3: n = 3, mean 2, variance ((1 + 0 + 1) / 2) = 1, sd 1;
        // t(2) = 4.3027 (table), half-width 4.3027 * 1 / sqrt(3) = 2.4841.
        let a = estimate(&[1.0, 2.0, 3.0]).expect("values");
        assert_eq!((a.n, a.mean, a.sd), (3, 2.0, 1.0));
        assert!((a.half - 2.4841).abs() < 1e-3, "{}", a.half);
        // The baseline b = 2, 4, 6, 8, 10: n = 5, mean 6, variance (16 + 4 + 0 + 4 + 16) / 4
        // = 10; t(4) = 2.7764, half-width 2.7764 * sqrt(10 / 5) = 3.9264.
        let b = estimate(&[2.0, 4.0, 6.0, 8.0, 10.0]).expect("values");
        assert_eq!((b.n, b.mean), (5, 6.0));
        assert!((b.sd - 10f64.sqrt()).abs() < 1e-12);
        assert!((b.half - 3.9264).abs() < 1e-3, "{}", b.half);
        // Unequal variances and sizes, so that Welch and the pooled test differ.
        // diff = 2 - 6 = -4. Welch: va = 1 / 3, vb = 10 / 5 = 2, se = sqrt(7 / 3) = 1.52753;
        // df = (7/3)^2 / ((1/3)^2 / 2 + 2^2 / 4) = (49/9) / (19/18) = 98/19 = 5.1579;
        // t(5.1579), interpolated in 1/df between t(5) = 2.5706 and t(6) = 2.4469:
        // 1/5.1579 = 0.19388, (0.2 - 0.19388) / (0.2 - 0.16667) = 0.1837, so
        // 2.5706 - 0.1837 * 0.1237 = 2.548 (to within 0.001); half = 2.548 * 1.52753 = 3.892.
        // The pooled test would give s_p^2 = (2 * 1 + 4 * 10) / 6 = 7, half =
        // t(6) sqrt(7 (1/3 + 1/5)) = 2.4469 * 1.93218 = 4.728; Welch's se with the pooled
        // df, 2.4469 * 1.52753 = 3.738.
        let c = contrast(&a, &b).expect("enough runs");
        assert_eq!(c.diff, -4.0);
        assert!((c.half - 3.892).abs() < 0.005, "{}", c.half);
        // Hedges' g: diff / s_p with s_p = sqrt(7) = 2.64575, times the correction
        // 1 - 3 / (4 (3 + 5) - 9) = 1 - 3/23 = 0.869565: -4 / 2.64575 * 0.869565 = -1.31466.
        assert!((c.g - (-1.31466)).abs() < 1e-4, "{}", c.g);
        // |diff| = 4 > 3.892: a clear difference by Welch (the pooled 4.728 would say none).
        assert_eq!(verdict(&c, Better::Lower), "**NOD better**");
        assert_eq!(verdict(&c, Better::Higher), "**NOD worse**");
        assert_eq!(verdict(&c, Better::Neither), "NOD lower");
        // b shifted down by 1 (1, 3, 5, 7, 9): diff -3, the same half-width 3.892, not clear.
        let near = estimate(&[1.0, 3.0, 5.0, 7.0, 9.0]).expect("values");
        let c = contrast(&a, &near).expect("enough runs");
        assert_eq!(c.diff, -3.0);
        assert_eq!(verdict(&c, Better::Lower), "no clear difference");
        assert!(contrast(&estimate(&[1.0]).expect("one"), &b).is_none());
    }
}
