//! The layout of a `secure init` folder: which file each process's Zenoh configuration is
//! in, and the manifest that says how many agents the folder serves. Shared by `secure
//! init`, which writes the folder, and `run --secure`, which reads it back; it writes
//! nothing and knows nothing of the certificates or the access-control rules.

use std::path::{Path, PathBuf};

use anyhow::Result;
use serde::{Deserialize, Serialize};

use nodswarm_lab::UsageError;

/// What `run --secure` reads back.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct Manifest {
    pub agents: u32,
}

pub(crate) const MANIFEST: &str = "manifest.json";

pub(crate) fn agent_config(dir: &Path, id: u32) -> PathBuf {
    dir.join(format!("agent-{id}.json5"))
}
pub(crate) fn world_config(dir: &Path) -> PathBuf {
    dir.join("world.json5")
}
pub(crate) fn monitor_config(dir: &Path) -> PathBuf {
    dir.join("monitor.json5")
}
pub(crate) fn operator_config(dir: &Path) -> PathBuf {
    dir.join("operator.json5")
}

/// Reads and checks the manifest of a `secure init` folder.
pub(crate) fn manifest(dir: &Path) -> Result<Manifest> {
    let path = dir.join(MANIFEST);
    let text = std::fs::read_to_string(&path).map_err(|e| {
        UsageError(format!(
            "--secure {}: no {MANIFEST} ({e}); create the folder with `nodswarm secure init`",
            dir.display()
        ))
    })?;
    serde_json::from_str(&text).map_err(|e| {
        UsageError(format!(
            "--secure: {} is not a manifest: {e}",
            path.display()
        ))
        .into()
    })
}
