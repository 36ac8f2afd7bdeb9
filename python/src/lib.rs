//! `nodswarm._core`: the Python package's binding to the offline lab (`nodswarm_lab`) and
//! the scenario (`nodswarm_world_core`). It implements nothing of the model or the runs:
//! each function fills the lab's configuration as the `nodswarm` binary does from its
//! flags, with the same checks and messages, and calls the same code. The Python package
//! (`python/nodswarm`) wraps it into data frames.
//!
//! - `scenario`: `Scenario`, its fields read and set by their dotted names in the file;
//! - `runs`: the one-process reference into a folder, and a run's folder read back;
//! - `sweeping`: a sweep of runs into a results folder;
//! - `analysis`: the model's thresholds, pitchfork, diagram, sensitivity and the safety
//!   filter on a scene, as the CLI's `--json`;
//! - `bench`: the Rust loops `nodswarm.bench` times;
//! - `env`: the lab's environment (`Env`, `VecEnv`, `PolicyAgent`) with NumPy arrays;
//! - `errors`: the lab's errors as Python exceptions; `watch`: Ctrl-C and progress while
//!   a long call runs with the GIL released.

mod analysis;
mod bench;
mod env;
mod errors;
mod runs;
mod scenario;
mod sweeping;
mod watch;

pub use scenario::{FieldPath, Segment};

use pyo3::prelude::*;

/// The module `nodswarm._core`.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<scenario::Scenario>()?;
    m.add_class::<env::PyEnv>()?;
    m.add_class::<env::PyVecEnv>()?;
    m.add_class::<env::PyPolicyAgent>()?;
    m.add_function(wrap_pyfunction!(bench::time_sim_loop, m)?)?;
    m.add_function(wrap_pyfunction!(bench::time_env_with_agents, m)?)?;
    m.add_function(wrap_pyfunction!(bench::time_vec_env, m)?)?;
    m.add(
        "VEC_WARM_UP_STEPS",
        nodswarm_lab::env::measure::WARM_UP_STEPS,
    )?;
    m.add("OBSERVATION_NAMES", env::observation_names())?;
    m.add_function(wrap_pyfunction!(runs::simulate_into_folder, m)?)?;
    m.add_function(wrap_pyfunction!(runs::read_run_files, m)?)?;
    m.add_function(wrap_pyfunction!(sweeping::sweep_into_folder, m)?)?;
    m.add_function(wrap_pyfunction!(analysis::thresholds_json, m)?)?;
    m.add_function(wrap_pyfunction!(analysis::pitchfork_json, m)?)?;
    m.add_function(wrap_pyfunction!(analysis::diagram_json, m)?)?;
    m.add_function(wrap_pyfunction!(analysis::sensitivity_json, m)?)?;
    m.add_function(wrap_pyfunction!(analysis::safety_filter_json, m)?)?;
    m.add(
        "DEFAULT_SCENARIO_TOML",
        nodswarm_world_core::scenario::DEFAULT_SCENARIO_TOML,
    )?;
    Ok(())
}
