//! The monitor's Zenoh shell: feeds the aggregator from the world's state and events and
//! the agents' telemetry, publishes statistics as JSON about once a second of wall time,
//! and writes `summary.json`, `timeseries.csv` and `agents.csv` when the run ends.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use nodswarm_protocol::keys::Keys;
use nodswarm_protocol::{
    codec, DropCounter, DropKind, EventLogChunk, Telemetry, WorldEvent, WorldState,
};
use tokio::sync::mpsc;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;
use tracing::{info, warn};
use zenoh::qos::CongestionControl;
use zenoh::Session;

use nodswarm_protocol::slots::Slots;
use nodswarm_protocol::snapshot::SnapshotKind;

use nodswarm_monitor_core::aggregate::{Aggregator, Summary, WallClock};

#[derive(Debug, Clone)]
pub struct MonitorOptions {
    pub keys: Keys,
    pub out_dir: PathBuf,
    /// Simulated-time interval of `timeseries.csv` rows.
    pub sample_every_s: f64,
    /// Tick interval of `trajectories.csv` rows.
    pub trajectory_every_ticks: u64,
    /// Wall-time interval of the JSON statistics.
    pub publish_every: Duration,
    /// Continue from the snapshot a previous monitor of this run left in `out_dir`.
    pub resume: bool,
}

/// The monitor's snapshot in its output folder (`monitor-a.snap`, `monitor-b.snap`, saved
/// in turn), every `SNAPSHOT_EVERY` (longer if saving takes more than a tenth of that).
pub const SNAPSHOT_STEM: &str = "monitor";
const SNAPSHOT_KIND: SnapshotKind = SnapshotKind::Monitor;
const SNAPSHOT_EVERY: Duration = Duration::from_millis(200);

#[derive(Debug, thiserror::Error)]
pub enum MonitorError {
    #[error("zenoh failed to {what}: {source}")]
    Zenoh {
        what: &'static str,
        source: zenoh::Error,
    },
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the run ended before the monitor saw any world state")]
    NoState,
    #[error("monitor snapshot: {0}")]
    Resume(#[from] nodswarm_protocol::slots::SnapshotError),
}

/// Feeds events to the aggregate strictly in seq order: later ones wait in `pending`
/// until the world's log has filled the hole.
#[derive(Default)]
struct EventOrder {
    pending: std::collections::BTreeMap<u64, WorldEvent>,
}

impl EventOrder {
    /// Takes a live event; returns whether a hole now needs the log.
    fn offer(&mut self, agg: &mut Aggregator, e: WorldEvent) -> bool {
        if e.seq >= agg.next_event_seq() {
            self.pending.insert(e.seq, e);
        }
        self.drain(agg);
        !self.pending.is_empty()
    }

    fn drain(&mut self, agg: &mut Aggregator) {
        while let Some(e) = self.pending.remove(&agg.next_event_seq()) {
            agg.on_event(e);
        }
        // Anything below the next seq is a duplicate.
        let next = agg.next_event_seq();
        self.pending = self.pending.split_off(&next);
    }

    /// Asks the world's log for everything from the aggregate's next seq on. Returns
    /// false if the world did not answer (it may be restarting); the caller tries later.
    async fn fill_from_log(
        &mut self,
        agg: &mut Aggregator,
        session: &Session,
        keys: &Keys,
    ) -> bool {
        loop {
            let from = agg.next_event_seq();
            let selector = format!("{}?from={from}", keys.world_event_log());
            let Ok(replies) = session.get(selector).timeout(Duration::from_secs(2)).await else {
                return false;
            };
            let Ok(reply) = replies.recv_async().await else {
                return false;
            };
            let Ok(sample) = reply.result() else {
                return false;
            };
            let Ok(chunk) = codec::decode::<EventLogChunk>(&sample.payload().to_bytes()) else {
                warn!("undecodable event-log chunk");
                return false;
            };
            let got = chunk.events.len();
            for e in chunk.events {
                self.pending.insert(e.seq, e);
            }
            self.drain(agg);
            if got == 0 || agg.next_event_seq() >= chunk.log_len {
                return true;
            }
        }
    }
}

enum Input {
    State(WorldState),
    Event(WorldEvent),
    Telemetry(Telemetry),
    Bad(DropKind),
}

/// Runs until the world's final state arrives (or `shutdown`), writes the files and
/// returns the summary. Files are written on shutdown too, with `finished: false`.
pub async fn run(
    session: Session,
    opts: MonitorOptions,
    shutdown: CancellationToken,
) -> Result<Summary, MonitorError> {
    let keys = &opts.keys;
    let zerr = |what: &'static str| move |source| MonitorError::Zenoh { what, source };
    let (tx, mut rx) = mpsc::channel::<Input>(1 << 16);
    // Inputs that did not fit the channel: the files would then miss rows, so say so.
    let lost = Arc::new(AtomicU64::new(0));
    let state_tx = tx.clone();
    let state_lost = lost.clone();
    let _state = session
        .declare_subscriber(keys.world_state())
        .callback(move |s| {
            let input = codec::decode(&s.payload().to_bytes())
                .map_or(Input::Bad(DropKind::MalformedState), Input::State);
            if state_tx.try_send(input).is_err() {
                state_lost.fetch_add(1, Ordering::Relaxed);
            }
        })
        .await
        .map_err(zerr("subscribe to the world state"))?;
    let event_tx = tx.clone();
    let event_lost = lost.clone();
    let _events = session
        .declare_subscriber(keys.world_events())
        .callback(move |s| {
            let input = codec::decode(&s.payload().to_bytes())
                .map_or(Input::Bad(DropKind::MalformedEvent), Input::Event);
            if event_tx.try_send(input).is_err() {
                event_lost.fetch_add(1, Ordering::Relaxed);
            }
        })
        .await
        .map_err(zerr("subscribe to world events"))?;
    let tel_tx = tx.clone();
    let tel_lost = lost.clone();
    let _telemetry = session
        .declare_subscriber(keys.telemetry_all())
        .callback(move |s| {
            let input = codec::decode(&s.payload().to_bytes())
                .map_or(Input::Bad(DropKind::MalformedTelemetry), Input::Telemetry);
            if tel_tx.try_send(input).is_err() {
                tel_lost.fetch_add(1, Ordering::Relaxed);
            }
        })
        .await
        .map_err(zerr("subscribe to telemetry"))?;
    drop(tx);
    // The token last: the world starts when it sees it, and every subscription must be in
    // place by then.
    let _token = session
        .liveliness()
        .declare_token(keys.alive_monitor())
        .await
        .map_err(zerr("declare its liveliness token"))?;
    let stats_pub = session
        .declare_publisher(keys.monitor_stats())
        .congestion_control(CongestionControl::Drop)
        .await
        .map_err(zerr("declare the statistics publisher"))?;

    std::fs::create_dir_all(&opts.out_dir).map_err(|source| MonitorError::Write {
        path: opts.out_dir.clone(),
        source,
    })?;
    let mut agg = Aggregator::new(opts.sample_every_s, opts.trajectory_every_ticks);
    let mut next_commit = 0;
    if opts.resume {
        let (saved, damaged) =
            Slots::load::<Aggregator>(&opts.out_dir, SNAPSHOT_STEM, SNAPSHOT_KIND);
        for d in damaged {
            warn!("unusable monitor snapshot: {d}");
        }
        match saved.into_iter().next() {
            Some((commit, saved)) => {
                agg = saved;
                next_commit = commit + 1;
                info!(
                    tick = agg.state().map_or(0, |s| s.tick),
                    events = agg.next_event_seq(),
                    "resumed from the monitor snapshot"
                );
            }
            // Killed before its first snapshot: everything before now is a gap.
            None => warn!("no monitor snapshot: starting afresh"),
        }
        agg.mark_resumed();
    }
    let mut snapshots = Slots::open(
        &opts.out_dir,
        SNAPSHOT_STEM,
        SNAPSHOT_KIND,
        next_commit,
        false,
    )?;
    // The latest state, for a monitor that starts (or restarts) after the world did.
    if let Some(state) = query_state(&session, keys).await {
        agg.on_state(state);
    }
    let mut order = EventOrder::default();
    // Events from before this monitor's subscriptions (a late start or a restart).
    let mut log_behind = !order.fill_from_log(&mut agg, &session, keys).await;
    let mut drops = DropCounter::default();
    let mut publish = tokio::time::interval(opts.publish_every);
    // Ticks/s over the last publish interval, from the world's own tick counter.
    let mut rate_mark: Option<(Instant, u64)> = None;
    let mut ticks_per_s = 0.0;
    let mut first: Option<(Instant, u64)> = None;
    let mut next_snapshot = Instant::now() + SNAPSHOT_EVERY;
    let mut last_state_at = Instant::now();
    loop {
        if agg.state().is_some_and(|s| s.finished) {
            // Started (or restarted) after the end: nothing more will come.
            break;
        }
        tokio::select! {
            _ = shutdown.cancelled() => break,
            _ = publish.tick() => {
                let tick = agg.state().map_or(0, |s| s.tick);
                let now = Instant::now();
                if let Some((t0, k0)) = rate_mark {
                    let dt = now.duration_since(t0).as_secs_f64();
                    if dt > 0.0 { ticks_per_s = (tick - k0.min(tick)) as f64 / dt; }
                }
                rate_mark = Some((now, tick));
                publish_stats(&stats_pub, &agg, ticks_per_s).await;
                if now.duration_since(last_state_at) > Duration::from_secs(2) {
                    // Nothing for a while (this monitor was hung, or the final state was
                    // lost): ask for the latest state.
                    if let Some(state) = query_state(&session, keys).await {
                        last_state_at = Instant::now();
                        let finished = state.finished;
                        agg.on_state(state);
                        if finished {
                            break;
                        }
                    }
                }
                if log_behind {
                    log_behind = !order.fill_from_log(&mut agg, &session, keys).await;
                }
            }
            _ = tokio::time::sleep_until(next_snapshot) => {
                // Often (what a restart loses is what came after the last snapshot), but
                // never more than a tenth of the time on saving.
                let t0 = Instant::now();
                if let Err(e) = snapshots.save(&agg) {
                    warn!("monitor snapshot not saved: {e}");
                }
                next_snapshot = Instant::now() + SNAPSHOT_EVERY.max(t0.elapsed() * 10);
            }
            input = rx.recv() => {
                match input {
                    None => break,
                    Some(Input::State(s)) => {
                        last_state_at = Instant::now();
                        if first.is_none() && s.tick > 0 {
                            first = Some((Instant::now(), s.tick));
                        }
                        let finished = s.finished;
                        agg.on_state(s);
                        if finished { break; }
                    }
                    Some(Input::Event(e)) => {
                        // A new hole asks the log at once; while the log does not answer,
                        // the once-a-second retry is enough.
                        if order.offer(&mut agg, e) && !log_behind {
                            log_behind = !order.fill_from_log(&mut agg, &session, keys).await;
                        }
                    }
                    Some(Input::Telemetry(t)) => agg.on_telemetry(t),
                    Some(Input::Bad(kind)) => {
                        if drops.record(kind) { warn!(%kind, "dropped undecodable input"); }
                    }
                }
            }
        }
    }
    // Telemetry of the last tick may still be in flight behind the final state: drain
    // what is already queued, without waiting.
    while let Ok(input) = rx.try_recv() {
        match input {
            Input::Telemetry(t) => agg.on_telemetry(t),
            Input::Event(e) => {
                order.offer(&mut agg, e);
            }
            Input::State(s) => agg.on_state(s),
            Input::Bad(_) => {}
        }
    }
    // The finish event follows the final state; the log has every event (the world
    // lingers after the end, so it still answers).
    if !order.fill_from_log(&mut agg, &session, keys).await {
        warn!("the world's event log did not answer at the end: events.csv may miss events");
    }
    let wall = match (first, agg.state()) {
        (Some((t0, k0)), Some(s)) => {
            let elapsed_s = t0.elapsed().as_secs_f64();
            WallClock {
                elapsed_s,
                ticks_per_s: if elapsed_s > 0.0 {
                    (s.tick - k0.min(s.tick)) as f64 / elapsed_s
                } else {
                    0.0
                },
            }
        }
        _ => WallClock::default(),
    };
    publish_stats(&stats_pub, &agg, wall.ticks_per_s).await;
    let lost = lost.load(Ordering::Relaxed);
    if lost > 0 {
        warn!(
            lost,
            "inputs were lost (monitor too slow): time series may miss rows"
        );
    }
    let summary = agg.summary(wall).ok_or(MonitorError::NoState)?;
    write_outputs(&opts.out_dir, &agg, &summary)?;
    if summary.finished {
        // The run is complete: nothing left to resume.
        drop(snapshots);
        for path in Slots::paths(&opts.out_dir, SNAPSHOT_STEM) {
            let _ = std::fs::remove_file(path);
        }
    }
    info!(out = %opts.out_dir.display(), finished = summary.finished, "wrote the run's files");
    Ok(summary)
}

/// The world's latest state, if it answers within 2 s.
async fn query_state(session: &Session, keys: &Keys) -> Option<WorldState> {
    let replies = session
        .get(keys.world_state())
        .timeout(Duration::from_secs(2))
        .await
        .ok()?;
    let reply = replies.recv_async().await.ok()?;
    let sample = reply.result().ok()?;
    codec::decode::<WorldState>(&sample.payload().to_bytes()).ok()
}

async fn publish_stats(publisher: &zenoh::pubsub::Publisher<'_>, agg: &Aggregator, tps: f64) {
    if let Some(stats) = agg.stats(tps) {
        match serde_json::to_vec(&stats) {
            Ok(json) => {
                if let Err(e) = publisher.put(json).await {
                    warn!("statistics not published: {e}");
                }
            }
            Err(e) => warn!("statistics not serializable: {e}"),
        }
    }
}

fn write(path: &Path, contents: &[u8]) -> Result<(), MonitorError> {
    // Write then rename, so a reader never sees half a file.
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, contents)
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|source| MonitorError::Write {
            path: path.to_owned(),
            source,
        })
}

pub fn write_outputs(dir: &Path, agg: &Aggregator, summary: &Summary) -> Result<(), MonitorError> {
    std::fs::create_dir_all(dir).map_err(|source| MonitorError::Write {
        path: dir.to_owned(),
        source,
    })?;
    let json = serde_json::to_vec_pretty(summary).expect("a summary always serializes");
    write(&dir.join("summary.json"), &json)?;
    write(&dir.join("timeseries.csv"), agg.timeseries_csv().as_bytes())?;
    write(&dir.join("agents.csv"), agg.agents_csv().as_bytes())?;
    write(
        &dir.join("trajectories.csv"),
        agg.trajectories_csv().as_bytes(),
    )?;
    write(&dir.join("events.csv"), agg.events_csv().as_bytes())?;
    write(&dir.join("trash.csv"), agg.trash_csv().as_bytes())?;
    Ok(())
}
