//! The routes. Live and replay serve the same page; `/api/info` tells it which it is.
//!
//! | route | live | replay |
//! |---|---|---|
//! | `/`, `/app.js` | the page | the page |
//! | `/metrics` | Prometheus metrics | 404 |
//! | `/api/info` | `{"mode":"live"}` | `{"mode":"replay","times":[...]}` |
//! | `/api/frame` | the newest frame (503 before the first) | frame `?i=N` |
//! | `/api/history` | the allocation so far | the run's `timeseries.csv` |
//! | `/api/stream` | frames as server-sent events, at most one per `FRAME_EVERY` | 404 |

use std::convert::Infallible;
use std::sync::Arc;

use axum::extract::{Query, State};
use axum::http::{header, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use nodswarm_monitor_core::view::Replay;
use serde::Deserialize;
use tokio::net::TcpListener;
use tokio_stream::wrappers::WatchStream;
use tokio_stream::StreamExt;
use tokio_util::sync::CancellationToken;

use crate::{Feed, FRAME_EVERY};

const INDEX: &str = include_str!("../assets/index.html");
const APP: &str = include_str!("../assets/app.js");
const JSON: &str = "application/json";

/// What the page shows.
#[derive(Debug, Clone)]
pub enum Source {
    Live(Feed),
    Replay(Arc<Replay>),
}

/// An address to serve on that cannot be used.
#[derive(Debug, thiserror::Error)]
#[error("--http {addr}: {source}")]
pub struct BindError {
    pub addr: String,
    pub source: std::io::Error,
}

/// Binds `addr` (`HOST:PORT`; port 0 picks a free one).
pub async fn bind(addr: &str) -> Result<TcpListener, BindError> {
    TcpListener::bind(addr).await.map_err(|source| BindError {
        addr: addr.to_owned(),
        source,
    })
}

/// Serves `source` on `listener` until `shutdown`.
pub async fn serve(
    listener: TcpListener,
    source: Source,
    shutdown: CancellationToken,
) -> std::io::Result<()> {
    let app = Router::new()
        .route(
            "/",
            get(|| async { ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], INDEX) }),
        )
        .route(
            "/app.js",
            get(|| async {
                (
                    [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
                    APP,
                )
            }),
        )
        .route("/metrics", get(metrics))
        .route("/api/info", get(info))
        .route("/api/frame", get(frame))
        .route("/api/history", get(history))
        .route("/api/stream", get(stream))
        .with_state(source);
    axum::serve(listener, app)
        .with_graceful_shutdown(async move { shutdown.cancelled().await })
        .await
}

fn json(body: String) -> Response {
    ([(header::CONTENT_TYPE, JSON)], body).into_response()
}

fn not_here(what: &str) -> Response {
    (StatusCode::NOT_FOUND, format!("{what}: not in a replay\n")).into_response()
}

async fn metrics(State(source): State<Source>) -> Response {
    match source {
        Source::Live(feed) => (
            [(header::CONTENT_TYPE, crate::metrics::CONTENT_TYPE)],
            feed.metrics(),
        )
            .into_response(),
        Source::Replay(_) => not_here("/metrics"),
    }
}

async fn info(State(source): State<Source>) -> Response {
    let v = match source {
        Source::Live(_) => serde_json::json!({ "mode": "live" }),
        Source::Replay(r) => serde_json::json!({ "mode": "replay", "times": r.times() }),
    };
    json(v.to_string())
}

#[derive(Debug, Deserialize)]
struct FrameQuery {
    i: Option<usize>,
}

async fn frame(State(source): State<Source>, Query(q): Query<FrameQuery>) -> Response {
    match source {
        Source::Live(feed) => match feed.frames().borrow().clone() {
            Some(f) => json(f.to_string()),
            None => (StatusCode::SERVICE_UNAVAILABLE, "no world state yet\n").into_response(),
        },
        Source::Replay(r) => match serde_json::to_string(&r.frame(q.i.unwrap_or(0))) {
            Ok(f) => json(f),
            Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response(),
        },
    }
}

async fn history(State(source): State<Source>) -> Response {
    match source {
        Source::Live(feed) => json(feed.history_json()),
        Source::Replay(r) => {
            json(serde_json::to_string(r.history()).unwrap_or_else(|_| "[]".into()))
        }
    }
}

async fn stream(State(source): State<Source>) -> Response {
    let Source::Live(feed) = source else {
        return not_here("/api/stream");
    };
    // The watch keeps only the newest frame; the throttle takes one per interval, so a
    // slow page skips frames instead of queueing them.
    let frames = WatchStream::new(feed.frames())
        .filter_map(|f| f)
        .throttle(FRAME_EVERY)
        .map(|f| Ok::<_, Infallible>(Event::default().data(f.as_ref())));
    Sse::new(frames)
        .keep_alive(KeepAlive::default())
        .into_response()
}
