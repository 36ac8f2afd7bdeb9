//! `nodswarm sim`: the world core and every agent core in one process, no bus, stepped by
//! the in-process swarm's tick loop (`swarm`), exactly as the lockstep world does over
//! Zenoh; the same aggregator hands out the same rows, appended to the files by the
//! monitor's writer (`nodswarm_monitor_files::Streams`), which writes the same files. It is the reference
//! that `run` must equal, so it must never depend on the bus, a wall clock or the host.
//! Its events are the world core's own, handed to the aggregator as the world's log, and
//! it logs the end as the world process does; an input the aggregator drops is an error
//! here.

use std::time::Instant;

use anyhow::{bail, Context, Result};
use nodswarm_monitor_core::summary::WallClock;
use nodswarm_monitor_core::{Aggregator, StreamedRows, Verdict};
use nodswarm_protocol::{EventKind, Telemetry, WorldEvent};
use nodswarm_world_core::{Scenario, World};

use nodswarm_monitor_files::Streams;

use crate::folder::Claim;
use crate::run_files::{print_summary, write_scenario};
pub use crate::swarm::in_process;
use crate::swarm::{Hooks, Swarm};

/// Runs `scenario` to its end, collecting every row of the streamed tables; returns the
/// aggregate, the wall-clock figures and the rows. For the offline commands and tests,
/// whose runs are short: `nodswarm sim` streams the rows to their files instead.
pub fn simulate(
    scenario: &Scenario,
    sample_every_s: f64,
    trajectory_every_ticks: u64,
) -> Result<(Aggregator, WallClock, StreamedRows)> {
    let mut all = StreamedRows::default();
    let (agg, wall) = simulate_into(
        scenario,
        sample_every_s,
        trajectory_every_ticks,
        |rows, _| {
            all.extend(rows);
            Ok(())
        },
    )?;
    Ok((agg, wall, all))
}

/// Runs `scenario` to its end, handing `rows` the rows the aggregate hands out after
/// every tick (with the aggregate as it is then), then the rest at the end, so that the
/// aggregate holds only the rows not yet settled; returns the aggregate and the
/// wall-clock figures.
pub fn simulate_into(
    scenario: &Scenario,
    sample_every_s: f64,
    trajectory_every_ticks: u64,
    rows: impl FnMut(StreamedRows, &Aggregator) -> Result<()>,
) -> Result<(Aggregator, WallClock)> {
    simulate_removing(scenario, sample_every_s, trajectory_every_ticks, &[], rows)
}

/// `simulate_into`, removing agents during the run: each `(tick, id)` of `removals`
/// (sorted by tick) marks agent `id` dead at the start of that tick, as the world does
/// when an agent's liveliness token goes; its robot stops where it is.
pub fn simulate_removing(
    scenario: &Scenario,
    sample_every_s: f64,
    trajectory_every_ticks: u64,
    removals: &[(u64, u32)],
    rows: impl FnMut(StreamedRows, &Aggregator) -> Result<()>,
) -> Result<(Aggregator, WallClock)> {
    debug_assert!(removals.windows(2).all(|w| w[0].0 <= w[1].0));
    let (mut swarm, joined) = Swarm::join(scenario)?;
    let mut agg = Aggregator::new(sample_every_s, trajectory_every_ticks);
    for e in joined
        .into_iter()
        .chain(swarm.world_mut().initial_trash_events())
    {
        logged(&mut agg, e)?;
    }
    taken(agg.on_state(swarm.world().snapshot()))?;
    let started = Instant::now();
    let mut hooks = Reference {
        agg,
        removals: removals.iter().peekable(),
        rows,
    };
    swarm.run(u64::MAX, &mut hooks)?;
    let Reference {
        mut agg, mut rows, ..
    } = hooks;
    // The end, logged after the final state as the world process logs it: the aggregate
    // takes the final state once the log confirms it.
    let finished = swarm.world_mut().event(EventKind::Finished);
    logged(&mut agg, finished)?;
    let rest = agg.drain_all_rows();
    rows(rest, &agg)?;
    let elapsed_s = started.elapsed().as_secs_f64();
    let ticks = swarm.world().tick() as f64;
    Ok((
        agg,
        WallClock {
            elapsed_s,
            ticks_per_s: if elapsed_s > 0.0 {
                ticks / elapsed_s
            } else {
                0.0
            },
        },
    ))
}

/// The reference's hooks: the removals due, every event and telemetry to the aggregate,
/// and after each tick its state, then the rows the aggregate settled to `rows`.
struct Reference<'a, R> {
    agg: Aggregator,
    removals: std::iter::Peekable<std::slice::Iter<'a, (u64, u32)>>,
    rows: R,
}

impl<R: FnMut(StreamedRows, &Aggregator) -> Result<()>> Hooks for Reference<'_, R> {
    fn before_tick(&mut self, world: &mut World) -> Result<()> {
        while let Some((_, id)) = self.removals.next_if(|(tick, _)| *tick <= world.tick()) {
            if let Some(e) = world.mark_dead(*id) {
                logged(&mut self.agg, e)?;
            }
        }
        Ok(())
    }

    fn on_event(&mut self, event: WorldEvent) -> Result<()> {
        logged(&mut self.agg, event)
    }

    fn on_telemetry(&mut self, telemetry: Telemetry) -> Result<()> {
        taken(self.agg.on_telemetry(telemetry))
    }

    fn after_tick(&mut self, world: &World) -> Result<()> {
        taken(self.agg.on_state(world.snapshot()))?;
        let settled = self.agg.drain_rows();
        (self.rows)(settled, &self.agg)
    }
}

/// Hands the aggregate one event of the world core's log.
fn logged(agg: &mut Aggregator, e: WorldEvent) -> Result<()> {
    taken(agg.on_logged_event(e))
}

/// The world and agent cores in one process send nothing the aggregate may drop.
fn taken(verdict: Verdict) -> Result<()> {
    match verdict {
        Verdict::Taken | Verdict::Held => Ok(()),
        Verdict::Dropped(kind) => bail!(
            "the aggregate dropped an input of the cores as {}",
            kind.log_name()
        ),
    }
}

/// `nodswarm sim`.
#[derive(Debug)]
pub struct SimConfig {
    pub scenario: Scenario,
    /// The output folder, its old results (with `--replace`) to be removed first.
    pub out: Claim,
    pub trajectory_every: u64,
}

/// `nodswarm sim`: simulates, then writes the same files and report as `run`.
pub fn run(cfg: SimConfig) -> Result<()> {
    let SimConfig {
        scenario,
        out,
        trajectory_every,
    } = cfg;
    out.prepare()?;
    let out = out.dir();
    write_scenario(out, &scenario)?;
    let mut streams = Streams::create(out)?;
    let (agg, wall) = simulate_into(&scenario, 1.0, trajectory_every, |rows, _| {
        Ok(streams.append(&rows)?)
    })?;
    streams.commit()?;
    let summary = agg.summary(wall).context("no state")?;
    nodswarm_monitor_files::write(out, &agg, &summary)?;
    // The report reads the tables back, as after `run`.
    crate::report::write(out, &scenario, &summary).context("writing the report")?;
    print_summary(&summary, out);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One robot, alone in an arena, in a scenario where its bias is fixed: no trash, and
    /// q0 and eps so large that q = (0 + q0) / (distance + eps) stays at 1 whatever the
    /// robot travels, so b = tanh(1) - tanh(3) = -0.23 from the first tick in patch 1.
    /// Only the speed limit is a parameter.
    fn lone_robot(speed_max_mps: f64) -> Scenario {
        Scenario::from_toml(&format!(
            r#"
            name = "twin"
            seed = 7
            duration_s = 40.0
            dt_s = 0.05
            telemetry_every = 1
            [arena]
            half_width_m = 1.6
            half_height_m = 1.0
            [patches]
            inner_x_m = 0.5
            outer_x_m = 1.0
            half_height_m = 0.6
            [trash]
            initial = [0, 0]
            pickup_radius_m = 0.05
            placement = "uniform"
            [model]
            d = 1.0
            u = 1.3
            k = 10.0
            sigma = 0.1
            kx = 0.11
            ky = 0.15
            kz = 2.0
            q_min = 3.0
            q0 = 1.000001e9
            eps = 1.0e9
            z0_abs = 1.0
            arrive_radius_m = 0.05
            substeps = 4
            [robots]
            count = 1
            speed_max_mps = {speed_max_mps}
            placement = "alternate"
            [[robots.overrides]]
            id = 0
            x_m = 0.75
            y_m = 0.0
            "#
        ))
        .expect("valid scenario")
    }

    /// `s` with every length multiplied by `c`: the arena, the patches (so l too), the
    /// robots' own start positions, the pickup, arrival and safety radii, and the speed
    /// limits (a length per second). Everything else stays: times (tick, duration, stall
    /// time, event times), rates (K_x, K_y, 1/s), the dimensionless model values (d, u, k,
    /// sigma, K_z, q_min, q0, eps, |z(0)|) and the numbers of pieces, since the model
    /// works in units of l. The safety filter's gain would have to change with its
    /// class-K function; the default scenario runs without the filter.
    fn scaled(s: &Scenario, c: f64) -> Scenario {
        let mut t = s.clone();
        t.name = format!("{}-x{c}", s.name);
        t.arena.half_width_m *= c;
        t.arena.half_height_m *= c;
        t.patches.inner_x_m *= c;
        t.patches.outer_x_m *= c;
        t.patches.half_height_m *= c;
        t.trash.pickup_radius_m *= c;
        t.model.arrive_radius_m *= c;
        t.robots.speed_max_mps *= c;
        for o in &mut t.robots.overrides {
            o.x_m = o.x_m.map(|x| x * c);
            o.y_m = o.y_m.map(|y| y * c);
            o.speed_max_mps = o.speed_max_mps.map(|v| v * c);
        }
        t.safety.safety_radius_m *= c;
        t.safety.sensing_radius_m *= c;
        t.validate().expect("the scaled scenario is valid");
        t
    }

    #[test]
    fn the_default_scenario_scaled_to_l_2_m_keeps_its_robots_in_their_patches_and_allocates_the_same(
    ) {
        // The model works in units of l, so a world scaled by c is the same run in other
        // units: every robot at c times the position, with the same opinion. With c = 2
        // that holds bit for bit, not only to a tolerance: multiplying by a power of two
        // is exact, so each floating-point operation on scaled lengths rounds exactly as
        // on the originals (the random draws, low + v (high - low), scale too), and each
        // comparison of lengths (patch edges, pickup and arrival radii, speed limits)
        // comes out the same. So the per-patch counts must be equal at every tick.
        let base = Scenario::default_scenario();
        assert_eq!(base.patches.outer_x_m, 1.0);
        assert!(!base.safety.enabled);
        let big = scaled(&base, 2.0);
        let (_, _, a) = simulate(&base, 1.0, 1).expect("runs");
        let (_, _, b) = simulate(&big, 1.0, 1).expect("runs");
        let (ra, rb) = (&a.trajectories, &b.trajectories);
        assert_eq!(ra.len(), rb.len());
        for (r, s) in ra.iter().zip(rb) {
            assert_eq!((r.tick, r.agent), (s.tick, s.agent));
            assert_eq!(
                r.patch, s.patch,
                "robot {} at tick {}: patch {:?} at l = 1 m, {:?} at l = 2 m ({}, {})",
                r.agent, r.tick, r.patch, s.patch, s.x, s.y
            );
            assert_eq!(
                (2.0 * r.x, 2.0 * r.y),
                (s.x, s.y),
                "robot {} at tick {}",
                r.agent,
                r.tick
            );
            assert_eq!(r.opinion, s.opinion, "robot {} at tick {}", r.agent, r.tick);
        }
        // Allocation, pickups and switches over time.
        let series = |rows: &StreamedRows| {
            rows.timeseries
                .iter()
                .map(|s| (s.tick, s.allocation, s.collected, s.switches))
                .collect::<Vec<_>>()
        };
        assert_eq!(series(&a), series(&b));
        // And the robots work in the patches: 94 % of robot-ticks (measured 93.5 %) are
        // inside one, the rest in transit between them.
        let in_patch = rb.iter().filter(|r| r.patch.is_some()).count() as f64;
        let share = in_patch / rb.len() as f64;
        assert!(
            share > 0.9,
            "only {share:.3} of robot-ticks in a patch at l = 2 m"
        );
    }

    /// (first time z < 0, b over the run) for the lone robot at `speed_max_mps`.
    fn switch_time(speed_max_mps: f64) -> (f64, Vec<f64>) {
        let (_, _, rows) = simulate(&lone_robot(speed_max_mps), 1.0, 1).expect("runs");
        let opinions: Vec<_> = rows
            .trajectories
            .into_iter()
            .filter_map(|r| r.opinion.map(|o| (r.t_s, o)))
            .collect();
        let b = opinions.iter().map(|(_, o)| o.b).collect();
        let t = opinions
            .iter()
            .find(|(_, o)| o.z < 0.0)
            .map(|(t_s, _)| *t_s)
            .expect("the robot switches within 40 s");
        (t, b)
    }

    #[test]
    fn a_robot_with_half_the_speed_limit_switches_later_than_its_twin_in_the_world() {
        // Twins: the same robot (same id, seed, start and waypoint draws) in two worlds that
        // differ only in its speed limit. The world clips the slow twin's velocity, so its
        // measured x lags its command, and through x in f(z, x) its opinion crosses zero
        // later. The agent core is the same code in both; nothing in it knows the limit.
        let (fast, b_fast) = switch_time(0.2);
        let (slow, b_slow) = switch_time(0.1);
        eprintln!("z < 0 at {fast:.2} s (0.2 m/s) and {slow:.2} s (0.1 m/s)");
        // The same b for both, tick by tick, until both have switched (after that the fast
        // twin reaches patch 2 first, where b changes sign).
        let ticks = (slow / 0.05).round() as usize;
        for (i, (f, s)) in b_fast.iter().zip(&b_slow).take(ticks).enumerate() {
            assert!((f - s).abs() < 1e-6, "tick {i}: b {f} vs {s}");
            assert!(
                (f + 0.234).abs() < 0.001,
                "tick {i}: b = {f}, expected -0.234"
            );
        }
        // The robot hardly moves until z nears 0 (x_bar(z) is flat on the committed
        // branch), so the lag acts only at the end: measured 17.60 s against 17.70 s.
        assert!(
            slow > fast + 1.5 * 0.05,
            "slow twin switched at {slow} s, fast twin at {fast} s"
        );
    }

    /// The RK4 sub-steps of z at the largest d the scenario allows for sub-step h, against
    /// every extreme of the other values (each at an end of its range: u, K_z and sigma,
    /// the bias, the robot's x in units of l for arenas up to 1 km and patches down to
    /// 1 mm, the starting z), stay finite and bounded; 10 % past that d, with u and K_z
    /// small, they overflow.
    #[test]
    fn the_largest_d_the_scenario_allows_is_survived_against_the_worst_case_of_the_others() {
        use nodswarm_agent_core::model::Coupled;
        use nodswarm_world_core::scenario::{MAX_D_STEP, MIN_SIGMA};
        // (dt_s, substeps): the shipped tick, the longest with one sub-step, a short one.
        for (dt_s, substeps) in [(0.05, 4u32), (1.0, 1), (0.001, 1), (0.05, 1000)] {
            let h_s = dt_s / f64::from(substeps);
            // The largest d accepted here: the step bound, or the coefficients' 10^4.
            let d = (MAX_D_STEP / h_s).min(1e4);
            for u in [1e-6, 1e4] {
                for kz in [1e-6, 1e4] {
                    for sigma in [MIN_SIGMA, 1e4] {
                        for b in [-2.0, 0.0, 2.0] {
                            for x in [-1e6, 0.0, 0.3, 1e6] {
                                for z0 in [0.0, 1e-3, -100.0, 1e6] {
                                    let m = Coupled {
                                        d,
                                        u,
                                        b,
                                        kz,
                                        kx: 1e4,
                                        k: 1e4,
                                        sigma,
                                        rho_over_l: 1.0,
                                    };
                                    let mut z = z0;
                                    for _ in 0..200 {
                                        z = m.integrate_z(z, x, dt_s, substeps);
                                    }
                                    // Far from overflow (10^308): what a sub-step can
                                    // add is bounded by h K_z |x| and the like.
                                    assert!(
                                        z.is_finite() && z.abs() <= 1e30,
                                        "{m:?} x {x} z0 {z0} at h {h_s}: z = {z}"
                                    );
                                }
                            }
                        }
                    }
                }
            }
            if d < 1e4 {
                // With u and the coupling small, nothing holds z near an equilibrium of
                // a smaller slope: the far field alone, -d z.
                let m = Coupled {
                    d: 1.1 * d,
                    u: 1e-6,
                    b: 0.0,
                    kz: 1e-6,
                    kx: 0.11,
                    k: 10.0,
                    sigma: 0.1,
                    rho_over_l: 0.5,
                };
                let mut z = 1.0;
                for _ in 0..10_000 {
                    z = m.integrate_z(z, 0.5, dt_s, substeps);
                }
                assert!(!z.is_finite(), "d {} at h {h_s} survived: z = {z}", m.d);
            }
        }
    }

    /// The same end to end: the default scenario at the largest d its tick allows, with
    /// the other gains at their upper ends and the narrowest switch, runs to its end.
    #[test]
    fn a_scenario_at_the_edge_of_every_model_range_runs_to_its_end() {
        use nodswarm_world_core::scenario::{MAX_D_STEP, MIN_SIGMA};
        let mut s = Scenario::default_scenario().with_duration(30.0);
        s.model.d = MAX_D_STEP * f64::from(s.model.substeps) / s.dt_s;
        for (u, kz, sigma) in [(1e4, 1e4, MIN_SIGMA), (1e-6, 1e4, 1e4), (1e4, 1e-6, 0.1)] {
            s.model.u = u;
            s.model.kz = kz;
            s.model.sigma = sigma;
            s.model.kx = 1e4;
            s.validate().expect("at the edge, still valid");
            let (agg, wall, _) = simulate(&s, 1.0, 5).expect("runs to its end");
            let summary = agg.summary(wall).expect("a summary");
            assert!(summary.finished && summary.ticks == s.ticks());
        }
        s.model.d *= 1.01;
        assert!(s.validate().is_err(), "d past the edge accepted");
    }
}
