//! The collision-avoidance safety filter: control barrier functions for single
//! integrators (Wang, Ames and Egerstedt 2017, as on the Robotarium). For each pair,
//! h_ij = |p_i - p_j|^2 - r^2 must satisfy dh_ij/dt >= -gamma alpha(h_ij), with
//! alpha(h) = h^3 (cubic, the default) or h (linear). Decentralised: each robot takes half
//! of each pairwise constraint, 2 (p_i - p_j) . v_i >= -gamma alpha(h_ij) / 2, considers only
//! neighbours within the sensing radius (found with the uniform grid of `grid.rs`, so a step
//! costs O(N) at bounded density), adds its speed limit |v_i| <= s_i and, if an arena is given, the walls
//! (h = W - |x| etc.), and solves its own two-variable QP
//!     minimise |v_i - v_cmd_i|^2  subject to those constraints
//! exactly: in two dimensions the optimum of a strictly convex objective has at most two
//! active constraints, so it is the best feasible point among the command itself, its
//! projections onto each constraint boundary, and the boundaries' pairwise intersections.
//! A constraint that no velocity within the speed limit can violate is left out first.
//! When no point satisfies every constraint (robots already closer than r), the robot takes
//! the candidate that violates the constraints least and the solve counts as infeasible.
//! A pure function of positions, velocities and limits: it keeps no state between ticks and
//! has no clock, I/O or randomness; the world calls it once per tick. The robots' QPs are
//! solved in parallel with rayon once a swarm is large enough to pay for it
//! (`PARALLEL_FROM` robots): each depends only on the inputs, so the result does not depend
//! on the number of threads, nor on whether they ran in parallel at all.

use nalgebra::Vector2;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::grid::Grid;

/// The class-K function of the barrier condition.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ClassK {
    /// alpha(h) = h^3, as the Robotarium's barrier certificates.
    #[default]
    Cubic,
    /// alpha(h) = h.
    Linear,
}

impl ClassK {
    fn alpha(self, h: f64) -> f64 {
        match self {
            ClassK::Cubic => h * h * h,
            ClassK::Linear => h,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SafetyParams {
    pub safety_radius_m: f64,
    pub barrier_gain: f64,
    pub class_k: ClassK,
    /// Only robots closer than this constrain each other.
    pub sensing_radius_m: f64,
    /// Walls at |x| = half width, |y| = half height, if any.
    pub arena: Option<(f64, f64)>,
}

/// A linear constraint a . v <= c.
#[derive(Debug, Clone, Copy)]
struct Half {
    a: Vector2<f64>,
    c: f64,
}

/// The constraint set of one robot's QP.
#[derive(Debug, Clone, Default)]
struct Constraints {
    halves: Vec<Half>,
    speed_max: f64,
}

impl Constraints {
    /// Adds a constraint, unless no velocity within the speed limit can violate it
    /// (c >= s |a|, with a margin for rounding): such a line is never active at the
    /// optimum, and leaving it out keeps the candidates few (a far wall, a neighbour near
    /// the edge of the sensing range).
    fn push(&mut self, h: Half) {
        if h.c <= self.speed_max * h.a.norm() * (1.0 + 1e-6) {
            self.halves.push(h);
        }
    }

    /// The largest violation at v (0 when feasible).
    fn violation(&self, v: Vector2<f64>) -> f64 {
        let lin = self
            .halves
            .iter()
            .map(|h| h.a.dot(&v) - h.c)
            .fold(0.0f64, f64::max);
        lin.max(v.norm() - self.speed_max)
    }
}

/// The speed-limit clip of v to |v| <= s.
fn clip(v: Vector2<f64>, s: f64) -> Vector2<f64> {
    let n = v.norm();
    if n > s && n > 0.0 {
        v * (s / n)
    } else {
        v
    }
}

/// Hands every candidate optimum to `visit`, in a fixed order: the clipped command, then
/// per line its projection and its meeting points with the speed circle, then the lines'
/// pairwise intersections.
fn candidates(cons: &Constraints, v_cmd: Vector2<f64>, mut visit: impl FnMut(Vector2<f64>)) {
    let s = cons.speed_max;
    visit(clip(v_cmd, s));
    // Projections onto each line, and onto each line's part inside the speed disc.
    for h in &cons.halves {
        let n2 = h.a.norm_squared();
        if n2 == 0.0 {
            continue;
        }
        visit(v_cmd - h.a * ((h.a.dot(&v_cmd) - h.c) / n2));
        // Where the line meets the circle |v| = s.
        let d = h.c / n2.sqrt();
        if d.abs() <= s {
            let u = h.a / n2.sqrt();
            let t = Vector2::new(-u.y, u.x);
            let w = (s * s - d * d).max(0.0).sqrt();
            visit(u * d + t * w);
            visit(u * d - t * w);
        }
    }
    // Pairwise intersections of lines.
    for (i, h1) in cons.halves.iter().enumerate() {
        for h2 in &cons.halves[i + 1..] {
            let det = h1.a.x * h2.a.y - h1.a.y * h2.a.x;
            if det.abs() < 1e-14 {
                continue;
            }
            visit(Vector2::new(
                (h1.c * h2.a.y - h2.c * h1.a.y) / det,
                (h1.a.x * h2.c - h2.a.x * h1.c) / det,
            ));
        }
    }
}

/// Solves min |v - v_cmd|^2 over the constraints; returns v and whether it was feasible.
/// The answer is the first candidate of least cost among the feasible ones; a candidate's
/// feasibility (O(constraints)) is only checked when it would beat the best so far. With
/// none feasible, it is the first clipped candidate of least violation.
fn solve(cons: &Constraints, v_cmd: Vector2<f64>) -> (Vector2<f64>, bool) {
    const TOL: f64 = 1e-9;
    let s = cons.speed_max;
    let tol = TOL * (1.0 + v_cmd.norm() + s);
    let mut best: Option<(f64, Vector2<f64>)> = None;
    candidates(cons, v_cmd, |v| {
        let cost = (v - v_cmd).norm_squared();
        let better = best.is_none_or(|(b, _)| cost.total_cmp(&b).is_lt());
        if better && cons.violation(v) <= tol {
            best = Some((cost, v));
        }
    });
    if let Some((_, v)) = best {
        return (v, true);
    }
    let mut least: Option<(f64, Vector2<f64>)> = None;
    candidates(cons, v_cmd, |v| {
        let v = clip(v, s);
        let bad = cons.violation(v);
        if least.is_none_or(|(b, _)| bad.total_cmp(&b).is_lt()) {
            least = Some((bad, v));
        }
    });
    (least.map_or_else(Vector2::zeros, |(_, v)| v), false)
}

/// The result of filtering one step.
#[derive(Debug, Clone, PartialEq)]
pub struct Filtered {
    pub velocities: Vec<Vector2<f64>>,
    /// Robots whose QP had no feasible point.
    pub infeasible: u32,
}

/// Swarms of at least this many robots have their QPs solved and their closest pair
/// searched in parallel (rayon); smaller ones on the calling thread, where handing a few
/// microseconds of work to the thread pool (waking a worker, waiting on a latch) would
/// cost more than the work. Either way the result is the same, bit for bit.
pub const PARALLEL_FROM: usize = 256;

/// Swarms of fewer robots than this have their closest pair found by checking every pair,
/// which costs less than building the grid for them and gives the same answer.
pub const BRUTE_FORCE_BELOW: usize = 32;

/// The distance of the closest pair among pairs closer than `range` (None if none is).
/// Through the neighbour grid, O(N) expected at bounded density (every pair for fewer than
/// `BRUTE_FORCE_BELOW` robots); each robot's search runs in parallel (rayon) from
/// `PARALLEL_FROM` robots on, and the minimum does not depend on the order the searches
/// end in: every distance is a finite number, and the minimum of a set of them is one of
/// them whatever the order.
pub fn closest_pair(positions: &[Vector2<f64>], range: f64) -> Option<f64> {
    if positions.len() < BRUTE_FORCE_BELOW {
        return closest_pair_of_all(positions, range);
    }
    closest_pair_through_grid(positions, range, positions.len() >= PARALLEL_FROM)
}

/// The closest pair through the neighbour grid, each robot's search in parallel if
/// `parallel`, else on the calling thread.
fn closest_pair_through_grid(
    positions: &[Vector2<f64>],
    range: f64,
    parallel: bool,
) -> Option<f64> {
    let grid = Grid::new(positions, range);
    let nearest_above = |(i, &pi): (usize, &Vector2<f64>)| {
        let mut best: Option<f64> = None;
        for &j in grid.around(pi).into_iter().flatten() {
            let j = j as usize;
            if j > i {
                let d = (pi - positions[j]).norm();
                if d <= range {
                    best = Some(best.map_or(d, |b| b.min(d)));
                }
            }
        }
        best
    };
    if !parallel {
        positions
            .iter()
            .enumerate()
            .filter_map(nearest_above)
            .reduce(f64::min)
    } else {
        positions
            .par_iter()
            .enumerate()
            .filter_map(nearest_above)
            .reduce_with(f64::min)
    }
}

/// `closest_pair_brute_force` with one square root instead of one per pair: a distance is
/// the square root of its square (`norm` is `norm_squared().sqrt()`), and the square root
/// is monotone, so the least distance is the root of the least square, and no pair lies
/// within `range` unless that one does. Pairs whose square is NaN (a non-finite position)
/// are left out, as they are there. The same value, bit for bit.
fn closest_pair_of_all(positions: &[Vector2<f64>], range: f64) -> Option<f64> {
    let mut least = f64::INFINITY;
    for (i, &pi) in positions.iter().enumerate() {
        for &pj in &positions[i + 1..] {
            let d2 = (pi - pj).norm_squared();
            if d2 < least {
                least = d2;
            }
        }
    }
    let d = least.sqrt();
    (d <= range).then_some(d)
}

/// The closest pair within `range` by checking every pair, O(N^2): the reference the
/// grid's answer is tested against.
pub fn closest_pair_brute_force(positions: &[Vector2<f64>], range: f64) -> Option<f64> {
    let mut best: Option<f64> = None;
    for (i, &pi) in positions.iter().enumerate() {
        for &pj in &positions[i + 1..] {
            let d = (pi - pj).norm();
            if d <= range {
                best = Some(best.map_or(d, |b| b.min(d)));
            }
        }
    }
    best
}

/// Filters every robot's commanded velocity. `active[i]` false: robot i does not move
/// (it still constrains the others, and takes the whole of each constraint it shares).
/// Each robot's QP depends only on the positions, commands, limits and flags handed in,
/// so the robots are solved in parallel (rayon, from `PARALLEL_FROM` robots on) and the
/// result is the same, bit for bit, on any number of threads or on the calling one.
pub fn filter(
    p: &SafetyParams,
    positions: &[Vector2<f64>],
    v_cmd: &[Vector2<f64>],
    speed_max: &[f64],
    active: &[bool],
) -> Filtered {
    let parallel = positions.len() >= PARALLEL_FROM;
    filter_on(p, positions, v_cmd, speed_max, active, parallel)
}

/// `filter`, the robots' QPs solved in parallel if `parallel`, else on the calling thread.
fn filter_on(
    p: &SafetyParams,
    positions: &[Vector2<f64>],
    v_cmd: &[Vector2<f64>],
    speed_max: &[f64],
    active: &[bool],
    parallel: bool,
) -> Filtered {
    let n = positions.len();
    assert!(v_cmd.len() == n && speed_max.len() == n && active.len() == n);
    let grid = Grid::new(positions, p.sensing_radius_m.max(p.safety_radius_m));
    let solve_one = |cons: &mut Constraints, i: usize| {
        if !active[i] {
            return (Vector2::zeros(), true);
        }
        constraints_of(p, &grid, positions, active, i, speed_max[i], cons);
        solve(cons, v_cmd[i])
    };
    let solved: Vec<(Vector2<f64>, bool)> = if !parallel {
        let mut cons = Constraints::default();
        (0..n).map(|i| solve_one(&mut cons, i)).collect()
    } else {
        (0..n)
            .into_par_iter()
            .map_init(Constraints::default, solve_one)
            .collect()
    };
    let infeasible = solved.iter().filter(|(_, ok)| !ok).count() as u32;
    Filtered {
        velocities: solved.into_iter().map(|(v, _)| v).collect(),
        infeasible,
    }
}

/// Fills `cons` with robot i's constraints: its share of each pair barrier with the
/// neighbours within sensing range (in the grid's order), the walls and its speed limit.
fn constraints_of(
    p: &SafetyParams,
    grid: &Grid,
    positions: &[Vector2<f64>],
    active: &[bool],
    i: usize,
    speed_max: f64,
    cons: &mut Constraints,
) {
    let r2 = p.safety_radius_m * p.safety_radius_m;
    let pi = positions[i];
    cons.halves.clear();
    cons.speed_max = speed_max;
    for &j in grid.around(pi).into_iter().flatten() {
        let j = j as usize;
        if j == i {
            continue;
        }
        let d = pi - positions[j];
        if d.norm() > p.sensing_radius_m {
            continue;
        }
        let h = d.norm_squared() - r2;
        // A robot that does not move cannot take its half.
        let share = if active[j] { 0.5 } else { 1.0 };
        // 2 d . v_i >= -share gamma alpha(h)  <=>  -2 d . v_i <= share gamma alpha(h)
        cons.push(Half {
            a: -2.0 * d,
            c: share * p.barrier_gain * p.class_k.alpha(h),
        });
    }
    if let Some((w, hh)) = p.arena {
        let margin = p.safety_radius_m / 2.0;
        for (a, h) in [
            (Vector2::new(1.0, 0.0), w - margin - pi.x),
            (Vector2::new(-1.0, 0.0), pi.x + w - margin),
            (Vector2::new(0.0, 1.0), hh - margin - pi.y),
            (Vector2::new(0.0, -1.0), pi.y + hh - margin),
        ] {
            // h = distance to the wall, dh/dt = -a . v >= -gamma alpha(h).
            cons.push(Half {
                a,
                c: p.barrier_gain * p.class_k.alpha(h),
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn params() -> SafetyParams {
        SafetyParams {
            safety_radius_m: 0.15,
            barrier_gain: 100.0,
            class_k: ClassK::Cubic,
            sensing_radius_m: 0.5,
            arena: None,
        }
    }

    /// A crowded random scene: n robots in a square at about `spacing` apart, commands
    /// pointing at the centre (the worst case for collisions).
    fn scene(
        rng: &mut ChaCha8Rng,
        n: usize,
        spacing: f64,
    ) -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>) {
        let side = (n as f64).sqrt().ceil() as usize;
        let mut p = Vec::new();
        for k in 0..n {
            let (i, j) = (k % side, k / side);
            p.push(Vector2::new(
                i as f64 * spacing + rng.random_range(-0.2..0.2) * (spacing - 0.15),
                j as f64 * spacing + rng.random_range(-0.2..0.2) * (spacing - 0.15),
            ));
        }
        let centre = p.iter().sum::<Vector2<f64>>() / n as f64;
        let v = p
            .iter()
            .map(|q| {
                let d = centre - q;
                let n = d.norm().max(1e-9);
                d / n * 0.2
                    + Vector2::new(rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05))
            })
            .collect();
        (p, v)
    }

    fn min_distance(p: &[Vector2<f64>]) -> f64 {
        let mut m = f64::INFINITY;
        for i in 0..p.len() {
            for j in i + 1..p.len() {
                m = m.min((p[i] - p[j]).norm());
            }
        }
        m
    }

    #[test]
    fn the_filter_keeps_every_pair_apart_in_crowded_random_scenes() {
        // Tolerance: 0.5 mm below the safety radius, for the continuous-time condition
        // applied over 20 ms steps.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let p = params();
        let dt = 0.02;
        for trial in 0..20 {
            let (mut pos, cmd) = scene(&mut rng, 30, 0.2);
            let n = pos.len();
            let before = min_distance(&pos);
            assert!(
                before >= p.safety_radius_m,
                "scene {trial} starts too close"
            );
            let speed = vec![0.2; n];
            let active = vec![true; n];
            for _ in 0..300 {
                let f = filter(&p, &pos, &cmd, &speed, &active);
                assert_eq!(f.infeasible, 0, "scene {trial}: infeasible solve");
                for (q, v) in pos.iter_mut().zip(&f.velocities) {
                    assert!(v.norm() <= 0.2 + 1e-9);
                    *q += v * dt;
                }
                let m = min_distance(&pos);
                assert!(
                    m >= p.safety_radius_m - 5e-4,
                    "scene {trial}: pair at {m} m"
                );
            }
        }
    }

    /// Random scenes of every kind the world makes: a few robots or many, spread out or
    /// piled up, some of them exactly on top of each other.
    fn random_scene(rng: &mut ChaCha8Rng, n: usize, side_m: f64) -> Vec<Vector2<f64>> {
        let mut p: Vec<_> = (0..n)
            .map(|_| {
                Vector2::new(
                    rng.random_range(-side_m..side_m),
                    rng.random_range(-side_m..side_m),
                )
            })
            .collect();
        if n > 3 {
            p[n - 1] = p[0];
        }
        p
    }

    #[test]
    fn the_closest_pair_through_the_grid_equals_the_brute_force_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for trial in 0..200 {
            let n = rng.random_range(0..400);
            let side = [0.3, 2.0, 10.0, 1e3][trial % 4];
            let range = [0.05, 0.15, 0.5, 2.0][(trial / 4) % 4];
            let pos = random_scene(&mut rng, n, side);
            assert_eq!(
                closest_pair(&pos, range),
                closest_pair_brute_force(&pos, range),
                "trial {trial}: {n} robots in {side} m, range {range}"
            );
        }
    }

    #[test]
    fn the_filter_gives_the_same_bits_on_one_and_on_two_threads() {
        let pool = |k| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(k)
                .build()
                .expect("a thread pool")
        };
        let (one, two) = (pool(1), pool(2));
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let p = SafetyParams {
            arena: Some((6.0, 6.0)),
            ..params()
        };
        let bits = |f: &Filtered| {
            let v: Vec<_> = f
                .velocities
                .iter()
                .map(|v| (v.x.to_bits(), v.y.to_bits()))
                .collect();
            (v, f.infeasible)
        };
        for n in [1, 30, 2000] {
            let (pos, cmd) = scene(&mut rng, n, 0.2);
            let speed: Vec<f64> = (0..n).map(|i| 0.1 + 0.01 * (i % 10) as f64).collect();
            let active: Vec<bool> = (0..n).map(|i| i % 7 != 3).collect();
            let a = one.install(|| filter(&p, &pos, &cmd, &speed, &active));
            let b = two.install(|| filter(&p, &pos, &cmd, &speed, &active));
            assert_eq!(bits(&a), bits(&b), "{n} robots");
            let c = one.install(|| closest_pair(&pos, 0.5));
            let d = two.install(|| closest_pair(&pos, 0.5));
            assert_eq!(c.map(f64::to_bits), d.map(f64::to_bits));
        }
    }

    #[test]
    fn small_swarms_on_the_calling_thread_get_the_same_bits_as_in_parallel() {
        // What the thresholds rely on: where the work runs changes no bit of the result.
        let mut rng = ChaCha8Rng::seed_from_u64(29);
        let p = SafetyParams {
            arena: Some((6.0, 6.0)),
            ..params()
        };
        for n in [2, 31, 40, 300] {
            let (pos, cmd) = scene(&mut rng, n, 0.2);
            let speed: Vec<f64> = (0..n).map(|i| 0.1 + 0.01 * (i % 10) as f64).collect();
            let active: Vec<bool> = (0..n).map(|i| i % 5 != 2).collect();
            let here = filter_on(&p, &pos, &cmd, &speed, &active, false);
            let parallel = filter_on(&p, &pos, &cmd, &speed, &active, true);
            assert_eq!(here.infeasible, parallel.infeasible, "{n} robots");
            for (a, b) in here.velocities.iter().zip(&parallel.velocities) {
                assert_eq!(
                    (a.x.to_bits(), a.y.to_bits()),
                    (b.x.to_bits(), b.y.to_bits())
                );
            }
            let bits = |d: Option<f64>| d.map(f64::to_bits);
            for range in [0.15, 0.5] {
                let through_grid = closest_pair_through_grid(&pos, range, false);
                assert_eq!(
                    bits(through_grid),
                    bits(closest_pair_through_grid(&pos, range, true))
                );
                assert_eq!(bits(through_grid), bits(closest_pair(&pos, range)));
            }
        }
    }

    #[test]
    fn the_closest_pair_of_a_few_robots_is_the_brute_force_one_to_the_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        for trial in 0..2000 {
            let n = rng.random_range(0..BRUTE_FORCE_BELOW);
            let side = [0.3, 2.0, 10.0][trial % 3];
            let mut pos = random_scene(&mut rng, n, side);
            if trial % 2 == 0 {
                // Without random_scene's pair at distance 0.
                pos.iter_mut()
                    .for_each(|p| p.x = rng.random_range(-side..side));
            }
            // Ranges below, at and just around the closest distance itself (one unit in
            // the last place), where the range test decides.
            let exact = closest_pair_brute_force(&pos, f64::INFINITY).unwrap_or(1.0);
            let ulp = |d: f64, up: bool| {
                f64::from_bits(if up {
                    d.to_bits() + 1
                } else {
                    d.to_bits().saturating_sub(1)
                })
            };
            for range in [0.15, 0.5, exact, ulp(exact, false), ulp(exact, true)] {
                assert_eq!(
                    closest_pair(&pos, range).map(f64::to_bits),
                    closest_pair_brute_force(&pos, range).map(f64::to_bits),
                    "trial {trial}: {n} robots in {side} m, range {range}"
                );
            }
        }
        // A non-finite position has no neighbour, as in the brute force.
        let with_nan = [
            Vector2::new(0.0, 0.0),
            Vector2::new(f64::NAN, 0.0),
            Vector2::new(3.0, 4.0),
        ];
        // |(3, 4)| = sqrt(9 + 16) = 5, exactly.
        assert_eq!(closest_pair(&with_nan, 10.0), Some(5.0));
        assert_eq!(closest_pair(&with_nan, 4.9), None);
        assert_eq!(closest_pair(&with_nan[..2], 10.0), None);
    }

    #[test]
    fn a_free_robot_keeps_its_command_and_a_blocked_one_slides() {
        let p = params();
        // Far apart: unchanged (within the speed limit).
        let f = filter(
            &p,
            &[Vector2::new(0.0, 0.0), Vector2::new(2.0, 0.0)],
            &[Vector2::new(0.1, 0.05), Vector2::new(-0.1, 0.0)],
            &[0.2, 0.2],
            &[true, true],
        );
        assert_eq!(f.velocities[0], Vector2::new(0.1, 0.05));
        // Head-on at 0.16 m: the approach speed is cut, the tangential part survives.
        let f = filter(
            &p,
            &[Vector2::new(0.0, 0.0), Vector2::new(0.16, 0.0)],
            &[Vector2::new(0.2, 0.1), Vector2::new(0.0, 0.0)],
            &[0.3, 0.3],
            &[true, false],
        );
        let v = f.velocities[0];
        assert!(v.x < 0.01, "still closing at {v:?}");
        assert!((v.y - 0.1).abs() < 1e-9, "tangential motion lost: {v:?}");
    }

    /// The centralised QP over all robots with the full pairwise constraints, solved by
    /// Clarabel: min sum |v_i - v_cmd_i|^2 s.t. 2 d_ij . (v_i - v_j) >= -gamma alpha(h_ij)
    /// for pairs within the sensing radius, |v_i| <= s_i (second-order cones).
    fn centralised(
        p: &SafetyParams,
        pos: &[Vector2<f64>],
        cmd: &[Vector2<f64>],
        speed: &[f64],
    ) -> Vec<Vector2<f64>> {
        use clarabel::algebra::CscMatrix;
        use clarabel::solver::{
            DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
        };
        let n = pos.len();
        let nv = 2 * n;
        let pm = CscMatrix::new_from_triplets(
            nv,
            nv,
            (0..nv).collect(),
            (0..nv).collect(),
            vec![2.0; nv],
        );
        let q: Vec<f64> = cmd.iter().flat_map(|v| [-2.0 * v.x, -2.0 * v.y]).collect();
        let (mut ri, mut ci, mut vals, mut b) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut row = 0;
        let r2 = p.safety_radius_m.powi(2);
        for i in 0..n {
            for j in i + 1..n {
                let d = pos[i] - pos[j];
                if d.norm() > p.sensing_radius_m {
                    continue;
                }
                let h = d.norm_squared() - r2;
                // -2 d . v_i + 2 d . v_j <= gamma alpha(h)
                for (col, coef) in [
                    (2 * i, -2.0 * d.x),
                    (2 * i + 1, -2.0 * d.y),
                    (2 * j, 2.0 * d.x),
                    (2 * j + 1, 2.0 * d.y),
                ] {
                    ri.push(row);
                    ci.push(col);
                    vals.push(coef);
                }
                b.push(p.barrier_gain * p.class_k.alpha(h));
                row += 1;
            }
        }
        let n_lin = row;
        let mut cones = vec![SupportedConeT::NonnegativeConeT(n_lin)];
        for (i, &s) in speed.iter().enumerate() {
            // s = (s_i, v_x, v_y) in the second-order cone: rows 0, -I.
            b.push(s);
            row += 1;
            for k in 0..2 {
                ri.push(row);
                ci.push(2 * i + k);
                vals.push(-1.0);
                b.push(0.0);
                row += 1;
            }
            cones.push(SupportedConeT::SecondOrderConeT(3));
        }
        let a = CscMatrix::new_from_triplets(row, nv, ri, ci, vals);
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .tol_gap_abs(1e-10)
            .tol_gap_rel(1e-10)
            .tol_feas(1e-10)
            .build()
            .expect("settings");
        let mut solver =
            DefaultSolver::new(&pm, &q, &a, &b, &cones, settings).expect("valid problem");
        solver.solve();
        assert_eq!(solver.solution.status, SolverStatus::Solved);
        let x = &solver.solution.x;
        (0..n)
            .map(|i| Vector2::new(x[2 * i], x[2 * i + 1]))
            .collect()
    }

    /// The worst violation of the full pairwise barrier conditions and speed limits.
    fn worst_violation(
        p: &SafetyParams,
        pos: &[Vector2<f64>],
        v: &[Vector2<f64>],
        speed: &[f64],
    ) -> f64 {
        let mut worst = 0.0f64;
        let r2 = p.safety_radius_m.powi(2);
        for i in 0..pos.len() {
            worst = worst.max(v[i].norm() - speed[i]);
            for j in i + 1..pos.len() {
                let d = pos[i] - pos[j];
                if d.norm() > p.sensing_radius_m {
                    continue;
                }
                let h = d.norm_squared() - r2;
                worst =
                    worst.max(-2.0 * d.dot(&(v[i] - v[j])) - p.barrier_gain * p.class_k.alpha(h));
            }
        }
        worst
    }

    #[test]
    fn the_decentralised_filter_is_safe_and_close_to_the_centralised_optimum() {
        // Stated gap: in these crowded scenes (30 robots, ~0.2 m apart, all heading for
        // the centre at 0.2 m/s) the decentralised velocities stay within 0.06 m/s of the
        // centralised optimum, per robot, and within 0.02 m/s on average. Measured: worst
        // 0.040 m/s, mean 0.014 m/s (the decentralised halves are more conservative).
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let p = params();
        let mut worst_gap = 0.0f64;
        let mut mean_gap = 0.0;
        let mut count = 0.0;
        for _ in 0..20 {
            let (pos, cmd) = scene(&mut rng, 30, 0.2);
            let speed = vec![0.2; pos.len()];
            let dec = filter(&p, &pos, &cmd, &speed, &vec![true; pos.len()]);
            let cen = centralised(&p, &pos, &cmd, &speed);
            assert!(worst_violation(&p, &pos, &dec.velocities, &speed) <= 1e-9);
            assert!(worst_violation(&p, &pos, &cen, &speed) <= 1e-6);
            for (a, b) in dec.velocities.iter().zip(&cen) {
                let g = (a - b).norm();
                worst_gap = worst_gap.max(g);
                mean_gap += g;
                count += 1.0;
            }
            // The centralised optimum is the best: the filter's cost cannot be lower.
            let cost = |v: &[Vector2<f64>]| {
                v.iter()
                    .zip(&cmd)
                    .map(|(a, b)| (a - b).norm_squared())
                    .sum::<f64>()
            };
            assert!(cost(&dec.velocities) >= cost(&cen) - 1e-6);
        }
        mean_gap /= count;
        eprintln!("decentralised vs centralised: worst {worst_gap:.4} m/s, mean {mean_gap:.4} m/s");
        assert!(
            worst_gap < 0.06 && mean_gap < 0.015,
            "gap worst {worst_gap}, mean {mean_gap}"
        );
    }
}
