//! The routes. Live and replay serve the same page; `/api/info` tells it which it is.
//!
//! | route | live | replay |
//! |---|---|---|
//! | `/`, `/app.js` | the page | the page |
//! | `/metrics` | Prometheus metrics | 404 |
//! | `/api/info` | `{"mode":"live"}` | `{"mode":"replay","times":[...]}` |
//! | `/api/frame` | the newest frame (503 before the first) | frame `?i=N` |
//! | `/api/history` | the allocation so far | the run's `timeseries.csv` |
//! | `/api/stream` | frames as server-sent events, at most one per `FRAME_EVERY`; the last as an `end` event, then the stream closes | 404 |
//!
//! Stopping is bounded whatever the clients do. On `shutdown` the live view ends (every
//! stream sends its `end` event and closes), the server stops accepting, and answers in
//! flight get `CLOSE_GRACE` to finish; then every connection still open (a client that
//! stopped reading, whose stream is stuck in a full socket) is cut. axum's graceful
//! shutdown alone waits for every connection, however long: an open page used to hold a
//! finished monitor forever.

use std::convert::Infallible;
use std::future::{Future, IntoFuture};
use std::pin::Pin;
use std::sync::Arc;
use std::task::{ready, Context, Poll};
use std::time::Duration;

use axum::extract::{Query, State};
use axum::http::{header, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use nodswarm_monitor_core::view::Replay;
use serde::Deserialize;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio_stream::wrappers::WatchStream;
use tokio_stream::{Stream, StreamExt};
use tokio_util::sync::{CancellationToken, WaitForCancellationFutureOwned};

use crate::{Feed, Latest, FRAME_EVERY};

/// How long answers in flight may take to finish once the server stops, before their
/// connections are cut: a stream's last event and a scrape need a few milliseconds; a
/// client that does not read in this time will not read at all.
pub const CLOSE_GRACE: Duration = Duration::from_secs(2);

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

/// Serves `source` on `listener` until `shutdown`; then ends the live view and returns
/// within `2 x CLOSE_GRACE`, with every connection closed (see the module doc).
pub async fn serve(
    listener: TcpListener,
    source: Source,
    shutdown: CancellationToken,
) -> std::io::Result<()> {
    let feed = match &source {
        Source::Live(feed) => Some(feed.clone()),
        Source::Replay(_) => None,
    };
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
    let cut = CancellationToken::new();
    let listener = Cuttable {
        inner: listener,
        cut: cut.clone(),
    };
    let server = axum::serve(listener, app)
        .with_graceful_shutdown(shutdown.clone().cancelled_owned())
        .into_future();
    tokio::pin!(server);
    tokio::select! {
        done = &mut server => return done,
        () = shutdown.cancelled() => {}
    }
    // The streams end with the final frame; a page reading them closes at once.
    if let Some(feed) = feed {
        feed.close();
    }
    if let Ok(done) = tokio::time::timeout(CLOSE_GRACE, &mut server).await {
        return done;
    }
    tracing::info!("closing the web connections that did not finish in time");
    cut.cancel();
    // A cut connection fails at its next read or write, which its task is woken for.
    tokio::time::timeout(CLOSE_GRACE, server)
        .await
        .unwrap_or(Ok(()))
}

/// The TCP listener whose connections `cut` closes: each connection's reads and writes
/// fail once it is cancelled, also a write already waiting on a full socket, so its task
/// ends and drops the socket.
struct Cuttable {
    inner: TcpListener,
    cut: CancellationToken,
}

impl axum::serve::Listener for Cuttable {
    type Io = CuttableStream;
    type Addr = std::net::SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        let (io, addr) = axum::serve::Listener::accept(&mut self.inner).await;
        let cut = Box::pin(self.cut.clone().cancelled_owned());
        (CuttableStream { io, cut }, addr)
    }

    fn local_addr(&self) -> std::io::Result<Self::Addr> {
        self.inner.local_addr()
    }
}

struct CuttableStream {
    io: TcpStream,
    cut: Pin<Box<WaitForCancellationFutureOwned>>,
}

impl CuttableStream {
    /// An error once cut; otherwise registers the task to be woken when it is.
    fn check(&mut self, cx: &mut Context<'_>) -> std::io::Result<()> {
        match self.cut.as_mut().poll(cx) {
            Poll::Ready(()) => Err(std::io::Error::new(
                std::io::ErrorKind::ConnectionAborted,
                "the web server is stopping",
            )),
            Poll::Pending => Ok(()),
        }
    }
}

impl AsyncRead for CuttableStream {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        let this = self.get_mut();
        this.check(cx)?;
        Pin::new(&mut this.io).poll_read(cx, buf)
    }
}

impl AsyncWrite for CuttableStream {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        let this = self.get_mut();
        this.check(cx)?;
        Pin::new(&mut this.io).poll_write(cx, buf)
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        let this = self.get_mut();
        this.check(cx)?;
        Pin::new(&mut this.io).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        let this = self.get_mut();
        this.check(cx)?;
        Pin::new(&mut this.io).poll_shutdown(cx)
    }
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
        Source::Live(feed) => match feed.frames().borrow().frame.clone() {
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
    Sse::new(Frames::of(&feed))
        .keep_alive(KeepAlive::default())
        .into_response()
}

/// One page's stream: the newest frame at most once per `FRAME_EVERY`, then, once the
/// view is over, the final frame as an `end` event (`null` if there never was a frame),
/// then the end of the stream.
struct Frames {
    latest: Pin<Box<dyn Stream<Item = Latest> + Send>>,
    done: bool,
}

impl Frames {
    fn of(feed: &Feed) -> Self {
        // The watch keeps only the newest frame; the throttle takes one per interval, so
        // a slow page skips frames instead of queueing them.
        Frames {
            latest: Box::pin(WatchStream::new(feed.frames()).throttle(FRAME_EVERY)),
            done: false,
        }
    }
}

impl Stream for Frames {
    type Item = Result<Event, Infallible>;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        while !self.done {
            let Some(latest) = ready!(self.latest.as_mut().poll_next(cx)) else {
                break;
            };
            if latest.over {
                self.done = true;
                let last = latest.frame.as_deref().unwrap_or("null");
                return Poll::Ready(Some(Ok(Event::default().event("end").data(last))));
            }
            if let Some(f) = latest.frame {
                return Poll::Ready(Some(Ok(Event::default().data(f.as_ref()))));
            }
        }
        self.done = true;
        Poll::Ready(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    /// Opens `/api/stream` on `addr` (with `Connection: close`: the server closes the
    /// connection once the stream has ended).
    async fn open_stream(addr: std::net::SocketAddr) -> TcpStream {
        let mut s = TcpStream::connect(addr).await.expect("connect");
        s.write_all(
            b"GET /api/stream HTTP/1.1\r\nHost: x\r\nAccept: text/event-stream\r\n\
              Connection: close\r\n\r\n",
        )
        .await
        .expect("request");
        s
    }

    /// Reads `s` to its end or an error, at most `limit`; the bytes, and whether it ended.
    async fn read_to_end(s: &mut TcpStream, limit: Duration) -> (Vec<u8>, bool) {
        let mut bytes = Vec::new();
        let mut buf = vec![0u8; 1 << 16];
        let end = tokio::time::Instant::now() + limit;
        loop {
            match tokio::time::timeout_at(end, s.read(&mut buf)).await {
                Err(_) => return (bytes, false),
                Ok(Ok(0) | Err(_)) => return (bytes, true),
                Ok(Ok(n)) => bytes.extend_from_slice(&buf[..n]),
            }
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_stopping_server_ends_every_stream_and_cuts_a_client_that_does_not_read() {
        let feed = Feed::new();
        let listener = bind("127.0.0.1:0").await.expect("bind");
        let addr = listener.local_addr().expect("addr");
        let stop = CancellationToken::new();
        let server = tokio::spawn(serve(listener, Source::Live(feed.clone()), stop.clone()));
        let mut reader = open_stream(addr).await;
        let read = tokio::spawn(async move {
            // Ends once the stream has; 60 s is only there so that a stream that never
            // ends fails the test instead of hanging it.
            read_to_end(&mut reader, Duration::from_secs(60)).await
        });
        let mut stalled = open_stream(addr).await;
        // Frames of 1 MB, ten times what loopback sockets buffer, so that the stalled
        // client's socket is full and the server's write to it waits.
        for i in 0..100u32 {
            let frame = format!("{{\"n\":{i},\"pad\":\"{}\"}}", "x".repeat(1 << 20));
            feed.put_json(&frame);
            tokio::time::sleep(FRAME_EVERY / 2).await;
        }
        feed.put_json("{\"n\":\"last\"}");
        tokio::time::sleep(FRAME_EVERY * 2).await;
        let t0 = tokio::time::Instant::now();
        stop.cancel();
        // Bounded by the configured grace (twice: the answers, then the cut connections),
        // with 10 s for a loaded machine; the old server waited for its streams forever.
        let limit = CLOSE_GRACE * 2 + Duration::from_secs(10);
        let done = tokio::time::timeout(limit, server).await;
        assert!(
            matches!(done, Ok(Ok(Ok(())))),
            "the server did not stop within {limit:?}: {done:?}"
        );
        assert!(
            t0.elapsed() >= CLOSE_GRACE,
            "stopped before the grace: the stalled client was not stalled, the test proves nothing"
        );
        let (bytes, ended) = read.await.expect("reader");
        assert!(ended, "the reading client's stream never ended");
        let text = String::from_utf8_lossy(&bytes);
        assert!(
            text.trim_end().ends_with("0"),
            "the response did not end with its last chunk: ...{}",
            &text[text.len().saturating_sub(200)..]
        );
        assert!(
            text.contains("event: end\ndata: {\"n\":\"last\"}\n"),
            "no last frame as an end event: ...{}",
            &text[text.len().saturating_sub(200)..]
        );
        // The stalled client's connection was closed, not waited for: reading it now comes
        // to an end before its stream's last event, which was queued behind the frames its
        // full socket held.
        let (bytes, closed) = read_to_end(&mut stalled, Duration::from_secs(60)).await;
        assert!(closed, "the stalled client's connection is still open");
        let text = String::from_utf8_lossy(&bytes);
        assert!(
            !text.contains("event: end"),
            "the stalled client's stream was written to its end: the server waited on it"
        );
    }

    #[tokio::test]
    async fn a_stream_opened_after_the_end_gets_the_final_frame_and_closes() {
        let feed = Feed::new();
        feed.put_json("{\"n\":\"final\"}");
        feed.close();
        let listener = bind("127.0.0.1:0").await.expect("bind");
        let addr = listener.local_addr().expect("addr");
        let stop = CancellationToken::new();
        let server = tokio::spawn(serve(listener, Source::Live(feed), stop.clone()));
        let mut s = open_stream(addr).await;
        let (bytes, ended) = read_to_end(&mut s, Duration::from_secs(60)).await;
        let text = String::from_utf8_lossy(&bytes);
        assert!(ended, "the stream did not close: {text}");
        assert!(
            text.contains("event: end\ndata: {\"n\":\"final\"}\n"),
            "{text}"
        );
        stop.cancel();
        let done = tokio::time::timeout(CLOSE_GRACE * 2 + Duration::from_secs(10), server).await;
        assert!(matches!(done, Ok(Ok(Ok(())))), "{done:?}");
    }
}
