//! What a run cost, measured by the launcher from outside every process and written to
//! `resources.json` when the run ends (what `bench scale` reads):
//! - start-up: from the launch of the monitor and the agent processes to the world's first state, which it
//!   publishes once every agent has joined (or at its join timeout: `all_joined` says which);
//! - a steady window, from a quarter to three quarters of the run's ticks: ticks per second,
//!   the period of every tick in it (the interval between two consecutive world states as
//!   the launcher receives them, p50 and p99), and the CPU time (user and system) each
//!   class of process spent in it (world, monitor, agents, the launcher itself), read from
//!   `/proc/<pid>/stat`, and the context switches of their threads
//!   (`/proc/<pid>/task/*/status`);
//! - memory at half time: proportional (PSS) and resident (RSS) memory per process from
//!   `/proc/<pid>/smaps_rollup`.
//!
//! Best effort: a process that cannot be read is left out, a file that cannot be written
//! is a warning, never a failure of the run. It decides nothing about the run.

use std::path::Path;
use std::sync::{Arc, Mutex, PoisonError};

use hdrhistogram::Histogram;
use serde::Serialize;
use tokio::time::Instant;
use tracing::warn;

use super::proc::Procs;

/// Linux reports CPU times in `/proc/<pid>/stat` in clock ticks of `USER_HZ`, which the
/// kernel's user ABI fixes at 100 per second.
const USER_HZ: f64 = 100.0;

/// Proportional and resident memory of one process.
#[derive(Debug, Clone, Copy, Serialize)]
struct Memory {
    pss_kib: u64,
    rss_kib: u64,
}

fn memory_of(pid: u32) -> Option<Memory> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/smaps_rollup")).ok()?;
    parse_smaps_rollup(&text)
}

/// The proportional memory (PSS) of process `pid` in KiB, if it can be read.
pub(crate) fn pss_kib_of(pid: u32) -> Option<u64> {
    memory_of(pid).map(|m| m.pss_kib)
}

fn parse_smaps_rollup(text: &str) -> Option<Memory> {
    let field = |name: &str| {
        text.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse().ok())
    };
    Some(Memory {
        pss_kib: field("Pss:")?,
        rss_kib: field("Rss:")?,
    })
}

/// User plus system CPU seconds of process `pid` so far.
pub(crate) fn cpu_of(pid: u32) -> Option<f64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    parse_stat_cpu(&text)
}

/// `utime + stime` from a `/proc/<pid>/stat` line. The command name (field 2) is in
/// parentheses and may hold spaces, so fields are counted after its closing one.
fn parse_stat_cpu(text: &str) -> Option<f64> {
    let rest = &text[text.rfind(')')? + 1..];
    // After ")": state is field 3, so utime (14) and stime (15) are the 12th and 13th.
    let mut fields = rest.split_whitespace().skip(11);
    let utime: u64 = fields.next()?.parse().ok()?;
    let stime: u64 = fields.next()?.parse().ok()?;
    Some((utime + stime) as f64 / USER_HZ)
}

/// Context switches (voluntary and not) of every thread of process `pid` so far: each
/// voluntary one is a thread going to sleep, so about one wake-up.
pub(crate) fn switches_of(pid: u32) -> Option<f64> {
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).ok()?;
    let mut total = 0u64;
    for task in tasks.flatten() {
        if let Ok(text) = std::fs::read_to_string(task.path().join("status")) {
            total += parse_switches(&text);
        }
    }
    Some(total as f64)
}

fn parse_switches(status: &str) -> u64 {
    status
        .lines()
        .filter(|l| {
            l.starts_with("voluntary_ctxt_switches:")
                || l.starts_with("nonvoluntary_ctxt_switches:")
        })
        .filter_map(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        .sum()
}

/// The upper median (0 for none).
fn median(mut v: Vec<u64>) -> u64 {
    v.sort_unstable();
    v.get(v.len() / 2).copied().unwrap_or(0)
}

/// One figure for each class of process (CPU seconds, context switches).
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub(crate) struct PerClass {
    pub world: f64,
    pub monitor: f64,
    pub agents: f64,
    pub launcher: f64,
}

impl PerClass {
    /// `of(pid)` of every process, agents summed.
    fn read(procs: &Procs, of: impl Fn(u32) -> Option<f64>) -> Self {
        Self {
            world: of(procs.world.pid).unwrap_or(0.0),
            monitor: of(procs.monitor.pid).unwrap_or(0.0),
            agents: procs.agents.iter().filter_map(|a| of(a.pid)).sum(),
            launcher: of(std::process::id()).unwrap_or(0.0),
        }
    }

    /// Each figure times `k`.
    pub fn scaled(self, k: f64) -> Self {
        Self {
            world: self.world * k,
            monitor: self.monitor * k,
            agents: self.agents * k,
            launcher: self.launcher * k,
        }
    }

    /// Each figure less `earlier`'s.
    pub fn minus(self, earlier: Self) -> Self {
        Self {
            world: self.world - earlier.world,
            monitor: self.monitor - earlier.monitor,
            agents: self.agents - earlier.agents,
            launcher: self.launcher - earlier.launcher,
        }
    }
}

/// Tick periods, fed from the state subscriber's callback: the interval between two
/// consecutive ticks' states, recorded when both ticks are inside the window.
#[derive(Debug)]
struct Periods {
    window: (u64, u64),
    last: Option<(Instant, u64)>,
    /// Microseconds, 3 significant figures.
    us: Histogram<u64>,
}

/// The callback's handle on the tick periods.
#[derive(Debug, Clone)]
pub(super) struct TickClock(Arc<Mutex<Periods>>);

impl TickClock {
    /// A state of `tick` arrived `at`.
    pub fn arrived(&self, at: Instant, tick: u64) {
        let mut p = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some((t0, k0)) = p.last {
            if tick == k0 + 1 && k0 >= p.window.0 && tick <= p.window.1 {
                let us = at.duration_since(t0).as_micros().max(1);
                // Saturates rather than fails for an interval beyond the histogram's range.
                p.us.saturating_record(u64::try_from(us).unwrap_or(u64::MAX));
            }
        }
        p.last = Some((at, tick));
    }
}

/// One end of the window: when, at which tick, and the CPU and context switches so far.
#[derive(Debug, Clone, Copy)]
struct Point {
    at: Instant,
    tick: u64,
    cpu: PerClass,
    switches: PerClass,
}

/// The launcher's measurement of one run.
#[derive(Debug)]
pub(super) struct Meter {
    launched: Instant,
    ticks_total: u64,
    window: (u64, u64),
    start: Option<Start>,
    open: Option<Point>,
    close: Option<Point>,
    memory: Option<MemorySample>,
    clock: TickClock,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub(crate) struct Start {
    /// From the launch of the monitor and the agents to the world's first state.
    pub first_state_s: f64,
    /// Whether every robot had its agent in that state (else the world started at its
    /// join timeout with the agents present).
    pub all_joined: bool,
}

#[derive(Debug, Clone, Serialize)]
pub(crate) struct MemorySample {
    pub sampled_at_tick: u64,
    pub agent_processes_sampled: usize,
    pub agent_pss_kib_median: u64,
    pub agent_rss_kib_median: u64,
    /// Summed over the agent processes: divided by the agents, the memory per agent.
    pub agent_pss_kib_total: u64,
    world: Option<Memory>,
    monitor: Option<Memory>,
    launcher: Option<Memory>,
}

/// Percentiles of the tick period in the window, in milliseconds.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub(crate) struct Periodic {
    pub ticks: u64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

/// The steady window as written.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct WindowReport {
    pub from_tick: u64,
    pub to_tick: u64,
    pub wall_s: f64,
    pub ticks_per_s: f64,
    pub tick_period: Option<Periodic>,
    /// CPU seconds each class spent in the window.
    pub cpu_s: PerClass,
    /// Context switches of each class's threads in the window.
    pub switches: PerClass,
}

/// Everything measured, as `resources.json` holds it.
#[derive(Debug, Serialize)]
pub(crate) struct Measured {
    pub agents: u32,
    pub agent_processes: usize,
    pub start: Option<Start>,
    pub window: Option<WindowReport>,
    pub memory: Option<MemorySample>,
}

impl Measured {
    /// Writes `out/resources.json`.
    pub fn write(&self, out: &Path) {
        let path = out.join("resources.json");
        match serde_json::to_vec_pretty(self) {
            Ok(json) => {
                if let Err(e) = nodswarm_lab::run_files::write_atomic(&path, &json) {
                    warn!("{e:#}");
                }
            }
            Err(e) => warn!("resources not serializable: {e}"),
        }
    }
}

impl Meter {
    /// A meter for a run of `ticks_total` ticks, timed from now until `launching`.
    pub fn new(launched: Instant, ticks_total: u64) -> Self {
        let window = (ticks_total / 4, ticks_total * 3 / 4);
        let us = Histogram::new_with_bounds(1, 3_600_000_000, 3).expect("static bounds are valid");
        Self {
            launched,
            ticks_total,
            window,
            start: None,
            open: None,
            close: None,
            memory: None,
            clock: TickClock(Arc::new(Mutex::new(Periods {
                window,
                last: None,
                us,
            }))),
        }
    }

    /// The monitor and the agent processes start now.
    pub fn launching(&mut self, at: Instant) {
        self.launched = at;
    }

    /// The handle the state subscriber's callback records arrivals with.
    pub fn clock(&self) -> TickClock {
        self.clock.clone()
    }

    /// Whether `on_first_state` is still waiting for the world's first state.
    pub fn wants_first_state(&self) -> bool {
        self.start.is_none()
    }

    /// The world's first state, which it publishes when it starts the run.
    pub fn on_first_state(&mut self, at: Instant, all_joined: bool) {
        if self.start.is_none() {
            self.start = Some(Start {
                first_state_s: at.duration_since(self.launched).as_secs_f64(),
                all_joined,
            });
        }
    }

    /// The latest tick the launcher has seen: opens and closes the window, samples
    /// memory at half time.
    pub fn on_tick(&mut self, tick: u64, procs: &Procs) {
        if self.open.is_none() && tick >= self.window.0 {
            self.open = Some(point(tick, procs));
        }
        if self.close.is_none() && self.open.is_some() && tick >= self.window.1 {
            self.close = Some(point(tick, procs));
        }
        if self.memory.is_none() && tick * 2 >= self.ticks_total {
            self.memory = Some(sample_memory(tick, procs));
        }
    }

    fn window_report(&self) -> Option<WindowReport> {
        let (open, close) = (self.open?, self.close?);
        let wall_s = close.at.duration_since(open.at).as_secs_f64();
        let periods = self.clock.0.lock().unwrap_or_else(PoisonError::into_inner);
        let h = &periods.us;
        let ms = |us: u64| us as f64 / 1000.0;
        Some(WindowReport {
            from_tick: open.tick,
            to_tick: close.tick,
            wall_s,
            ticks_per_s: if wall_s > 0.0 {
                (close.tick - open.tick) as f64 / wall_s
            } else {
                0.0
            },
            tick_period: (!h.is_empty()).then(|| Periodic {
                ticks: h.len(),
                p50_ms: ms(h.value_at_quantile(0.5)),
                p99_ms: ms(h.value_at_quantile(0.99)),
                max_ms: ms(h.max()),
            }),
            cpu_s: close.cpu.minus(open.cpu),
            switches: close.switches.minus(open.switches),
        })
    }

    /// What was measured, for a run of `agents` agents in `agent_processes` processes.
    pub fn finish(&self, agents: u32, agent_processes: usize) -> Measured {
        Measured {
            agents,
            agent_processes,
            start: self.start,
            window: self.window_report(),
            memory: self.memory.clone(),
        }
    }
}

fn point(tick: u64, procs: &Procs) -> Point {
    Point {
        at: Instant::now(),
        tick,
        cpu: PerClass::read(procs, cpu_of),
        switches: PerClass::read(procs, switches_of),
    }
}

fn sample_memory(tick: u64, procs: &Procs) -> MemorySample {
    let mems: Vec<Memory> = procs
        .agents
        .iter()
        .filter_map(|a| memory_of(a.pid))
        .collect();
    MemorySample {
        sampled_at_tick: tick,
        agent_processes_sampled: mems.len(),
        agent_pss_kib_median: median(mems.iter().map(|m| m.pss_kib).collect()),
        agent_rss_kib_median: median(mems.iter().map(|m| m.rss_kib).collect()),
        agent_pss_kib_total: mems.iter().map(|m| m.pss_kib).sum(),
        world: memory_of(procs.world.pid),
        monitor: memory_of(procs.monitor.pid),
        launcher: memory_of(std::process::id()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_median_is_the_upper_middle_value_and_zero_for_none() {
        assert_eq!(median(vec![]), 0);
        assert_eq!(median(vec![5]), 5);
        assert_eq!(median(vec![9, 1, 5]), 5);
        assert_eq!(median(vec![4, 1, 3, 2]), 3);
    }

    #[test]
    fn pss_and_rss_are_read_from_smaps_rollup() {
        let text =
            "55d0c-7ffd [rollup]\nRss:                9216 kB\nPss:                4100 kB\n";
        let m = parse_smaps_rollup(text).expect("both fields");
        assert_eq!((m.pss_kib, m.rss_kib), (4100, 9216));
        assert!(parse_smaps_rollup("Rss: 1 kB\n").is_none());
    }

    #[test]
    fn cpu_time_is_utime_plus_stime_counted_after_the_command_name() {
        // A command name with spaces and a parenthesis must not shift the fields.
        let line = "4242 (nod (x) y) S 1 4242 4242 0 -1 4194560 500 0 0 0 250 37 0 0 20 0 9 0";
        assert_eq!(parse_stat_cpu(line), Some(2.87));
        assert_eq!(parse_stat_cpu("4242 (short) S 1"), None);
        // This process has a stat file, and its CPU time only grows.
        let a = cpu_of(std::process::id()).expect("own stat");
        let spin = (0..2_000_000u64).fold(0u64, |s, i| s.wrapping_add(i * i));
        assert!(spin > 0);
        assert!(cpu_of(std::process::id()).expect("own stat") >= a);
    }

    #[test]
    fn switches_add_the_voluntary_and_the_other_ones_of_every_thread() {
        let status =
            "Name:\tnodswarm\nvoluntary_ctxt_switches:\t120\nnonvoluntary_ctxt_switches:\t7\n";
        assert_eq!(parse_switches(status), 127);
        // This thread's own count (the process's sum can fall when other test threads
        // end): a sleep is a voluntary switch, and the sum over threads holds it.
        let own = || {
            parse_switches(&std::fs::read_to_string("/proc/thread-self/status").expect("status"))
        };
        let before = own();
        std::thread::sleep(std::time::Duration::from_millis(5));
        let after = own();
        assert!(after > before);
        assert!(switches_of(std::process::id()).expect("own threads") >= after as f64);
    }

    #[test]
    fn only_consecutive_ticks_inside_the_window_are_timed() {
        let meter = Meter::new(Instant::now(), 40);
        let clock = meter.clock();
        let t0 = Instant::now();
        let ms = |n: u64| t0 + std::time::Duration::from_millis(n);
        // Window: ticks 10 to 30. Tick 9 -> 10 starts outside it; 12 -> 14 skips one.
        for (at, tick) in [(0, 9), (5, 10), (7, 11), (10, 12), (30, 14), (31, 15)] {
            clock.arrived(ms(at), tick);
        }
        let p = clock.0.lock().expect("lock");
        assert_eq!(p.us.len(), 3, "10->11, 11->12 and 14->15");
        assert_eq!(p.us.max(), p.us.highest_equivalent(3000));
    }
}
