//! The lab's errors as Python exceptions: a bad value (`UsageError`, exit code 2 in the
//! binary) is a `ValueError`, a file that cannot be read or written an `OSError`, anything
//! else a `RuntimeError`; the message is the binary's error line without its `nodswarm: `
//! prefix (`{e:#}`, the error with its causes).

use nodswarm_lab::UsageError;
use nodswarm_monitor_files::OutputError;
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::PyErr;

/// `e` as the Python exception a caller expects, with the binary's message.
pub fn to_py(e: anyhow::Error) -> PyErr {
    let message = format!("{e:#}");
    if e.downcast_ref::<UsageError>().is_some() {
        PyValueError::new_err(message)
    } else if e.downcast_ref::<OutputError>().is_some()
        || e.downcast_ref::<std::io::Error>().is_some()
    {
        PyOSError::new_err(message)
    } else {
        PyRuntimeError::new_err(message)
    }
}

/// A bad value given from Python, with the CLI's message.
pub fn usage(message: impl Into<String>) -> PyErr {
    PyValueError::new_err(message.into())
}
