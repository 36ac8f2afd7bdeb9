//! The world's clock (`TickClock`) and the loop's ticks that drive it. The lockstep clock
//! ends a tick when every live agent's command for it is in, or at the deadline; the
//! realtime clock ends it after `dt_s` of wall-clock time, taking each agent's latest
//! command; and in lockstep the clock pauses while the monitor is gone. `TickClock` owns
//! what the clocks keep between inputs (each robot's latest command, the commands of the
//! tick being collected, when the realtime tick ends, whether the monitor's absence was
//! waived) and decides from it; `WorldLoop::tick` hands it every command and death and
//! waits on the inbox while it says the tick is not over. The commands go to the core in
//! robot-id order; nothing here touches the world's state except through its methods.
//! The realtime clock also measures how late each tick took its commands against its
//! schedule (`TickLateness`), outside the world's state.

use std::collections::BTreeSet;
use std::time::Duration;

use nalgebra::Vector2;
use nodswarm_protocol::Command;
use tokio::time::Instant;
use tracing::{info, warn};

use super::{Waited, WorldLoop};
use crate::shell::lateness::TickLateness;
use crate::shell::options::{Clock, WorldError};

/// Inputs a tick takes from the inbox before it begins, at most: a flood delays a tick by
/// this much work, never more.
const WAITING_MAX: usize = 1024;

/// The clock's state: how it keeps time and what it keeps between inputs.
pub(super) struct TickClock {
    mode: Clock,
    /// Whether the lockstep clock waits for a gone monitor (`WorldOptions`).
    wait_for_monitor: bool,
    /// The clock waited a join timeout for a gone monitor and went on without it: it
    /// does not wait again until the monitor is back and gone once more.
    monitor_waived: bool,
    /// Each robot's latest accepted command and its tick (the realtime clock uses them).
    latest: Vec<Option<(u64, Vector2<f64>)>>,
    /// While a lockstep tick collects its commands: where an accepted one goes.
    slot: Option<TickSlot>,
    /// When the next realtime tick ends.
    next_tick_at: Instant,
    /// How late each realtime tick took its commands (`None` in lockstep).
    lateness: Option<TickLateness>,
}

/// The commands of the lockstep tick being collected, and the agents still owing one.
struct TickSlot {
    commands: Vec<Option<Vector2<f64>>>,
    pending: BTreeSet<u32>,
}

impl TickClock {
    /// A clock of `mode` for `robots` robots, whose realtime ticks last `dt_s`.
    pub(super) fn new(mode: Clock, robots: usize, wait_for_monitor: bool, dt_s: f64) -> Self {
        let lateness = matches!(mode, Clock::Realtime { .. }).then(|| TickLateness::new(dt_s));
        Self {
            mode,
            wait_for_monitor,
            monitor_waived: false,
            latest: vec![None; robots],
            slot: None,
            next_tick_at: Instant::now(),
            lateness,
        }
    }

    /// The realtime tick scheduled to end at `tick_end` took its commands at `taken`: its
    /// lateness is the time between (none if it was early).
    fn tick_taken(&mut self, tick_end: Instant, taken: Instant) {
        if let Some(lateness) = &mut self.lateness {
            lateness.record(taken.saturating_duration_since(tick_end));
        }
    }

    /// The lateness of the realtime ticks so far (`None` in lockstep), taken out.
    pub(super) fn take_lateness(&mut self) -> Option<TickLateness> {
        self.lateness.take()
    }

    /// The first tick starts now (after the start or the resume).
    pub(super) fn start_ticks(&mut self) {
        self.next_tick_at = Instant::now();
    }

    /// How many ticks old a command may be and still count (for the current tick in
    /// lockstep, none).
    pub(super) fn max_age_ticks(&self) -> u64 {
        match self.mode {
            Clock::Lockstep { .. } => 0,
            Clock::Realtime { max_age_ticks } => max_age_ticks,
        }
    }

    /// Whether `cmd` is the robot's latest accepted command, for the same tick, again.
    pub(super) fn is_repeat(&self, cmd: &Command) -> bool {
        self.latest.get(cmd.agent as usize).copied().flatten() == Some((cmd.tick, cmd.velocity))
    }

    /// An accepted command, while the world stands at `tick`: the robot's latest, and,
    /// during a lockstep tick, its command for this tick.
    pub(super) fn accept(&mut self, cmd: &Command, tick: u64) {
        let id = cmd.agent as usize;
        if let Some(latest) = self.latest.get_mut(id) {
            *latest = Some((cmd.tick, cmd.velocity));
        }
        if let Some(slot) = self.slot.as_mut().filter(|_| cmd.tick == tick) {
            if let Some(command) = slot.commands.get_mut(id) {
                *command = Some(cmd.velocity);
            }
            slot.pending.remove(&cmd.agent);
        }
    }

    /// Robot `id`'s agent is gone: the tick waits for its command no more.
    pub(super) fn agent_gone(&mut self, id: u32) {
        if let Some(slot) = &mut self.slot {
            slot.pending.remove(&id);
        }
    }

    /// The tick being collected is abandoned (the world stopped by a signal).
    pub(super) fn abandon_tick(&mut self) {
        self.slot = None;
    }

    /// Whether the lockstep clock waits for the monitor before the next tick.
    fn pauses_for_monitor(&self, monitor_alive: bool) -> bool {
        matches!(self.mode, Clock::Lockstep { .. })
            && self.wait_for_monitor
            && !monitor_alive
            && !self.monitor_waived
    }

    /// The monitor had its time (a join timeout) and is not there: the ticks do not wait
    /// for it until it is back and gone once more.
    pub(super) fn waive_monitor(&mut self) {
        self.monitor_waived = true;
    }

    /// The monitor is back: when it goes again, the ticks wait for it again.
    pub(super) fn monitor_back(&mut self) {
        self.monitor_waived = false;
    }

    /// A lockstep tick begins: `robots` commands to collect, owed by `pending`.
    fn open_slot(&mut self, robots: usize, pending: BTreeSet<u32>) {
        self.slot = Some(TickSlot {
            commands: vec![None; robots],
            pending,
        });
    }

    /// The agents that still owe this lockstep tick a command (none outside one).
    fn pending(&self) -> BTreeSet<u32> {
        self.slot
            .as_ref()
            .map(|s| s.pending.clone())
            .unwrap_or_default()
    }

    fn is_collecting(&self) -> bool {
        self.slot.as_ref().is_some_and(|s| !s.pending.is_empty())
    }

    /// The lockstep tick's commands, in robot-id order; the slot is closed.
    fn close_slot(&mut self) -> Vec<Option<Vector2<f64>>> {
        self.slot.take().map(|s| s.commands).unwrap_or_default()
    }

    /// When the realtime tick that begins now ends: `dt_s` after the last one ended.
    fn realtime_tick_end(&mut self, dt_s: f64) -> Instant {
        self.next_tick_at += Duration::from_secs_f64(dt_s);
        self.next_tick_at
    }

    /// The realtime tick `tick`'s commands, in robot-id order: each robot's latest if it
    /// is at most `max_age_ticks` old and its agent `is_alive`.
    fn fresh_commands(
        &self,
        tick: u64,
        max_age_ticks: u64,
        is_alive: impl Fn(u32) -> bool,
    ) -> Vec<Option<Vector2<f64>>> {
        let mut commands: Vec<Option<Vector2<f64>>> = vec![None; self.latest.len()];
        for (id, latest) in self.latest.iter().enumerate() {
            if let Some((at, v)) = latest {
                if tick.saturating_sub(*at) <= max_age_ticks && is_alive(id as u32) {
                    commands[id] = Some(*v);
                }
            }
        }
        commands
    }
}

impl WorldLoop {
    /// One tick: the scheduled trash and signals, the commands as the clock collects them,
    /// the step, and its commit (and the state, every `state_every` ticks and at the end).
    pub(super) async fn tick(&mut self) -> Result<(), WorldError> {
        self.handle_waiting().await?;
        self.judge_suspects().await?;
        let begin = self.world.begin_tick();
        if !begin.is_empty() {
            self.out.commit(&self.world, begin).await?;
        }
        let commands = match self.opts.clock {
            Clock::Lockstep { deadline, resend } => self.lockstep(deadline, resend).await?,
            Clock::Realtime { max_age_ticks } => self.realtime(max_age_ticks).await?,
        };
        let events = self.world.end_tick(&commands);
        // The checkpoint of the completed tick, with its events.
        self.out.commit(&self.world, events).await?;
        if self.world.tick() % u64::from(self.opts.state_every) == 0 || self.world.is_finished() {
            self.out.state(&self.world.snapshot()).await?;
        }
        Ok(())
    }

    /// Handles the inputs already waiting, at most `WAITING_MAX`, without waiting for more:
    /// a tick with no live agent collects nothing, and joins, deaths and fault reports
    /// must still be taken in the tick they arrive in, not after the end.
    async fn handle_waiting(&mut self) -> Result<(), WorldError> {
        for _ in 0..WAITING_MAX {
            let Ok(input) = self.rx.try_recv() else {
                break;
            };
            self.on_input(input).await?;
        }
        Ok(())
    }

    /// In lockstep the monitor is a participant: without it the time series would lose
    /// rows, so the world waits for it to come back (a restarted monitor), at most the
    /// join timeout, once: after that it goes on without it until it is back.
    pub(super) async fn wait_for_monitor(&mut self) -> Result<(), WorldError> {
        if !self.clock.pauses_for_monitor(self.monitor_alive) {
            return Ok(());
        }
        warn!(
            tick = self.world.tick(),
            "the monitor is gone: waiting for it"
        );
        let give_up_at = Instant::now() + self.opts.join_timeout;
        while !self.monitor_alive {
            match self.wait_until(give_up_at).await? {
                Waited::Handled => {}
                Waited::Closed => break,
                Waited::TimedOut => {
                    warn!(
                        tick = self.world.tick(),
                        "no monitor within the join timeout: going on without it"
                    );
                    self.clock.waive_monitor();
                    break;
                }
            }
        }
        if self.monitor_alive {
            info!(tick = self.world.tick(), "the monitor is back");
        }
        Ok(())
    }

    /// Sends every live agent its observation and waits for its command for this tick,
    /// re-sending every `resend`, until all are in or `deadline` has passed (the missing
    /// ones are counted and their robots stand still). An agent whose observation the
    /// scenario's lossy links drop this tick is neither sent one nor waited for.
    async fn lockstep(
        &mut self,
        deadline: Duration,
        resend: Duration,
    ) -> Result<Vec<Option<Vector2<f64>>>, WorldError> {
        let pending: BTreeSet<u32> = self.world.observed_agents().collect();
        self.out
            .observe_all(&self.world, pending.iter().copied())
            .await?;
        self.clock
            .open_slot(self.world.robot_count() as usize, pending);
        let collected = self.collect_lockstep(deadline, resend).await;
        let commands = self.clock.close_slot();
        collected?;
        Ok(commands)
    }

    /// The wait of `lockstep`, with its slot open.
    async fn collect_lockstep(
        &mut self,
        deadline: Duration,
        resend: Duration,
    ) -> Result<(), WorldError> {
        let deadline_at = Instant::now() + deadline;
        let mut resend_at = Instant::now() + resend;
        while self.clock.is_collecting() {
            let judge_at = self.next_judgement();
            tokio::select! {
                biased;
                _ = self.shutdown.cancelled() => return Err(WorldError::Interrupted),
                input = self.rx.recv() => {
                    let Some(input) = input else { break };
                    self.on_input(input).await?;
                }
                // A suspect of the world's own stall whose token did not come back is dead,
                // and the tick waits for it no more.
                _ = tokio::time::sleep_until(judge_at.unwrap_or(deadline_at)), if judge_at.is_some() => {
                    self.judge_suspects().await?;
                }
                _ = tokio::time::sleep_until(resend_at.min(deadline_at)) => {
                    if Instant::now() >= deadline_at {
                        self.judge_suspects().await?;
                        // Before counting a command as missed: is its agent still there?
                        // Its death may have been lost in a flood, and then the inbox counted
                        // the loss. Only then is every token read again: at 10 000 agents a
                        // read of every token took a sixth of the world's thread, and reading
                        // at every deadline made a slow tick slower still.
                        self.account_lost_inputs().await?;
                        let pending = self.clock.pending();
                        let missed = pending.len() as u64;
                        self.world.count_missed_commands(missed);
                        warn!(tick = self.world.tick(), missed, agents = ?pending, "command deadline passed");
                        break;
                    }
                    let pending = self.clock.pending();
                    self.out.observe_all(&self.world, pending).await?;
                    resend_at += resend;
                }
            }
        }
        Ok(())
    }

    /// Sends every live agent its observation, handles inputs until the tick's wall-clock
    /// end, then takes each live robot's latest command if it is at most `max_age_ticks`
    /// old (the others are counted as missed), and records how late after the tick's
    /// scheduled end that was. A world that fell behind finds the end already past, and
    /// takes the commands at once: late.
    async fn realtime(
        &mut self,
        max_age_ticks: u64,
    ) -> Result<Vec<Option<Vector2<f64>>>, WorldError> {
        let ids: Vec<u32> = self.world.observed_agents().collect();
        self.out.observe_all(&self.world, ids).await?;
        let tick_end = self.clock.realtime_tick_end(self.world.scenario().dt_s);
        loop {
            tokio::select! {
                biased;
                _ = self.shutdown.cancelled() => return Err(WorldError::Interrupted),
                _ = tokio::time::sleep_until(tick_end) => break,
                input = self.rx.recv() => {
                    let Some(input) = input else { break };
                    self.on_input(input).await?;
                }
            }
        }
        self.clock.tick_taken(tick_end, Instant::now());
        let world = &self.world;
        let commands = self
            .clock
            .fresh_commands(world.tick(), max_age_ticks, |id| world.is_alive(id));
        let live = self.world.observed_agents().count() as u64;
        let fresh = commands.iter().filter(|c| c.is_some()).count() as u64;
        self.world.count_missed_commands(live.saturating_sub(fresh));
        Ok(commands)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn realtime_clock(dt_s: f64) -> TickClock {
        TickClock::new(Clock::Realtime { max_age_ticks: 5 }, 4, true, dt_s)
    }

    #[test]
    fn a_realtime_tick_taken_at_or_before_its_end_is_on_time_and_one_past_the_margin_is_late() {
        // 20 Hz: on time within a quarter of 50 ms, 12.5 ms.
        let mut clock = realtime_clock(0.05);
        let end = Instant::now();
        clock.tick_taken(end, end);
        // Early (a world woken before its timer): 0 late, on time.
        clock.tick_taken(end + Duration::from_millis(5), end);
        clock.tick_taken(end, end + Duration::from_millis(12));
        clock.tick_taken(end, end + Duration::from_millis(13));
        // A world that fell a whole tick behind.
        clock.tick_taken(end, end + Duration::from_millis(60));
        let l = clock.take_lateness().expect("a realtime clock measures");
        assert_eq!((l.ticks(), l.late_ticks()), (5, 2));
        assert!((l.max_ms() - 60.0).abs() < 0.1);
        assert!(clock.take_lateness().is_none(), "taken out once");
    }

    #[test]
    fn the_lockstep_clock_measures_no_lateness() {
        let lockstep = Clock::Lockstep {
            deadline: Duration::from_secs(2),
            resend: Duration::from_millis(500),
        };
        let mut clock = TickClock::new(lockstep, 4, true, 0.05);
        let end = Instant::now();
        clock.tick_taken(end, end + Duration::from_secs(1));
        assert!(clock.take_lateness().is_none());
    }

    #[test]
    fn each_realtime_tick_ends_dt_after_the_last_schedule_not_after_the_last_end() {
        let mut clock = realtime_clock(0.1);
        clock.start_ticks();
        let start = clock.next_tick_at;
        let first = clock.realtime_tick_end(0.1);
        let second = clock.realtime_tick_end(0.1);
        // However late the first was taken, the second is due 200 ms after the start.
        assert_eq!(first - start, Duration::from_millis(100));
        assert_eq!(second - start, Duration::from_millis(200));
    }
}
