//! Chaos, all of it but the launcher's part: the grammar of fault plans (`plan.rs`), plans
//! drawn from a seed (`random.rs`), the `nodswarm chaos` campaign (`campaign.rs`) and the
//! invariants a finished run with a plan must keep (`invariants/`). The launcher carries a
//! plan out (`launch/faults.rs`); nothing here signals a process but the campaign, which
//! starts `nodswarm run` children and stops them.

pub mod campaign;
pub mod invariants;
mod plan;
pub mod random;

pub use plan::*;
