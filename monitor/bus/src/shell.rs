//! The monitor's Zenoh shell: feeds the aggregator from the world's state and events and
//! the agents' telemetry, publishes statistics as JSON about once a second of wall time,
//! has the world's event log confirm what it took (then, at a hole, at a state claiming
//! the end, and at the end), snapshots the aggregate every 200 ms (and resumes from it
//! with `--resume`), streams the rows of `timeseries.csv` and `trajectories.csv` to their
//! files at every snapshot (`nodswarm_monitor_files::Streams`: the snapshot holds how long each file was,
//! and a resumed monitor cuts them back to that), and writes the rest of the run's files
//! (`nodswarm_monitor_files::write`) when the run ends or on shutdown. One loop (`Monitor`) owns all state and
//! has one method per input; the Zenoh callbacks only decode and `try_send`
//! (`nodswarm_bus::Inbox`). What to take is the aggregate's decision
//! (`nodswarm_monitor_core::vetting`): the shell only logs each kind it drops once.

use std::path::PathBuf;
use std::time::Duration;

use nodswarm_bus::{DeclareError, Inbox, InboxReceiver};
use nodswarm_protocol::keys::Keys;
use nodswarm_protocol::slots::Slots;
use nodswarm_protocol::snapshot::SnapshotKind;
use nodswarm_protocol::{
    codec, DropCounter, DropKind, EventKind, EventLogChunk, StateChunk, Telemetry, WireMessage,
    WorldEvent, WorldState,
};
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;
use tracing::{info, warn};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::Session;

use nodswarm_monitor_core::aggregate::{Aggregator, Verdict};
use nodswarm_monitor_core::summary::{Summary, WallClock};
use nodswarm_monitor_web::{Feed, FRAME_EVERY};

use nodswarm_monitor_files::{write as write_outputs, Committed, OnDisk, OutputError, Streams};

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
    /// The live web view and metrics, handed a frame every `FRAME_EVERY` (`--http`).
    pub feed: Option<Feed>,
}

/// The monitor's snapshot in its output folder (`monitor-a.snap`, `monitor-b.snap`, saved
/// in turn), every `SNAPSHOT_EVERY` (longer if saving takes more than a tenth of that):
/// the aggregate, and how much of each streamed file it had handed out (`Committed`).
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
    #[error(transparent)]
    Output(#[from] OutputError),
    #[error("the run ended before the monitor saw any world state")]
    NoState,
    #[error("monitor snapshot: {0}")]
    Resume(#[from] nodswarm_protocol::slots::SnapshotError),
}

impl From<DeclareError> for MonitorError {
    fn from(e: DeclareError) -> Self {
        MonitorError::Zenoh {
            what: e.what,
            source: e.source,
        }
    }
}

enum Input {
    /// Boxed: a state is three times the size of the other inputs.
    State(Box<WorldState>),
    Event(WorldEvent),
    Telemetry(Telemetry),
    Bad(DropKind),
}

/// Whether the loop goes on after an input.
#[derive(PartialEq, Eq)]
enum Flow {
    Continue,
    End,
}

/// Runs until the world's final state arrives and its log confirms the end (or
/// `shutdown`), writes the files and returns the summary. Files are written on shutdown
/// too, with `finished: false`.
pub async fn run(
    session: Session,
    opts: MonitorOptions,
    shutdown: CancellationToken,
) -> Result<Summary, MonitorError> {
    let (inbox, mut rx) = Inbox::new(1 << 16);
    let _subscribers = subscribe(&session, &opts.keys, &inbox).await?;
    // Inputs that did not fit the channel: the files would then miss rows, so say so.
    let lost = inbox.lost_counter();
    drop(inbox);
    // The token last: the world starts when it sees it, and every subscription must be in
    // place by then.
    let _token = session
        .liveliness()
        .declare_token(opts.keys.alive_monitor())
        .await
        .map_err(|source| MonitorError::Zenoh {
            what: "declare its liveliness token",
            source,
        })?;
    let stats_pub = session
        .declare_publisher(opts.keys.monitor_stats())
        .congestion_control(CongestionControl::Drop)
        .await
        .map_err(|source| MonitorError::Zenoh {
            what: "declare the statistics publisher",
            source,
        })?;
    std::fs::create_dir_all(&opts.out_dir).map_err(|source| OutputError::Write {
        path: opts.out_dir.clone(),
        reason: source,
    })?;
    let mut monitor = Monitor::start(session, opts, stats_pub).await?;
    let mut publish = tokio::time::interval(monitor.opts.publish_every);
    let mut frames = tokio::time::interval(FRAME_EVERY);
    frames.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        if monitor.agg.is_finished() || monitor.agg.is_interrupted() {
            // Started (or restarted) after the end: nothing more will come.
            break;
        }
        let flow = tokio::select! {
            _ = shutdown.cancelled() => Flow::End,
            _ = publish.tick() => monitor.on_publish_tick().await,
            _ = frames.tick(), if monitor.opts.feed.is_some() => monitor.on_frame_tick(),
            _ = tokio::time::sleep_until(monitor.next_snapshot) => monitor.on_snapshot_tick(),
            input = rx.recv() => match input {
                None => Flow::End,
                Some(input) => monitor.apply(input).await,
            },
        };
        if flow == Flow::End {
            break;
        }
    }
    monitor.drain(&mut rx).await;
    monitor
        .end(lost.load(std::sync::atomic::Ordering::Relaxed))
        .await
}

/// The world's state and events and every agent's telemetry, into the inbox.
async fn subscribe(
    session: &Session,
    keys: &Keys,
    inbox: &Inbox<Input>,
) -> Result<[Subscriber<()>; 3], DeclareError> {
    fn decoded<M: WireMessage>(
        sample: &zenoh::sample::Sample,
        input: fn(M) -> Input,
        bad: DropKind,
    ) -> Option<Input> {
        Some(codec::decode(&sample.payload().to_bytes()).map_or(Input::Bad(bad), input))
    }
    Ok([
        inbox
            .subscribe(
                session,
                keys.world_state(),
                "subscribe to the world state",
                |s| decoded(&s, |w| Input::State(Box::new(w)), DropKind::MalformedState),
            )
            .await?,
        inbox
            .subscribe(
                session,
                keys.world_events(),
                "subscribe to world events",
                |s| decoded(&s, Input::Event, DropKind::MalformedEvent),
            )
            .await?,
        inbox
            .subscribe(
                session,
                keys.telemetry_all(),
                "subscribe to telemetry",
                |s| decoded(&s, Input::Telemetry, DropKind::MalformedTelemetry),
            )
            .await?,
    ])
}

/// The monitor loop's state: the aggregate and what the shell around it keeps.
struct Monitor {
    session: Session,
    opts: MonitorOptions,
    agg: Aggregator,
    /// `timeseries.csv` and `trajectories.csv`, appended at every snapshot and at the end.
    streams: Streams,
    snapshots: Slots,
    next_snapshot: Instant,
    stats_pub: Publisher<'static>,
    /// The world's log did not answer the last time a hole needed it.
    log_behind: bool,
    drops: DropCounter,
    /// Ticks/s over the last publish interval, from the world's own tick counter.
    rate_mark: Option<(Instant, u64)>,
    ticks_per_s: f64,
    /// The first state past tick 0 and when it came: the wall-clock figures start there.
    first: Option<(Instant, u64)>,
    last_state_at: Instant,
    /// A streamed file could not be written (a full disk): the run's record is cut short,
    /// and the monitor ends with this error instead of writing a summary of rows it lacks.
    failed: Option<OutputError>,
}

impl Monitor {
    /// A fresh aggregate, or the saved one with `--resume`; then the world's latest state
    /// and the events from before this monitor's subscriptions (a late start or a
    /// restart).
    async fn start(
        session: Session,
        opts: MonitorOptions,
        stats_pub: Publisher<'static>,
    ) -> Result<Self, MonitorError> {
        let mut agg = Aggregator::new(opts.sample_every_s, opts.trajectory_every_ticks);
        let mut next_commit = 0;
        let mut committed = None;
        if opts.resume {
            let (saved, damaged) =
                Slots::load::<(Aggregator, Committed)>(&opts.out_dir, SNAPSHOT_STEM, SNAPSHOT_KIND);
            for d in damaged {
                warn!("unusable monitor snapshot: {d}");
            }
            match saved.into_iter().next() {
                Some((commit, (saved, files))) => {
                    agg = saved;
                    committed = Some(files);
                    next_commit = commit + 1;
                    info!(
                        tick = agg.state().map_or(0, |s| s.tick),
                        events = agg.next_event_seq(),
                        "resumed from the monitor snapshot"
                    );
                }
                // Killed before its first snapshot, or every snapshot damaged: the rows
                // on disk stay, and the aggregate continues after them.
                None => warn!(
                    "no usable monitor snapshot: keeping the rows on disk and continuing after them"
                ),
            }
        }
        // What the previous monitor appended after its snapshot is cut away: the resumed
        // aggregate hands those rows out again (from the world's ring), or they fall in a
        // gap. Without a snapshot every complete row on disk is kept.
        let streams = match committed {
            Some(c) => {
                agg.mark_resumed();
                Streams::resume(&opts.out_dir, c)?
            }
            None if opts.resume => {
                let (streams, on_disk) = Streams::adopt(&opts.out_dir)?;
                agg.adopt_rows(on_disk.last_sample, on_disk.last_trajectory);
                if on_disk == OnDisk::default() {
                    agg.mark_resumed();
                } else {
                    info!(?on_disk, "continuing after the rows on disk");
                }
                streams
            }
            None => Streams::create(&opts.out_dir)?,
        };
        let snapshots = Slots::open(
            &opts.out_dir,
            SNAPSHOT_STEM,
            SNAPSHOT_KIND,
            next_commit,
            false,
        )?;
        // The latest state, for a monitor that starts (or restarts) after the world did.
        let state = query_state(&session, &opts.keys).await;
        let mut monitor = Monitor {
            session,
            opts,
            agg,
            streams,
            snapshots,
            next_snapshot: Instant::now(),
            stats_pub,
            log_behind: false,
            drops: DropCounter::default(),
            rate_mark: None,
            ticks_per_s: 0.0,
            first: None,
            last_state_at: Instant::now(),
            failed: None,
        };
        if let Some(state) = state {
            monitor.before_taking(&state).await;
            let verdict = monitor.agg.on_state(state);
            monitor.note(verdict);
        }
        monitor.log_behind = !monitor.fill_from_log().await;
        monitor.next_snapshot = Instant::now() + SNAPSHOT_EVERY;
        monitor.last_state_at = Instant::now();
        Ok(monitor)
    }

    async fn apply(&mut self, input: Input) -> Flow {
        match input {
            Input::State(s) => self.on_state(*s).await,
            Input::Event(e) => self.on_event(e).await,
            Input::Telemetry(t) => {
                let verdict = self.agg.on_telemetry(t);
                self.note(verdict);
                Flow::Continue
            }
            Input::Bad(kind) => {
                self.agg.count_drop(kind);
                self.note(Verdict::Dropped(kind));
                Flow::Continue
            }
        }
    }

    /// Logs the first drop of each kind (the aggregate counts them all).
    fn note(&mut self, verdict: Verdict) {
        if let Verdict::Dropped(kind) = verdict {
            if self.drops.record(kind) {
                warn!(
                    kind = kind.log_name(),
                    "dropped input (logged once per kind, counted always)"
                );
            }
        }
    }

    /// A state claiming the end is held until the log confirms it: the log is asked at
    /// once. The confirmed end ends the loop.
    async fn on_state(&mut self, s: WorldState) -> Flow {
        let tick = s.tick;
        self.before_taking(&s).await;
        let verdict = self.agg.on_state(s);
        self.note(verdict);
        if matches!(verdict, Verdict::Dropped(_)) {
            return Flow::Continue;
        }
        self.last_state_at = Instant::now();
        if let Some(feed) = &self.opts.feed {
            feed.on_state(tick);
        }
        if self.first.is_none() && tick > 0 {
            self.first = Some((Instant::now(), tick));
        }
        if verdict == Verdict::Held {
            self.log_behind = !self.fill_from_log().await;
        }
        self.flow()
    }

    /// An event; the world's `Interrupted` has the log confirm it at once, since it is the
    /// last the world logs: once confirmed (and the state at its tick taken) the loop ends,
    /// as at the run's end.
    async fn on_event(&mut self, e: WorldEvent) -> Flow {
        let interrupted = matches!(e.kind, EventKind::Interrupted);
        let verdict = self.agg.on_event(e);
        self.note(verdict);
        // A new hole asks the log at once; while the log does not answer, the
        // once-a-second retry is enough.
        if (interrupted || self.agg.missing_events()) && !self.log_behind {
            self.log_behind = !self.fill_from_log().await;
        }
        self.flow()
    }

    /// Whether the run is over for the monitor: finished, or interrupted (the world stops
    /// at that tick, and the monitor has all of it).
    fn flow(&self) -> Flow {
        if self.agg.is_finished() || self.agg.is_interrupted() {
            Flow::End
        } else {
            Flow::Continue
        }
    }

    /// Publishes the statistics; asks for the latest state when none came for a while,
    /// and the log for the events still missing or not yet confirmed.
    async fn on_publish_tick(&mut self) -> Flow {
        let tick = self.agg.state().map_or(0, |s| s.tick);
        let now = Instant::now();
        if let Some((t0, k0)) = self.rate_mark {
            let dt = now.duration_since(t0).as_secs_f64();
            if dt > 0.0 {
                self.ticks_per_s = (tick - k0.min(tick)) as f64 / dt;
            }
        }
        self.rate_mark = Some((now, tick));
        publish_stats(&self.stats_pub, &self.agg, self.ticks_per_s).await;
        if now.duration_since(self.last_state_at) > Duration::from_secs(2) {
            // Nothing for a while (this monitor was hung, or the final state was lost):
            // ask for the latest state.
            if let Some(state) = query_state(&self.session, &self.opts.keys).await {
                self.last_state_at = Instant::now();
                if self.on_state(state).await == Flow::End {
                    return Flow::End;
                }
            }
        }
        self.log_behind = !self.fill_from_log().await;
        self.flow()
    }

    /// Hands the live view its frame and metrics.
    fn on_frame_tick(&mut self) -> Flow {
        if let Some(feed) = &self.opts.feed {
            feed.publish(&self.agg, self.ticks_per_s);
        }
        Flow::Continue
    }

    /// Often (what a restart loses is what came after the last snapshot), but never more
    /// than a tenth of the time on saving. The rows handed out are appended and flushed
    /// first, so that the snapshot says how far each file is committed; if they cannot be
    /// written, no snapshot is saved (the last one still matches the files' beginning).
    fn on_snapshot_tick(&mut self) -> Flow {
        let t0 = Instant::now();
        match self.stream_rows(false) {
            Ok(committed) => {
                if let Err(e) = self.snapshots.save(&(&self.agg, committed)) {
                    warn!("monitor snapshot not saved: {e}");
                }
            }
            Err(e) => {
                // The table now ends at its last whole row; rows after a hole would be
                // worse than none.
                warn!("rows not appended, monitor snapshot not saved: {e}");
                self.failed = Some(e);
                return Flow::End;
            }
        }
        self.next_snapshot = Instant::now() + SNAPSHOT_EVERY.max(t0.elapsed() * 10);
        Flow::Continue
    }

    /// Before a state past the tick needed next is taken: the ticks in between from the
    /// world's ring. For a state claiming the end, only once the log confirms that end (a
    /// forged one asks the log, as it would anyway, and never the ring).
    async fn before_taking(&mut self, s: &WorldState) {
        if !self.agg.wants_ring_before(s) {
            return;
        }
        if s.finished && !self.agg.end_confirmed_at(s.tick) {
            self.log_behind = !self.fill_from_log().await;
            if !self.agg.end_confirmed_at(s.tick) {
                return;
            }
        }
        self.catch_up(s).await;
    }

    /// Takes from the world's ring of recent states the ticks this monitor missed before
    /// `s` (it stalled, or restarted), in tick order, as far as the ring still has them;
    /// what it has no more the aggregate records as a `lost` gap when it takes the next
    /// state. Normal runs never come here: their states arrive one tick after another.
    async fn catch_up(&mut self, s: &WorldState) {
        if !self.agg.wants_ring_before(s) {
            return;
        }
        let from_tick = self.agg.next_tick();
        // Each round takes at least one state or stops.
        loop {
            let from = self.agg.next_tick();
            if from >= s.tick {
                break;
            }
            let Some(chunk) = self.query_ring(from, s.tick).await else {
                warn!(
                    from,
                    to = s.tick,
                    "the world's ring of states did not answer"
                );
                break;
            };
            for state in chunk.states {
                if state.tick >= from && state.tick < s.tick {
                    let verdict = self.agg.on_recovered_state(state);
                    self.note(verdict);
                }
            }
            if self.agg.next_tick() == from {
                break;
            }
        }
        let to_tick = self.agg.next_tick();
        if to_tick > from_tick {
            info!(
                from = from_tick,
                to = to_tick - 1,
                "took missed states from the world's ring"
            );
        }
    }

    /// One chunk of the world's ring of states, ticks `from..to`; `None` if it did not
    /// answer within 2 s. An undecodable answer is counted as a malformed state.
    async fn query_ring(&mut self, from: u64, to: u64) -> Option<StateChunk> {
        let selector = format!("{}?from={from};to={to}", self.opts.keys.world_state_ring());
        let replies = self
            .session
            .get(selector)
            .timeout(Duration::from_secs(2))
            .await
            .ok()?;
        let reply = replies.recv_async().await.ok()?;
        let sample = reply.result().ok()?;
        match codec::decode::<StateChunk>(&sample.payload().to_bytes()) {
            Ok(chunk) => Some(chunk),
            Err(_) => {
                self.agg.count_drop(DropKind::MalformedState);
                self.note(Verdict::Dropped(DropKind::MalformedState));
                None
            }
        }
    }

    /// Telemetry of the last ticks may still be in flight behind the final state (after a
    /// stall, the agents' telemetry of every tick the ring gave back): takes what comes
    /// until the inbox has been quiet for `QUIET`, at most `QUIET_MAX` in all.
    async fn drain(&mut self, rx: &mut InboxReceiver<Input>) {
        const QUIET: Duration = Duration::from_millis(200);
        const QUIET_MAX: Duration = Duration::from_secs(2);
        if !self.agg.is_finished() {
            // Stopped before the end: what is queued, without waiting.
            while let Ok(input) = rx.try_recv() {
                self.take_late(input);
            }
            return;
        }
        let until = Instant::now() + QUIET_MAX;
        loop {
            let now = Instant::now();
            if now >= until {
                break;
            }
            let wait = QUIET.min(until - now);
            let Ok(Some(input)) = tokio::time::timeout(wait, rx.recv()).await else {
                break;
            };
            self.take_late(input);
        }
    }

    /// One input after the end: taken without waiting for anything else.
    fn take_late(&mut self, input: Input) {
        let verdict = match input {
            Input::Telemetry(t) => self.agg.on_telemetry(t),
            Input::Event(e) => self.agg.on_event(e),
            Input::State(s) => self.agg.on_state(*s),
            Input::Bad(kind) => {
                self.agg.count_drop(kind);
                Verdict::Dropped(kind)
            }
        };
        self.note(verdict);
    }

    /// The last events from the log, the final statistics and the run's files; the
    /// snapshots are removed once the run is complete.
    async fn end(mut self, lost: u64) -> Result<Summary, MonitorError> {
        if let Some(e) = self.failed.take() {
            return Err(e.into());
        }
        // The finish event follows the final state; the log has every event (the world
        // lingers after the end, so it still answers).
        if !self.fill_from_log().await {
            warn!("the world's event log did not answer at the end: events.csv may miss events");
        }
        let wall = self.wall_clock();
        publish_stats(&self.stats_pub, &self.agg, wall.ticks_per_s).await;
        if let Some(feed) = &self.opts.feed {
            // The final frame, then the end of the live view: every open page gets it as
            // its last event and keeps it, and no stream holds the web server open.
            feed.publish(&self.agg, wall.ticks_per_s);
            feed.close();
        }
        if lost > 0 {
            warn!(
                lost,
                "inputs were lost (monitor too slow): time series may miss rows"
            );
        }
        let summary = self.agg.summary(wall).ok_or(MonitorError::NoState)?;
        self.stream_rows(true)?;
        write_outputs(&self.opts.out_dir, &self.agg, &summary)?;
        if summary.finished {
            // The run is complete: nothing left to resume.
            drop(self.snapshots);
            for path in Slots::paths(&self.opts.out_dir, SNAPSHOT_STEM) {
                let _ = std::fs::remove_file(path);
            }
        }
        info!(
            out = %self.opts.out_dir.display(),
            finished = summary.finished,
            interrupted_at_tick = ?summary.interrupted_at_tick,
            "wrote the run's files"
        );
        Ok(summary)
    }

    /// Appends the rows the aggregate hands out (all of them, settled or not, with `all`:
    /// the end) and flushes the files.
    fn stream_rows(&mut self, all: bool) -> Result<Committed, OutputError> {
        let rows = if all {
            self.agg.drain_all_rows()
        } else {
            self.agg.drain_rows()
        };
        self.streams.append(&rows)?;
        self.streams.commit()
    }

    /// The run's wall time from the world's `started` and `finished` events; before the
    /// end (a monitor stopped early), ticks per wall second from the first state past
    /// tick 0 this monitor saw to now.
    fn wall_clock(&self) -> WallClock {
        if let Some(wall) = self.agg.world_wall_clock() {
            return wall;
        }
        match (self.first, self.agg.state()) {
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
        }
    }

    /// Asks the world's log for everything from the first event it has not confirmed on
    /// (events missed, and events taken from the bus), and has the aggregate check what it
    /// took against it. Returns false if the world did not answer (it may be restarting);
    /// the caller tries later.
    async fn fill_from_log(&mut self) -> bool {
        loop {
            let from = self.agg.log_wanted_from();
            let selector = format!("{}?from={from}", self.opts.keys.world_event_log());
            let Ok(replies) = self
                .session
                .get(selector)
                .timeout(Duration::from_secs(2))
                .await
            else {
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
            let fill = self.agg.on_log_chunk(chunk);
            for kind in fill.dropped {
                self.note(Verdict::Dropped(kind));
            }
            if fill.complete {
                return true;
            }
        }
    }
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

async fn publish_stats(publisher: &Publisher<'_>, agg: &Aggregator, tps: f64) {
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
