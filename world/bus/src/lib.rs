//! The world process: the pure world (`nodswarm-world-core`) served over Zenoh
//! (`shell`), with its state folder of checkpoints and event log (`nodswarm-world-files`).
//! It keeps no simulation state of its own: every change to the world goes through the
//! core's methods.

pub mod shell;
