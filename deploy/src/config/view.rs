//! `nodswarm view`: replaying a finished run's folder in the browser.

use std::path::PathBuf;

use anyhow::Result;
use nodswarm_lab::input::UsageError;

use super::shared::http_addr;
use crate::cli::ViewArgs;

/// `nodswarm view`.
#[derive(Debug)]
pub(crate) struct ViewConfig {
    pub out_dir: PathBuf,
    pub addr: std::net::SocketAddr,
}

impl ViewConfig {
    pub fn from_args(args: ViewArgs) -> Result<Self> {
        if !args.out_dir.join("summary.json").is_file() {
            return Err(UsageError(format!(
                "{}: not a run's output folder (no summary.json)",
                args.out_dir.display()
            ))
            .into());
        }
        Ok(Self {
            addr: http_addr("--http", &args.http)?,
            out_dir: args.out_dir,
        })
    }
}
