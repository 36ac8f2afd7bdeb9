//! The monitor's HTTP side, on one address: `/metrics` for Prometheus (`metrics`), and a
//! web view of the swarm (`/`) fed live from the monitor's aggregate (`Feed`) or replayed
//! from a finished run's files (`nodswarm_monitor_core::view::Replay`). The page and its
//! script are compiled into the binary (`assets/`); nothing is fetched from elsewhere.
//!
//! Live frames go out through a `watch` channel: a slow browser gets the newest frame when
//! it is ready for one, never a queue of old ones, and each frame is serialized once
//! however many browsers watch. The monitor never waits on a browser: handing a frame
//! over is a `send_replace`.
//!
//! A live view ends (`Feed::close`: the monitor's run is over, or the server stops): every
//! stream then sends the newest frame once more as its last event (`end`) and closes, and
//! a page keeps that frame on screen. The server stops within a bounded time however its
//! clients behave (`server::serve`).

pub mod metrics;
mod server;

use std::sync::{Arc, Mutex};
use std::time::Instant;

use nodswarm_monitor_core::view::{History, HistoryPoint};
use nodswarm_monitor_core::Aggregator;
use tokio::sync::watch;

pub use server::{bind, serve, BindError, Source};

/// Points the live allocation plot keeps (evenly spread over the run so far).
const HISTORY_POINTS: usize = 4096;

/// The monitor's side of the live view: it hands over each state as it comes (for the
/// tick duration) and the aggregate at most `FRAME_EVERY` (frame and metrics).
#[derive(Debug, Clone)]
pub struct Feed {
    inner: Arc<Inner>,
}

/// How often the monitor hands a frame over: what a browser can draw.
pub const FRAME_EVERY: std::time::Duration = std::time::Duration::from_millis(100);

/// What the streams read: the newest frame as JSON (none before the world's first state),
/// and whether the view has ended (no newer frame will come).
#[derive(Debug, Clone, Default)]
pub(crate) struct Latest {
    pub frame: Option<Arc<str>>,
    pub over: bool,
}

#[derive(Debug)]
struct Inner {
    frame: watch::Sender<Latest>,
    history: Mutex<History>,
    metrics: metrics::Metrics,
    /// The last state's tick and when it came.
    last_state: Mutex<Option<(Instant, u64)>>,
}

impl Default for Feed {
    fn default() -> Self {
        Self::new()
    }
}

impl Feed {
    pub fn new() -> Self {
        Feed {
            inner: Arc::new(Inner {
                frame: watch::channel(Latest::default()).0,
                history: Mutex::new(History::new(HISTORY_POINTS)),
                metrics: metrics::Metrics::new(),
                last_state: Mutex::new(None),
            }),
        }
    }

    /// A world state of `tick` was taken now: the wall time since the previous one,
    /// spread over the ticks in between, goes to the tick-duration histogram.
    pub fn on_state(&self, tick: u64) {
        let now = Instant::now();
        let mut last = lock(&self.inner.last_state);
        if let Some((at, prev)) = *last {
            if tick > prev {
                let ticks = tick - prev;
                let per_tick = now.duration_since(at).as_secs_f64() / ticks as f64;
                self.inner.metrics.observe_ticks(per_tick, ticks);
            }
        }
        if last.is_none_or(|(_, prev)| tick > prev) {
            *last = Some((now, tick));
        }
    }

    /// The aggregate's frame and metrics now (after `close`, the metrics only: the frame
    /// the streams ended with stays the one `/api/frame` serves).
    pub fn publish(&self, agg: &Aggregator, ticks_per_s: f64) {
        let Some(frame) = agg.frame() else {
            return;
        };
        if let Some(v) = metrics::Values::of(agg, ticks_per_s) {
            self.inner.metrics.update(v);
        }
        if self.inner.frame.borrow().over {
            return;
        }
        lock(&self.inner.history).push(HistoryPoint::of(&frame));
        match serde_json::to_string(&frame) {
            Ok(json) => {
                self.inner.frame.send_modify(|l| {
                    if !l.over {
                        l.frame = Some(json.into());
                    }
                });
            }
            Err(e) => tracing::warn!("frame not serializable: {e}"),
        }
    }

    /// Ends the live view: every stream sends the newest frame as its last event and
    /// closes, and a stream opened later gets that frame and closes at once. Called by the
    /// monitor once its final frame is published, and by the server when it stops.
    pub fn close(&self) {
        self.inner.frame.send_modify(|l| l.over = true);
    }

    /// Whether `close` was called.
    pub fn is_closed(&self) -> bool {
        self.inner.frame.borrow().over
    }

    /// A frame as it goes out, for the server's tests (a frame of any size, no aggregate).
    #[cfg(test)]
    fn put_json(&self, json: &str) {
        self.inner
            .frame
            .send_modify(|l| l.frame = Some(json.into()));
    }

    fn frames(&self) -> watch::Receiver<Latest> {
        self.inner.frame.subscribe()
    }

    fn history_json(&self) -> String {
        serde_json::to_string(lock(&self.inner.history).points()).unwrap_or_else(|_| "[]".into())
    }

    fn metrics(&self) -> String {
        self.inner.metrics.render()
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}
