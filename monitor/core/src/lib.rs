//! Pure aggregation of the world's states and events and the agents' telemetry into a
//! run's statistics, summary and tables. The `Aggregator` (`aggregate`) composes the
//! time series (`series`, which counts the opinions of ticks taken late from `opinions`),
//! the trajectory store (`trajectory`), the trash ledger (`ledger`), the event feed
//! (`feed`), what the world's confirmed log says (`tally`) and the gap tracker (`gaps`),
//! and checks every input first (`vetting`); `summary` holds what it reports
//! (`summary.json`, the live statistics); `tables` defines the columns of every CSV file
//! once, to write and to read back; `view` is what a web view draws, live from the
//! aggregate or replayed from a run's files. No clock, no I/O: the crate depends on
//! neither zenoh nor tokio, and `.ci/run` checks that it stays so. The monitor process
//! (`nodswarm-monitor-bus`) and the one-process reference (`sim`) feed it.

pub mod aggregate;
pub mod feed;
pub mod gaps;
pub mod ledger;
pub mod opinions;
pub mod series;
pub mod summary;
pub mod tables;
pub mod tally;
pub mod trajectory;
pub mod vetting;
pub mod view;

pub use aggregate::{Aggregator, LogFill, Verdict};
pub use summary::{Stats, Summary};
pub use tables::{StreamedRows, Tables, TrajectoryRow};
