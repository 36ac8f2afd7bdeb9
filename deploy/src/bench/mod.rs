//! `nodswarm bench ...`, benchmarks that print figures. `scale` (its own module, with the
//! bare bus's round trip in `bus` and the minimal echo swarm over Zenoh's default
//! configuration in `echo`) runs whole swarms over the bus, and so does `realtime` (its
//! own module: the largest swarm a realtime run keeps on time, by bisection). The others run the
//! cores in this process, with no bus, on the lab's one tick loop (`nodswarm_lab::swarm`,
//! each with hooks of its own): `filter`, how the world step
//! with collision avoidance, the filter and the closest pair grow with the number of
//! robots at the default scenario's density (per-tick medians), `checkpoint`, what the
//! world's per-tick commit (event log and checkpoint) costs against the tick itself, and
//! `memory`, the peak resident memory of the one-process reference (`sim`, its rows
//! streamed to files as the monitor streams them) for runs of increasing length. The flags
//! are in `cli/bench.rs`.

use std::time::Instant;

use anyhow::Result;
use nalgebra::Vector2;
use nodswarm_lab::swarm::{Hooks, Swarm};
use nodswarm_protocol::WorldEvent;
use nodswarm_world_core::safety::{closest_pair, filter, SafetyParams};
use nodswarm_world_core::World;

use crate::cli::bench::{BenchCommand, CheckpointBenchArgs, FilterBenchArgs, MemoryBenchArgs};
use nodswarm_lab::UsageError;

mod bus;
mod echo;
mod realtime;
mod scale;

pub async fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Filter(a) => filter_bench(&a),
        BenchCommand::Checkpoint(a) => checkpoint_bench(&a),
        BenchCommand::Memory(a) => memory_bench(&a),
        BenchCommand::Scale(a) => scale::scale(&a).await,
        BenchCommand::Realtime(a) => realtime::realtime(&a).await,
        BenchCommand::Echo(a) => bus::echo(&a).await,
        BenchCommand::EchoAgent(a) => echo::echo_agent(&a).await,
    }
}

/// A field of `/proc/self/status` in KiB (`VmHWM`: peak resident, `VmRSS`: resident now);
/// `None` where there is no such file (not Linux).
/// A benchmark's output folder: `out`, or `out/bench-<name>-<now>`, claimed for `--out`
/// (its old results removed first with `replace`).
fn claim_out(
    out: Option<&std::path::Path>,
    name: &str,
    replace: bool,
) -> Result<(std::path::PathBuf, nodswarm_lab::folder::Claim)> {
    let out = out.map(std::path::Path::to_path_buf).unwrap_or_else(|| {
        std::path::PathBuf::from(format!(
            "out/bench-{name}-{}",
            nodswarm_protocol::wall::now_s()
        ))
    });
    let claim =
        nodswarm_lab::folder::claim(&out, "--out", replace, nodswarm_lab::folder::Resumes::Never)?;
    Ok((out, claim))
}

fn status_kib(field: &str) -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    text.lines()
        .find_map(|l| l.strip_prefix(field)?.strip_prefix(':'))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
}

fn mib(kib: Option<u64>) -> String {
    kib.map_or("n/a".into(), |k| format!("{:.1}", k as f64 / 1024.0))
}

/// Runs of increasing length in this one process: the peak resident memory (`VmHWM`)
/// only ever grows, so if it stays flat from one length to the next, nothing grows with
/// the length of a run. Beside it, the most rows the aggregate held at once and its
/// largest snapshot (what the monitor saves every 200 ms), sampled every 100 ticks.
fn memory_bench(a: &MemoryBenchArgs) -> Result<()> {
    use nodswarm_monitor_files::{Committed, Streams};
    use nodswarm_protocol::snapshot::{self, SnapshotKind};
    use nodswarm_world_core::Scenario;
    let (robots, lengths) = if a.quick {
        (50, vec![500, 1000, 2000])
    } else {
        (a.robots, a.ticks.clone())
    };
    if robots == 0 || robots > nodswarm_world_core::scenario::MAX_ROBOTS || lengths.contains(&0) {
        return Err(UsageError("--robots: 1 to 10000; --ticks: at least 1 each".into()).into());
    }
    let base = a.dir.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!("nodswarm-bench-memory-{}", std::process::id()))
    });
    println!(
        "{:>8} {:>8} {:>12} {:>12} {:>10} {:>14} {:>16}",
        "robots", "ticks", "peak MiB", "RSS MiB", "held rows", "snapshot KiB", "streamed MiB"
    );
    println!(
        "{:>8} {:>8} {:>12} {:>12}   (before the first run)",
        robots,
        0,
        mib(status_kib("VmHWM")),
        mib(status_kib("VmRSS"))
    );
    for &ticks in &lengths {
        let mut scenario = Scenario::default_scenario();
        scenario.robots.count = robots;
        let duration_s = ticks as f64 * scenario.dt_s;
        let scenario = scenario.with_duration(duration_s);
        scenario
            .validate()
            .map_err(|e| UsageError(format!("--ticks {ticks}: {e}")))?;
        let dir = base.join(format!("ticks-{ticks}"));
        std::fs::create_dir_all(&dir)
            .map_err(|e| anyhow::anyhow!("creating {}: {e}", dir.display()))?;
        let mut streams = Streams::create(&dir)?;
        let (mut held, mut snap, mut tick) = (0usize, 0usize, 0u64);
        nodswarm_lab::sim::simulate_into(&scenario, 1.0, a.trajectory_every, |rows, agg| {
            streams.append(&rows)?;
            held = held.max(agg.held_rows());
            if tick % 100 == 0 {
                let bytes = snapshot::to_bytes(SnapshotKind::Monitor, &(agg, Committed::default()));
                snap = snap.max(bytes.len());
            }
            tick += 1;
            Ok(())
        })?;
        let written = streams.commit()?;
        println!(
            "{robots:>8} {ticks:>8} {:>12} {:>12} {held:>10} {:>14.1} {:>16.1}",
            mib(status_kib("VmHWM")),
            mib(status_kib("VmRSS")),
            snap as f64 / 1024.0,
            (written.timeseries + written.trajectories) as f64 / (1024.0 * 1024.0)
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
    let _ = std::fs::remove_dir_all(&base);
    Ok(())
}

/// The upper median of a non-empty sample.
fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn checkpoint_bench(a: &CheckpointBenchArgs) -> Result<()> {
    use nodswarm_world_core::Scenario;
    use nodswarm_world_files::Store;
    if a.robots
        .iter()
        .any(|n| *n == 0 || *n > nodswarm_world_core::scenario::MAX_ROBOTS)
        || a.ticks == 0
    {
        return Err(UsageError("--robots: 1 to 10000 each; --ticks: at least 1".into()).into());
    }
    let base = a.dir.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!("nodswarm-bench-{}", std::process::id()))
    });
    println!(
        "{:>8} {:>14} {:>14} {:>16} {:>8}",
        "robots", "tick us", "commit us", "checkpoint KiB", "ratio"
    );
    for &n in &a.robots {
        let mut scenario = Scenario::default_scenario();
        scenario.robots.count = n;
        let (mut swarm, _) = Swarm::join(&scenario)?;
        let dir = base.join(format!("robots-{n}"));
        let _ = std::fs::remove_dir_all(&dir);
        let store =
            Store::create(&dir, a.durable, swarm.world().run_id()).map_err(anyhow::Error::msg)?;
        let mut commits = Commits {
            store,
            events: Vec::new(),
            started: Instant::now(),
            tick_us: Vec::new(),
            commit_us: Vec::new(),
        };
        swarm.run(a.ticks, &mut commits)?;
        let size = std::fs::metadata(dir.join("world-a.snap")).map_or(0, |m| m.len());
        let (t, c) = (median(commits.tick_us), median(commits.commit_us));
        println!(
            "{n:>8} {t:>14.1} {c:>14.1} {:>16.1} {:>8.2}",
            size as f64 / 1024.0,
            c / t
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
    let _ = std::fs::remove_dir_all(&base);
    Ok(())
}

/// The checkpoint bench's hooks: each tick timed from its start to the world's step, then
/// its commit (the tick's events and the world) to the store timed apart.
struct Commits {
    store: nodswarm_world_files::Store,
    events: Vec<WorldEvent>,
    started: Instant,
    tick_us: Vec<f64>,
    commit_us: Vec<f64>,
}

impl Hooks for Commits {
    fn before_tick(&mut self, _world: &mut World) -> Result<()> {
        self.events.clear();
        self.started = Instant::now();
        Ok(())
    }

    fn on_event(&mut self, event: WorldEvent) -> Result<()> {
        self.events.push(event);
        Ok(())
    }

    fn after_tick(&mut self, world: &World) -> Result<()> {
        let t1 = Instant::now();
        self.store
            .commit(world, &self.events)
            .map_err(anyhow::Error::msg)?;
        let t2 = Instant::now();
        self.tick_us.push((t1 - self.started).as_secs_f64() * 1e6);
        self.commit_us.push((t2 - t1).as_secs_f64() * 1e6);
        Ok(())
    }
}

/// Per size: the default scenario with the filter on, at its own density; after the
/// warm-up, each measured tick times the closest pair and the filter on the tick's
/// positions and commands (as the world would call them), then the world's whole step
/// (`end_tick`: clip, filter, integrate, pickups, closest pair), and the agents' steps.
fn filter_bench(a: &FilterBenchArgs) -> Result<()> {
    use nodswarm_world_core::Scenario;
    let mut base = Scenario::default_scenario();
    base.safety.enabled = true;
    if a.robots.is_empty()
        || a.robots
            .iter()
            .any(|n| *n == 0 || *n > nodswarm_world_core::scenario::MAX_ROBOTS)
        || a.ticks == 0
        || a.warmup.saturating_add(a.ticks) > base.ticks()
    {
        return Err(UsageError(format!(
            "--robots: 1 to 10000 each; --ticks: at least 1; --warmup + --ticks: at most {}",
            base.ticks()
        ))
        .into());
    }
    println!(
        "{:>8} {:>10} {:>16} {:>12} {:>14} {:>16} {:>12}",
        "robots",
        "arena m",
        "closest pair us",
        "filter us",
        "world step us",
        "world steps/s",
        "agents us"
    );
    for &n in &a.robots {
        let scenario = base
            .at_density(n)
            .map_err(|e| UsageError(format!("scenario at {n} robots: {e}")))?;
        let (mut swarm, _) = Swarm::join(&scenario)?;
        let s = scenario.safety;
        let mut timed = Timed {
            params: SafetyParams {
                safety_radius_m: s.safety_radius_m,
                barrier_gain: s.barrier_gain,
                class_k: s.class_k,
                sensing_radius_m: s.sensing_radius_m,
                arena: Some((scenario.arena.half_width_m, scenario.arena.half_height_m)),
            },
            speeds: (0..n).map(|id| scenario.speed_max_for(id)).collect(),
            warmup: a.warmup,
            tick: 0,
            started: Instant::now(),
            pair_us: Vec::new(),
            filter_us: Vec::new(),
            step_us: Vec::new(),
            agents_us: Vec::new(),
        };
        swarm.run(a.warmup + a.ticks, &mut timed)?;
        let Timed {
            pair_us,
            filter_us,
            step_us,
            agents_us,
            ..
        } = timed;
        let step = median(step_us);
        println!(
            "{n:>8} {:>10} {:>16.1} {:>12.1} {step:>14.1} {:>16.1} {:>12.1}",
            format!(
                "{:.1}x{:.1}",
                2.0 * scenario.arena.half_width_m,
                2.0 * scenario.arena.half_height_m
            ),
            median(pair_us),
            median(filter_us),
            1e6 / step,
            median(agents_us)
        );
    }
    Ok(())
}

/// The filter bench's hooks: after the warm-up, each tick times the agents' steps, the
/// closest pair and the filter on the tick's positions and commands (as the world would
/// call them), then the world's whole step.
struct Timed {
    params: SafetyParams,
    speeds: Vec<f64>,
    warmup: u64,
    /// The ticks stepped so far.
    tick: u64,
    /// When the last phase timed began.
    started: Instant,
    pair_us: Vec<f64>,
    filter_us: Vec<f64>,
    step_us: Vec<f64>,
    agents_us: Vec<f64>,
}

impl Hooks for Timed {
    fn on_event(&mut self, _event: WorldEvent) -> Result<()> {
        Ok(())
    }

    fn agents_stepping(&mut self) {
        self.started = Instant::now();
    }

    fn agents_stepped(&mut self, world: &World, commands: &[Option<Vector2<f64>>]) -> Result<()> {
        let agents_s = self.started.elapsed().as_secs_f64();
        if self.tick >= self.warmup {
            let state = world.snapshot();
            let pos: Vec<Vector2<f64>> = state.robots.iter().map(|r| r.position).collect();
            let cmd: Vec<_> = commands.iter().map(|c| c.unwrap_or_default()).collect();
            let active: Vec<bool> = commands.iter().map(Option::is_some).collect();
            let p = &self.params;
            let t1 = Instant::now();
            std::hint::black_box(closest_pair(&pos, p.sensing_radius_m));
            let t2 = Instant::now();
            std::hint::black_box(filter(p, &pos, &cmd, &self.speeds, &active));
            let t3 = Instant::now();
            self.pair_us.push((t2 - t1).as_secs_f64() * 1e6);
            self.filter_us.push((t3 - t2).as_secs_f64() * 1e6);
            self.agents_us.push(agents_s * 1e6);
        }
        self.started = Instant::now();
        Ok(())
    }

    fn after_tick(&mut self, _world: &World) -> Result<()> {
        if self.tick >= self.warmup {
            self.step_us
                .push(self.started.elapsed().as_secs_f64() * 1e6);
        }
        self.tick += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_memory_bench_runs_short_runs_and_leaves_no_files() {
        let tmp = tempfile::tempdir().expect("temp dir");
        let dir = tmp.path().join("bench");
        let args = MemoryBenchArgs {
            robots: 4,
            ticks: vec![40, 80],
            trajectory_every: 5,
            quick: false,
            dir: Some(dir.clone()),
        };
        memory_bench(&args).expect("runs");
        assert!(!dir.exists());
        let bad = MemoryBenchArgs {
            ticks: vec![0],
            ..args
        };
        assert!(memory_bench(&bad).is_err());
    }
}
