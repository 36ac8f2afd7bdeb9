//! Fig. 1's declustering figures for one run, from the rows of its `trajectories.csv`:
//! when the cluster dispersed, which robot the crowd slowed most, and how late that robot
//! switched compared with the others. Shared by the run report and `experiment
//! declustering`; pure arithmetic on the rows, no files and no plotting.

use std::collections::BTreeMap;

use nodswarm_monitor_core::TrajectoryRow;

/// Dispersal: the first time no robot has more than `MAX_NEIGHBOURS` others within
/// `NEIGHBOUR_RADIUS_M`.
pub const NEIGHBOUR_RADIUS_M: f64 = 0.25;
pub const MAX_NEIGHBOURS: usize = 2;
/// The crowd's slowing is measured over the first `SLOWED_WINDOW_S` (Fig. 1's t = 25 s).
pub const SLOWED_WINDOW_S: f64 = 25.0;

#[derive(Debug, Clone, PartialEq)]
pub struct RunStats {
    /// When the cluster dispersed; None if it never did.
    pub dispersal_s: Option<f64>,
    /// The robot the filter held back most over the first `SLOWED_WINDOW_S`.
    pub most_slowed: usize,
    pub most_slowed_held_back_m: f64,
    /// Each robot's first opinion switch: the first time z has the sign opposite to its
    /// first reported z.
    pub first_switch_s: Vec<Option<f64>>,
    /// Robots that switched after the most slowed one (or never, while it did).
    pub switched_later: usize,
    /// Spearman's rank correlation between being held back (first `SLOWED_WINDOW_S`) and
    /// switching late (never ranks last) over all robots; positive when the robots the
    /// crowd slowed switch later. None when either ranking is constant.
    pub spearman_held_back_vs_switch: Option<f64>,
}

impl RunStats {
    /// Whether the most slowed robot is among the last `k` to switch (a robot that never
    /// switched ranks last; ties count in its favour).
    pub fn most_slowed_among_last(&self, k: usize) -> bool {
        self.switched_later < k
    }
}

/// Statistics of one run from its trajectory rows, grouped into frames by tick with
/// every robot in every frame (as the monitor records them). None if there are no rows.
pub fn run_stats(rows: &[TrajectoryRow]) -> Option<RunStats> {
    let mut frames: BTreeMap<u64, Vec<&TrajectoryRow>> = BTreeMap::new();
    for r in rows {
        frames.entry(r.tick).or_default().push(r);
    }
    let n = frames.values().next()?.len();
    let dispersal_s = frames.values().find_map(|ps| {
        let crowded = ps.iter().any(|a| {
            let near = ps
                .iter()
                .filter(|b| (a.x - b.x).hypot(a.y - b.y) < NEIGHBOUR_RADIUS_M)
                .count();
            near - 1 > MAX_NEIGHBOURS
        });
        (!crowded).then_some(ps[0].t_s)
    });
    let mut held_back = vec![0.0; n];
    let mut start: Vec<Option<f64>> = vec![None; n];
    let mut first_switch_s: Vec<Option<f64>> = vec![None; n];
    for ps in frames.values() {
        let t = ps[0].t_s;
        for (i, p) in ps.iter().enumerate().take(n) {
            if t <= SLOWED_WINDOW_S + 1e-9 {
                held_back[i] = p.held_back_m;
            }
            let Some(z) = p.opinion.map(|o| o.z) else {
                continue;
            };
            match start[i] {
                None => start[i] = Some(z),
                Some(z0) if first_switch_s[i].is_none() && z * z0 < 0.0 => {
                    first_switch_s[i] = Some(t);
                }
                Some(_) => {}
            }
        }
    }
    let most_slowed = (0..n).max_by(|a, b| held_back[*a].total_cmp(&held_back[*b]))?;
    let key = |i: usize| first_switch_s[i].unwrap_or(f64::INFINITY);
    let switched_later = (0..n).filter(|j| key(*j) > key(most_slowed)).count();
    let switch: Vec<f64> = (0..n).map(key).collect();
    Some(RunStats {
        spearman_held_back_vs_switch: spearman(&held_back, &switch),
        dispersal_s,
        most_slowed,
        most_slowed_held_back_m: held_back[most_slowed],
        first_switch_s,
        switched_later,
    })
}

/// Ranks from 1, ties given their mean rank.
fn ranks(v: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..v.len()).collect();
    order.sort_by(|a, b| v[*a].total_cmp(&v[*b]));
    let mut r = vec![0.0; v.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && v[order[j + 1]] == v[order[i]] {
            j += 1;
        }
        let mean = (i + j) as f64 / 2.0 + 1.0;
        for k in &order[i..=j] {
            r[*k] = mean;
        }
        i = j + 1;
    }
    r
}

/// Spearman's rho: Pearson's correlation of the ranks.
fn spearman(a: &[f64], b: &[f64]) -> Option<f64> {
    let (ra, rb) = (ranks(a), ranks(b));
    let n = ra.len() as f64;
    let (ma, mb) = (ra.iter().sum::<f64>() / n, rb.iter().sum::<f64>() / n);
    let cov: f64 = ra.iter().zip(&rb).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = ra.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = rb.iter().map(|y| (y - mb).powi(2)).sum();
    (va > 0.0 && vb > 0.0).then(|| cov / (va * vb).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nodswarm_monitor_core::tables::Opinion;

    /// A robot at `x` with opinion `z`, held back `held_back_m` so far.
    type At = (f64, f64, f64);

    fn at(x: f64, z: f64, held_back_m: f64) -> At {
        (x, z, held_back_m)
    }

    /// Trajectory rows of `frames` (tick, every robot), ticks of 0.05 s.
    fn rows(frames: Vec<(u64, Vec<At>)>) -> Vec<TrajectoryRow> {
        frames
            .into_iter()
            .flat_map(|(tick, robots)| {
                robots
                    .into_iter()
                    .enumerate()
                    .map(move |(agent, (x, z, held_back_m))| TrajectoryRow {
                        t_s: tick as f64 * 0.05,
                        tick,
                        agent: agent as u32,
                        x,
                        y: 0.0,
                        patch: None,
                        alive: true,
                        held_back_m,
                        opinion: Some(Opinion {
                            z,
                            b: 0.0,
                            u: 0.0,
                            q: 0.0,
                            s: 0.0,
                        }),
                    })
            })
            .collect()
    }

    #[test]
    fn a_cluster_disperses_when_no_robot_has_too_many_neighbours() {
        // Four robots 0.1 m apart (each has 2 or 3 within 0.25 m), then spread 0.3 m apart.
        let row = |x0: f64, dx: f64| {
            (0..4)
                .map(|i| at(x0 + dx * f64::from(i), 1.0, 0.0))
                .collect()
        };
        let frames = rows(vec![(0, row(0.6, 0.1)), (20, row(0.1, 0.3))]);
        let s = run_stats(&frames).expect("frames");
        assert_eq!(s.dispersal_s, Some(1.0));
    }

    #[test]
    fn the_most_slowed_robot_is_ranked_by_when_it_switched() {
        // Robot 1 is held back most within 25 s (robot 2 only later); z of robot 0 changes
        // sign at 10 s, robot 1's at 20 s, robot 2's never.
        let frame = |zs: [f64; 3], held: [f64; 3]| -> Vec<At> {
            (0..3).map(|i| at(0.7, zs[i], held[i])).collect()
        };
        let frames = rows(vec![
            (0, frame([1.0, 1.0, 1.0], [0.0, 0.0, 0.0])),
            (200, frame([-0.5, 0.2, 0.9], [0.1, 0.5, 0.2])),
            (400, frame([-0.9, -0.1, 0.9], [0.1, 0.5, 0.2])),
            (1000, frame([-0.9, -0.9, 0.9], [0.1, 0.5, 9.0])),
        ]);
        let s = run_stats(&frames).expect("frames");
        assert_eq!(s.most_slowed, 1);
        assert_eq!(s.first_switch_s, vec![Some(10.0), Some(20.0), None]);
        assert_eq!(s.switched_later, 1);
        assert!(s.most_slowed_among_last(2));
        assert!(!s.most_slowed_among_last(1));
    }

    #[test]
    fn spearman_is_one_for_the_same_order_and_handles_ties() {
        assert_eq!(
            spearman(&[1.0, 2.0, 3.0], &[10.0, 20.0, f64::INFINITY]),
            Some(1.0)
        );
        assert_eq!(spearman(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]), Some(-1.0));
        assert_eq!(ranks(&[5.0, 1.0, 5.0, 2.0]), vec![3.5, 1.0, 3.5, 2.0]);
        assert_eq!(spearman(&[1.0, 1.0], &[1.0, 2.0]), None);
    }
}
