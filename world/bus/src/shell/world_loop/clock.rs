//! How the world's loop keeps time (a part of `WorldLoop`, split from its file): one tick of the lockstep clock (every live agent's command,
//! or the deadline) or of the realtime clock (fixed wall-clock ticks, each agent's latest
//! command), and the lockstep pause while the monitor is gone. The commands go to the core
//! in robot-id order; nothing here touches the world's state except through its methods.

use std::collections::BTreeSet;
use std::time::Duration;

use nalgebra::Vector2;
use tokio::time::Instant;
use tracing::{info, warn};

use super::{TickSlot, Waited, WorldLoop};

/// Inputs a tick takes from the inbox before it begins, at most: a flood delays a tick by
/// this much work, never more.
const WAITING_MAX: usize = 1024;
use crate::shell::options::{Clock, WorldError};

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
        let waits = matches!(self.opts.clock, Clock::Lockstep { .. })
            && self.opts.wait_for_monitor
            && !self.monitor_alive;
        if !waits || self.monitor_waived {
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
                    self.monitor_waived = true;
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
        self.slot = Some(TickSlot {
            commands: vec![None; self.world.robot_count() as usize],
            pending,
        });
        let collected = self.collect_lockstep(deadline, resend).await;
        let slot = self.slot.take();
        collected?;
        Ok(slot.map(|s| s.commands).unwrap_or_default())
    }

    /// The wait of `lockstep`, with its slot in place.
    async fn collect_lockstep(
        &mut self,
        deadline: Duration,
        resend: Duration,
    ) -> Result<(), WorldError> {
        let deadline_at = Instant::now() + deadline;
        let mut resend_at = Instant::now() + resend;
        while self.slot.as_ref().is_some_and(|s| !s.pending.is_empty()) {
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
                        let pending = self.slot.as_ref().map(|s| s.pending.clone()).unwrap_or_default();
                        let missed = pending.len() as u64;
                        self.world.count_missed_commands(missed);
                        warn!(tick = self.world.tick(), missed, agents = ?pending, "command deadline passed");
                        break;
                    }
                    let pending = self.slot.as_ref().map(|s| s.pending.clone()).unwrap_or_default();
                    self.out.observe_all(&self.world, pending).await?;
                    resend_at += resend;
                }
            }
        }
        Ok(())
    }

    /// Sends every live agent its observation, handles inputs until the tick's wall-clock
    /// end, then takes each live robot's latest command if it is at most `max_age_ticks`
    /// old (the others are counted as missed).
    async fn realtime(
        &mut self,
        max_age_ticks: u64,
    ) -> Result<Vec<Option<Vector2<f64>>>, WorldError> {
        let ids: Vec<u32> = self.world.observed_agents().collect();
        self.out.observe_all(&self.world, ids).await?;
        self.next_tick_at += Duration::from_secs_f64(self.world.scenario().dt_s);
        let tick_end = self.next_tick_at;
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
        let k = self.world.tick();
        let mut commands: Vec<Option<Vector2<f64>>> = vec![None; self.latest.len()];
        for (id, latest) in self.latest.iter().enumerate() {
            if let Some((tick, v)) = latest {
                if k.saturating_sub(*tick) <= max_age_ticks && self.world.is_alive(id as u32) {
                    commands[id] = Some(*v);
                }
            }
        }
        let live = self.world.observed_agents().count() as u64;
        let fresh = commands.iter().filter(|c| c.is_some()).count() as u64;
        self.world.count_missed_commands(live.saturating_sub(fresh));
        Ok(commands)
    }
}
