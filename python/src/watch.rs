//! Ctrl-C and progress during a long call that runs with the GIL released: every
//! `POLL_EVERY` of wall time the call takes the GIL back for a moment, runs Python's
//! signal handlers (`check_signals`, which raises `KeyboardInterrupt` after Ctrl-C) and
//! hands the progress callback, if any, what is done so far. An exception from either
//! stops the call: it is kept here, and the call returns it once the lab has returned.

use std::time::{Duration, Instant};

use pyo3::prelude::*;

/// How often a long call looks at Python's signals and reports progress.
pub const POLL_EVERY: Duration = Duration::from_millis(100);

/// The signal check and progress callback of one long call.
#[derive(Debug)]
pub struct Watch {
    /// Called as `progress(done, total)`.
    progress: Option<Py<PyAny>>,
    last: Instant,
    /// The exception that stopped the call (`KeyboardInterrupt`, or one the callback raised).
    pub stopped: Option<PyErr>,
}

/// What a stopped call says to the lab, which then unwinds: the Python exception kept in
/// the `Watch` is what the caller sees.
#[derive(Debug)]
pub struct Stopped;

impl std::fmt::Display for Stopped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("stopped from Python (Ctrl-C or an exception in the progress callback)")
    }
}

impl std::error::Error for Stopped {}

impl Watch {
    /// A watch that calls `progress` (if given) as the call goes.
    pub fn new(progress: Option<Py<PyAny>>) -> Self {
        Watch {
            progress,
            last: Instant::now(),
            stopped: None,
        }
    }

    /// Checks for Ctrl-C and reports `done` of `total` if `POLL_EVERY` has passed since
    /// the last time (or always if `now`); an error once the call must stop.
    pub fn poll(&mut self, done: u64, total: u64, now: bool) -> Result<(), Stopped> {
        if self.stopped.is_some() {
            return Err(Stopped);
        }
        if !now && self.last.elapsed() < POLL_EVERY {
            return Ok(());
        }
        self.last = Instant::now();
        let result = Python::with_gil(|py| -> PyResult<()> {
            py.check_signals()?;
            if let Some(cb) = &self.progress {
                cb.call1(py, (done, total))?;
            }
            Ok(())
        });
        result.map_err(|e| {
            self.stopped = Some(e);
            Stopped
        })
    }

    /// The call's outcome for Python: the exception that stopped it, if one did, else
    /// the lab's own error as its Python exception.
    pub fn outcome<T>(&mut self, result: anyhow::Result<T>) -> PyResult<T> {
        match (self.stopped.take(), result) {
            (Some(e), _) => Err(e),
            (None, r) => r.map_err(crate::errors::to_py),
        }
    }
}
