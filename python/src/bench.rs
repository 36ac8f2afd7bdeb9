//! The loops `nodswarm.bench` times on the Rust side (the lab's `env::measure`), each with
//! the GIL released: what one returns is `(robot_steps, seconds)`.

use nodswarm_lab::env::measure::{self, Rate};
use pyo3::prelude::*;

use crate::env::{control_of, policy_of};
use crate::errors::to_py;
use crate::scenario::Scenario;

fn pair(rate: Rate) -> (u64, f64) {
    (rate.robot_steps, rate.seconds)
}

/// `runs` whole runs of the reference loop (seeds 0 .. runs), on `threads` threads.
#[pyfunction]
pub fn time_sim_loop(
    py: Python<'_>,
    scenario: &Scenario,
    runs: u64,
    threads: usize,
) -> PyResult<(u64, f64)> {
    let s = scenario.inner.clone();
    py.allow_threads(|| measure::sim_loop(&s, runs, threads))
        .map(pair)
        .map_err(to_py)
}

/// `runs` whole episodes of one environment, every robot driven in Rust by its agent
/// core under `policy` (the scenario's without one), on the calling thread.
#[pyfunction]
#[pyo3(signature = (scenario, runs, policy=None))]
pub fn time_env_with_agents(
    py: Python<'_>,
    scenario: &Scenario,
    runs: u64,
    policy: Option<&str>,
) -> PyResult<(u64, f64)> {
    let policy = policy.map(policy_of).transpose()?;
    let s = scenario.inner.clone();
    py.allow_threads(|| measure::env_with_agents(&s, runs, policy))
        .map(pair)
        .map_err(to_py)
}

/// `steps` steps of a vector of `num_envs` worlds under `control` on one fixed action
/// array, in Rust (no NumPy arrays in or out).
#[pyfunction]
#[pyo3(signature = (scenario, num_envs, steps, control="velocity"))]
pub fn time_vec_env(
    py: Python<'_>,
    scenario: &Scenario,
    num_envs: usize,
    steps: u64,
    control: &str,
) -> PyResult<(u64, f64)> {
    let control = control_of(control)?;
    let s = scenario.inner.clone();
    py.allow_threads(|| measure::vec_env(&s, control, num_envs, steps))
        .map(pair)
        .map_err(to_py)
}
