//! The world process: the pure world (`nodswarm-world-core`) served over Zenoh
//! (`shell`), with its state folder of checkpoints and event log (`persist`).

pub mod persist;
pub mod shell;
