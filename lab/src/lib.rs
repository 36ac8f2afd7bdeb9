//! The offline lab: everything nodswarm computes in one process, with no bus, no async
//! runtime and no command line (`.ci/run` checks that it reaches no Zenoh, tokio or clap).
//! The `nodswarm` binary fills its typed configurations from the flags; another front end
//! (a Python package) can fill them the same way.
//!
//! - `sim`: the one-process reference swarm that `run` must equal, and `nodswarm sim`;
//!   `swarm`: the world and agent cores in one process and their one tick loop, which
//!   `sim` and the binary's benchmarks step with hooks of their own.
//! - `sweep`: a spec planned into runs of `sim`, run in parallel, joined and reported.
//! - `experiment`: the paper's figures as repeated runs; `analyze`: the model's
//!   equilibria, folds, diagrams and the safety filter on one scene.
//! - `report`, `plots`, `declustering`: a run's report and pictures and the cluster
//!   figures they share with the sweep.
//! - `env`: the world as a multi-agent environment (one robot one agent, many worlds at
//!   once) for a Gymnasium or PettingZoo binding, with NOD and the baselines as policies.
//! - `folder`: the one rule for results folders; `run_files`: the files a run leaves
//!   besides the monitor's (`scenario.toml`, the summary on stdout); `input`: reading what
//!   a user hands the lab, and `UsageError`.
//!
//! Imports run one way: the commands (`sweep`, `experiment`) -> `sim` -> `report` ->
//! `plots`, `declustering`, and `sim` -> `swarm`, `env` -> `swarm`; every module may use the leaves
//! `input`, `folder` and `run_files`, which import nothing of the crate but `input`.

pub mod analyze;
pub mod declustering;
pub mod env;
pub mod experiment;
pub mod folder;
pub mod input;
pub mod plots;
pub mod report;
pub mod run_files;
pub mod sim;
pub mod swarm;
pub mod sweep;

pub use input::UsageError;
