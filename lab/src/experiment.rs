//! `nodswarm experiment ...`: the paper's Section IV claims measured over many seeds in the
//! one-process reference (`sim`), and the controlled experiment that separates the
//! bifurcation from the task. Prints a table, or one JSON object with `--json`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use nodswarm_agent_core::analysis::{self, Params};
use nodswarm_world_core::Scenario;
use serde_json::json;

use crate::input::UsageError;

/// One of the paper's experiments (`nodswarm experiment ...`).
#[derive(Debug)]
pub enum Experiment {
    /// Fig. 5: after its u drops, does robot 0 (red) switch before robot 1 (blue)?
    Fig5(Seeds),
    /// Fig. 6, full task: does the fast robot 0 switch before the slow robot 1?
    Fig6(Seeds),
    /// Fig. 6, bifurcation alone: both robots get the same b(t); only K_x differs.
    Fig6Bifurcation(Bifurcation),
    /// Fig. 1: how fast the cluster disperses, whether the most slowed robot is among the
    /// last to switch, and whether any run had a safety violation.
    Declustering(Seeds),
}

/// A scenario repeated over seeds 1..=`seeds`.
#[derive(Debug)]
pub struct Seeds {
    /// The scenario file; `None`: the shipped scenario of the figure.
    pub scenario: Option<PathBuf>,
    pub seeds: u64,
    pub json: bool,
}

/// Fig. 6's bifurcation alone: two robots, a shared falling bias, two K_x.
#[derive(Debug)]
pub struct Bifurcation {
    pub kx_fast: f64,
    pub kx_slow: f64,
    pub u: f64,
    /// The shared bias falls from b(0) = 1 - tanh(q_min) at this rate (per second).
    pub rate: f64,
    /// Trials, each with its own waypoint rho/l drawn uniformly in [0.5, 1].
    pub seeds: u64,
    pub json: bool,
}

impl Seeds {
    /// The scenario to repeat over the seeds: `--scenario`, or the shipped one.
    pub fn base_scenario(&self, shipped_toml: &str) -> Result<Scenario> {
        if self.seeds == 0 || self.seeds > 100_000 {
            return Err(UsageError(format!("--seeds {}: must be 1 to 100000", self.seeds)).into());
        }
        match &self.scenario {
            Some(p) => crate::input::read_scenario(p),
            None => Scenario::from_toml(shipped_toml).context("the shipped scenario"),
        }
    }
}

pub fn run(cmd: Experiment) -> Result<()> {
    match cmd {
        Experiment::Fig5(a) => race(
            &a,
            include_str!("../../deploy/scenarios/adaptive-u.toml"),
            "fig5",
        ),
        Experiment::Fig6(a) => race(
            &a,
            include_str!("../../deploy/scenarios/fast-vs-slow.toml"),
            "fig6",
        ),
        Experiment::Fig6Bifurcation(a) => bifurcation(&a),
        Experiment::Declustering(a) => declustering(&a),
    }
}

/// First time each robot is in the other patch than the one it started in.
fn first_switch_times(scenario: &Scenario) -> Result<Vec<Option<f64>>> {
    let (_, _, rows) = crate::sim::simulate(scenario, 1.0, 1)?;
    let n = scenario.robots.count as usize;
    let mut start = vec![None; n];
    let mut first = vec![None; n];
    for row in rows.trajectories {
        let i = row.agent as usize;
        if row.tick == 0 {
            start[i] = row.patch;
        } else if first[i].is_none() && row.patch.is_some() && row.patch != start[i] {
            first[i] = Some(row.t_s);
        }
    }
    Ok(first)
}

/// Wilson 95 % interval of a proportion k/n.
fn wilson(k: u64, n: u64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (k, n, z) = (k as f64, n as f64, 1.96);
    let p = k / n;
    let den = 1.0 + z * z / n;
    let mid = (p + z * z / (2.0 * n)) / den;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / den;
    ((mid - half).max(0.0), (mid + half).min(1.0))
}

fn quantile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    Some(sorted[i])
}

/// Who switched first over many trials of two robots, "first" and "second".
#[derive(Debug, Default)]
struct Tally {
    /// Trials the first robot switched first in (or alone).
    first: u64,
    /// Trials the second robot switched first in (or alone); an exact tie counts here
    /// unless `record` is given a tie width.
    second: u64,
    /// Trials neither switched in, or both within the tie width.
    neither: u64,
    /// Second minus first switch time, over the trials both switched in (ties excluded).
    lead_s: Vec<f64>,
}

impl Tally {
    /// One trial: the two robots' switch times (`None`: never switched). Times closer
    /// than `tie_s` count as neither.
    fn record(&mut self, first: Option<f64>, second: Option<f64>, tie_s: Option<f64>) {
        match (first, second) {
            (Some(a), Some(b)) if tie_s.is_some_and(|w| (a - b).abs() < w) => self.neither += 1,
            (Some(a), Some(b)) => {
                if a < b {
                    self.first += 1;
                } else {
                    self.second += 1;
                }
                self.lead_s.push(b - a);
            }
            (Some(_), None) => self.first += 1,
            (None, Some(_)) => self.second += 1,
            (None, None) => self.neither += 1,
        }
    }
}

fn race(a: &Seeds, default_toml: &str, name: &str) -> Result<()> {
    let base = a.base_scenario(default_toml)?;
    if base.robots.count < 2 {
        return Err(UsageError("scenario: robots.count must be at least 2".into()).into());
    }
    let mut tally = Tally::default();
    for seed in 1..=a.seeds {
        let s = Scenario {
            seed,
            ..base.clone()
        };
        let t = first_switch_times(&s)?;
        tally.record(t[0], t[1], None);
    }
    let Tally {
        first: first0,
        second: first1,
        neither,
        mut lead_s,
    } = tally;
    let decided = first0 + first1;
    let frac = if decided > 0 {
        first0 as f64 / decided as f64
    } else {
        0.0
    };
    let (lo, hi) = wilson(first0, decided);
    lead_s.sort_by(f64::total_cmp);
    let value = json!({
        "experiment": name,
        "scenario": base.name,
        "seeds": a.seeds,
        "robot0_first": first0,
        "robot1_first": first1,
        "no_switch": neither,
        "fraction_robot0_first": frac,
        "wilson95": [lo, hi],
        "lead_s_median": quantile(&lead_s, 0.5),
        "lead_s_q25": quantile(&lead_s, 0.25),
        "lead_s_q75": quantile(&lead_s, 0.75),
        "both_switched": lead_s.len(),
    });
    if a.json {
        println!("{value}");
    } else {
        println!("{name} ({}), seeds 1..={}:", base.name, a.seeds);
        println!(
            "robot 0 switched first in {first0} runs, robot 1 in {first1}, neither in {neither}"
        );
        println!("fraction robot 0 first: {frac:.2} (95 % Wilson interval {lo:.2} to {hi:.2})");
        if let (Some(m), Some(q1), Some(q3)) = (
            quantile(&lead_s, 0.5),
            quantile(&lead_s, 0.25),
            quantile(&lead_s, 0.75),
        ) {
            println!(
                "when both switched ({} runs): t1 - t0 median {m:.1} s, quartiles {q1:.1} to {q3:.1} s",
                lead_s.len()
            );
        }
    }
    Ok(())
}

/// Time at which z changes sign in the 2-D model when b(t) = b0 - rate t, starting on
/// the committed z > 0 equilibrium at b0.
fn ramp_switch_time(p: &Params, b0: f64, rate: f64) -> Option<f64> {
    let start = analysis::equilibria_at(p, b0)
        .into_iter()
        .filter(|e| e.stable && e.z > 0.0)
        .max_by(|x, y| x.z.total_cmp(&y.z))?;
    analysis::ramp_until_sign_change(p, (start.z, start.x), b0, -rate, 0.005, 2000.0)
        .map(|(t, _)| t)
}

fn bifurcation(a: &Bifurcation) -> Result<()> {
    for (flag, v) in [
        ("--kx-fast", a.kx_fast),
        ("--kx-slow", a.kx_slow),
        ("--u", a.u),
        ("--rate", a.rate),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(UsageError(format!("{flag}: must be a number > 0 (got {v})")).into());
        }
    }
    let base = Params {
        u: a.u,
        ..Params::paper()
    };
    let b0 = 1.0 - 1.5f64.tanh();
    let mut tally = Tally::default();
    let mut thresholds = Vec::new();
    for i in 0..a.seeds {
        // A deterministic spread of waypoints over the patch: rho/l in [0.5, 1].
        let rho = 0.5 + 0.5 * (i as f64 + 0.5) / a.seeds as f64;
        let fast = Params {
            kx: a.kx_fast,
            rho,
            ..base
        };
        let slow = Params {
            kx: a.kx_slow,
            rho,
            ..base
        };
        let tf = ramp_switch_time(&fast, b0, a.rate);
        let ts = ramp_switch_time(&slow, b0, a.rate);
        thresholds.push((
            rho,
            analysis::thresholds(&fast).switch_down_b,
            analysis::thresholds(&slow).switch_down_b,
        ));
        tally.record(tf, ts, Some(1e-9));
    }
    let Tally {
        first: fast_first,
        second: slow_first,
        neither: ties,
        lead_s: mut lead,
    } = tally;
    lead.sort_by(f64::total_cmp);
    let fast_smaller_threshold = thresholds
        .iter()
        .filter(|(_, f, s)| matches!((f, s), (Some(f), Some(s)) if f.abs() < s.abs() - 1e-9))
        .count();
    let value = json!({
        "experiment": "fig6-bifurcation",
        "kx_fast": a.kx_fast,
        "kx_slow": a.kx_slow,
        "u": a.u,
        "rate_per_s": a.rate,
        "trials": a.seeds,
        "fast_first": fast_first,
        "slow_first": slow_first,
        "ties": ties,
        "lead_s_median": quantile(&lead, 0.5),
        "lead_s_q25": quantile(&lead, 0.25),
        "lead_s_q75": quantile(&lead, 0.75),
        "trials_fast_threshold_closer_to_0": fast_smaller_threshold,
        "thresholds": thresholds.iter().map(|(r, f, s)| json!({"rho": r, "fast": f, "slow": s})).collect::<Vec<_>>(),
    });
    if a.json {
        println!("{value}");
    } else {
        println!(
            "same b(t) = {b0:.4} - {} t for both; K_x {} (fast) vs {} (slow), u {}, rho/l over [0.5, 1] in {} trials:",
            a.rate, a.kx_fast, a.kx_slow, a.u, a.seeds
        );
        println!("fast first {fast_first}, slow first {slow_first}, ties {ties}");
        if let Some(m) = quantile(&lead, 0.5) {
            println!(
                "t_slow - t_fast median {m:.2} s, quartiles {:.2} to {:.2} s",
                quantile(&lead, 0.25).unwrap_or(m),
                quantile(&lead, 0.75).unwrap_or(m)
            );
        }
        println!(
            "static switch thresholds: the fast robot's is closer to 0 in {fast_smaller_threshold} of {} trials",
            a.seeds
        );
    }
    Ok(())
}

fn declustering(a: &Seeds) -> Result<()> {
    use crate::declustering::{run_stats, MAX_NEIGHBOURS, NEIGHBOUR_RADIUS_M};
    let base = a.base_scenario(include_str!("../../deploy/scenarios/declustering.toml"))?;
    let mut dispersal = Vec::new();
    let mut spearman = Vec::new();
    let (mut never_dispersed, mut slowed_last, mut slowed_switched, mut violating) = (0, 0, 0, 0);
    for seed in 1..=a.seeds {
        let s = Scenario {
            seed,
            ..base.clone()
        };
        let (agg, _, rows) = crate::sim::simulate(&s, 1.0, 1)?;
        let summary = agg.summary(Default::default()).context("no state")?;
        if summary.safety_violations > 0 {
            violating += 1;
        }
        let stats = run_stats(&rows.trajectories).context("no trajectories")?;
        match stats.dispersal_s {
            Some(t) => dispersal.push(t),
            None => never_dispersed += 1,
        }
        if stats.first_switch_s[stats.most_slowed].is_some() {
            slowed_switched += 1;
        }
        if let Some(r) = stats.spearman_held_back_vs_switch {
            spearman.push(r);
        }
        if stats.most_slowed_among_last(3) {
            slowed_last += 1;
        }
    }
    dispersal.sort_by(f64::total_cmp);
    spearman.sort_by(f64::total_cmp);
    let value = json!({
        "experiment": "declustering",
        "seeds": a.seeds,
        "dispersal_definition": format!("no robot with more than {MAX_NEIGHBOURS} others within {NEIGHBOUR_RADIUS_M} m"),
        "dispersal_s_median": quantile(&dispersal, 0.5),
        "dispersal_s_q25": quantile(&dispersal, 0.25),
        "dispersal_s_q75": quantile(&dispersal, 0.75),
        "never_dispersed": never_dispersed,
        "most_slowed_among_last_three_to_switch": slowed_last,
        "most_slowed_switched_at_all": slowed_switched,
        "spearman_held_back_vs_switch_median": quantile(&spearman, 0.5),
        "spearman_runs": spearman.len(),
        "runs_with_safety_violations": violating,
    });
    if a.json {
        println!("{value}");
    } else {
        println!("declustering ({}), seeds 1..={}:", base.name, a.seeds);
        if let Some(m) = quantile(&dispersal, 0.5) {
            println!(
                "cluster dispersed (no robot with more than {MAX_NEIGHBOURS} others within {NEIGHBOUR_RADIUS_M} m) after {m:.1} s median, quartiles {:.1} to {:.1} s; never in {never_dispersed} runs",
                quantile(&dispersal, 0.25).unwrap_or(m),
                quantile(&dispersal, 0.75).unwrap_or(m)
            );
        } else {
            println!("the cluster never dispersed ({never_dispersed} runs)");
        }
        println!(
            "the most slowed robot (held back most by the filter in the first 25 s) was among the last three to switch in {slowed_last} of {} runs (it switched at all in {slowed_switched})",
            a.seeds
        );
        if let Some(m) = quantile(&spearman, 0.5) {
            println!(
                "rank correlation of held back (first 25 s) with switching late, per run: median {m:.2}, quartiles {:.2} to {:.2} ({} runs)",
                quantile(&spearman, 0.25).unwrap_or(m),
                quantile(&spearman, 0.75).unwrap_or(m),
                spearman.len()
            );
        }
        println!("runs with a safety violation: {violating}");
    }
    Ok(())
}
