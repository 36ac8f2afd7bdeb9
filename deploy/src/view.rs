//! The web side of the monitor as the binary runs it: `monitor --http` and `run --http`
//! serve the live view and metrics (`start`), `nodswarm view OUT_DIR` replays a finished
//! run from its files (`replay`).

use std::net::SocketAddr;
use std::sync::Arc;

use anyhow::{Context, Result};
use nodswarm_monitor_core::tables::{self, EventRow};
use nodswarm_monitor_core::view::Replay;
use nodswarm_monitor_core::Summary;
use nodswarm_monitor_files::MAX_TABLE_BYTES;
use nodswarm_monitor_web::Source;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;
use tracing::{info, warn};

use crate::config::ViewConfig;
use nodswarm_lab::UsageError;

/// A web server running in the background.
#[derive(Debug)]
pub(crate) struct Web {
    /// The address served on (the port chosen when port 0 was asked for).
    pub addr: SocketAddr,
    stop: CancellationToken,
    task: JoinHandle<std::io::Result<()>>,
}

impl Web {
    pub async fn stop(self) {
        self.stop.cancel();
        match self.task.await {
            Ok(Ok(())) => {}
            Ok(Err(e)) => warn!("the web server failed: {e}"),
            Err(e) => warn!("the web server task failed: {e}"),
        }
    }
}

/// Binds `addr` and serves `source` on it until stopped; an address that cannot be bound
/// is a usage error naming it.
pub(crate) async fn start(addr: SocketAddr, source: Source) -> Result<Web> {
    let listener = nodswarm_monitor_web::bind(&addr.to_string())
        .await
        .map_err(|e| UsageError(e.to_string()))?;
    let bound = listener.local_addr().context("the web server's address")?;
    // A replay has no metrics (`/metrics` answers 404 there): only a live view says it.
    match &source {
        Source::Live(_) => info!(
            url = %format!("http://{bound}/"),
            metrics = %format!("http://{bound}/metrics"),
            "serving the live view and its metrics"
        ),
        Source::Replay(_) => info!(url = %format!("http://{bound}/"), "serving the replay"),
    }
    let stop = CancellationToken::new();
    let task = tokio::spawn(nodswarm_monitor_web::serve(listener, source, stop.clone()));
    Ok(Web {
        addr: bound,
        stop,
        task,
    })
}

/// `nodswarm view`: serves the replay of `cfg.out_dir` until Ctrl-C.
pub(crate) async fn replay(cfg: ViewConfig) -> Result<()> {
    let replay = load(&cfg.out_dir)?;
    let frames = replay.len();
    let web = start(cfg.addr, Source::Replay(Arc::new(replay))).await?;
    println!(
        "replaying {} ({frames} frames) on http://{}/ (Ctrl-C to stop)",
        cfg.out_dir.display(),
        web.addr
    );
    tokio::signal::ctrl_c()
        .await
        .context("waiting for Ctrl-C")?;
    web.stop().await;
    Ok(())
}

/// A run's files as a replay; a file that is missing or broken is a usage error naming it.
fn load(dir: &std::path::Path) -> Result<Replay> {
    let bad =
        |what: String| -> anyhow::Error { UsageError(format!("{}: {what}", dir.display())).into() };
    // Each file read only up to its bound, a FIFO or a device not at all.
    let text = |name: &str, max: u64| -> Result<String> {
        nodswarm_lab::input::read_at_most(&dir.join(name), max)
            .map_err(|why| UsageError(why).into())
    };
    let summary: Summary = serde_json::from_str(&text("summary.json", MAX_TABLE_BYTES)?)
        .map_err(|e| bad(format!("summary.json: {e}")))?;
    // Its errors name the file, the line and what is wrong.
    let tables = nodswarm_monitor_files::read_tables(dir)
        .map_err(|e| -> anyhow::Error { UsageError(e.to_string()).into() })?;
    let events: Vec<EventRow> =
        tables::parse(&text("events.csv", MAX_TABLE_BYTES)?).map_err(|e| bad(e.to_string()))?;
    Replay::new(
        summary.arena,
        summary.ticks,
        tables.trajectories,
        tables.trash,
        usize::try_from(summary.trash_initial_total).unwrap_or(usize::MAX),
        events,
        &tables.timeseries,
    )
    .map_err(|e| bad(e.to_string()))
}
