//! The error types that are not a failure of the run but of its input: a bad flag or
//! scenario value (`UsageError`, exit code 2), and an agent process whose model the
//! scenario drove out of its domain (`Diverged`, exit code 3, by which the launcher tells
//! it from a crash). They own nothing else; `main.rs` maps them to their codes.

use std::fmt;

/// A bad flag or scenario value: reported on one line, exit code 2.
#[derive(Debug)]
pub struct UsageError(pub String);

impl fmt::Display for UsageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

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
