//! The one error type that is not a failure of the run but of its input: a bad flag or
//! scenario value. It owns nothing else; `main.rs` maps it to exit code 2.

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
