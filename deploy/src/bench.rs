//! `nodswarm bench filter`: how the collision-avoidance filter's cost grows with the number
//! of robots at a fixed density. Prints filter steps per second (median of repeats).

use std::time::Instant;

use anyhow::Result;
use clap::{Args, Subcommand};
use nalgebra::Vector2;
use nodswarm_world::safety::{filter, ClassK, SafetyParams};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::UsageError;

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Filter steps per second for swarms of several sizes at one density.
    Filter(FilterBenchArgs),
}

#[derive(Args, Debug)]
pub struct FilterBenchArgs {
    /// Swarm sizes.
    #[arg(long, value_delimiter = ',', default_values_t = [100usize, 1000, 10000])]
    pub robots: Vec<usize>,
    /// Mean distance between neighbours (robots on a jittered square grid).
    #[arg(long, default_value_t = 0.25)]
    pub spacing_m: f64,
    /// Repeats per size; the median is reported.
    #[arg(long, default_value_t = 7)]
    pub repeats: usize,
}

pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Filter(a) => filter_bench(&a),
    }
}

fn filter_bench(a: &FilterBenchArgs) -> Result<()> {
    if a.robots.iter().any(|n| *n == 0 || *n > 1_000_000) || a.repeats == 0 {
        return Err(UsageError("--robots: 1 to 1000000 each; --repeats: at least 1".into()).into());
    }
    if !(a.spacing_m.is_finite() && a.spacing_m > 0.15) {
        return Err(UsageError("--spacing-m: must exceed the 0.15 m safety radius".into()).into());
    }
    let p = SafetyParams {
        safety_radius_m: 0.15,
        barrier_gain: 100.0,
        class_k: ClassK::Cubic,
        sensing_radius_m: 0.5,
        arena: None,
    };
    println!(
        "{:>8} {:>14} {:>18} {:>14}",
        "robots", "steps/s", "robot-steps/s", "us/robot"
    );
    let mut base: Option<f64> = None;
    for &n in &a.robots {
        let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
        let side = (n as f64).sqrt().ceil() as usize;
        let jitter = (a.spacing_m - 0.15) * 0.4;
        let pos: Vec<_> = (0..n)
            .map(|k| {
                Vector2::new(
                    (k % side) as f64 * a.spacing_m + rng.random_range(-jitter..=jitter),
                    (k / side) as f64 * a.spacing_m + rng.random_range(-jitter..=jitter),
                )
            })
            .collect();
        let cmd: Vec<_> = (0..n)
            .map(|_| Vector2::new(rng.random_range(-0.2..0.2), rng.random_range(-0.2..0.2)))
            .collect();
        let speed = vec![0.2; n];
        let active = vec![true; n];
        // Enough steps per repeat for a measurable time at every size.
        let steps = (200_000 / n).clamp(1, 2000);
        let mut rates = Vec::with_capacity(a.repeats);
        for _ in 0..a.repeats {
            let t0 = Instant::now();
            for _ in 0..steps {
                std::hint::black_box(filter(&p, &pos, &cmd, &speed, &active));
            }
            rates.push(steps as f64 / t0.elapsed().as_secs_f64());
        }
        rates.sort_by(f64::total_cmp);
        let rate = rates[rates.len() / 2];
        let per_robot_us = 1e6 / (rate * n as f64);
        let ratio = base.map_or(String::new(), |b| {
            format!("  (x{:.2} per robot vs the first size)", per_robot_us / b)
        });
        base.get_or_insert(per_robot_us);
        println!(
            "{n:>8} {rate:>14.1} {:>18.0} {per_robot_us:>14.3}{ratio}",
            rate * n as f64
        );
    }
    Ok(())
}
