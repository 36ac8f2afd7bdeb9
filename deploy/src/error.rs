//! The error types that are not a failure of the run's machinery: a bad flag or scenario
//! value (`UsageError`, exit code 2); an agent process whose model the scenario drove out
//! of its domain (`Diverged`, exit code 3, by which the launcher tells it from a crash);
//! and a stop asked by a signal (`Interrupted`, exit code 128 plus the signal's number, as
//! a shell reports a process the signal ended). They own nothing else; `main.rs` maps
//! them to their exit codes.

use std::fmt;

/// A bad flag or scenario value: reported on one line, exit code 2. The lab's, so that
/// the offline commands' refusals are the same type.
pub use nodswarm_lab::UsageError;

/// The exit code of an agent process whose opinion diverged (`Diverged`).
pub const DIVERGED_EXIT: u8 = 3;

/// Agents of this process whose opinion went out of the model's domain, each worded as
/// `sim` words it (`agent N at tick T: implausible z = NaN`), joined by `; `.
#[derive(Debug)]
pub struct Diverged(pub String);

impl fmt::Display for Diverged {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Diverged {}

/// A run or a world stopped by SIGINT, SIGTERM or SIGHUP before its end, having recorded
/// where it stood: reported on one line, exit code 128 + `signal` (130 for SIGINT, 143
/// for SIGTERM, 129 for SIGHUP).
#[derive(Debug)]
pub struct Interrupted {
    pub signal: nix::sys::signal::Signal,
    pub message: String,
}

impl Interrupted {
    /// The exit code: 128 + the signal's number.
    pub fn exit_code(&self) -> u8 {
        u8::try_from(128 + self.signal as i32).unwrap_or(u8::MAX)
    }
}

impl fmt::Display for Interrupted {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Interrupted {}
