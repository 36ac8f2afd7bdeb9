//! The uniform neighbour grid that the safety filter, the closest-pair measure and the
//! pickups share: points binned into square cells no smaller than a query range, so that
//! every point within that range of another lies in the 3 x 3 cells around it. Built in
//! O(N) by a counting sort into a dense array of cells over the points' bounding box; a
//! row of three neighbouring cells is then one contiguous slice of point indices, with
//! the indices of each cell in ascending order. When the bounding box would need more
//! than a few cells per point (a handful of points spread far apart), the cells are kept
//! sparse instead: indices sorted by cell, rows found by binary search (O(N log N)).
//! A pure function of the points: no state between calls, no I/O.

use nalgebra::Vector2;

/// Cells are this much larger than the range asked for, so that two points within the
/// range are never two cells apart through the rounding of `x / size`.
const PAD: f64 = 1.0 + 1e-9;

/// At most this many dense cells per point (plus a constant) before the grid goes sparse.
const CELLS_PER_POINT: f64 = 4.0;

/// A neighbour grid over a slice of points (the grid keeps their indices, not the points).
#[derive(Debug, Clone)]
pub struct Grid {
    size: f64,
    origin: Vector2<f64>,
    cells: Cells,
}

#[derive(Debug, Clone)]
enum Cells {
    /// `start[c]..start[c + 1]` are the entries of `items` in cell c = cy * nx + cx.
    Dense {
        nx: i64,
        ny: i64,
        start: Vec<u32>,
        items: Vec<u32>,
    },
    /// Entries sorted by (cy, cx, index); `keys[k]` is the cell of `items[k]`.
    Sparse {
        keys: Vec<(i64, i64)>,
        items: Vec<u32>,
    },
}

impl Grid {
    /// Bins `points` into cells of at least `range` (and at least 1 um). Non-finite points
    /// are left out: they have no neighbours.
    pub fn new(points: &[Vector2<f64>], range: f64) -> Self {
        Self::with_cell(points, range, range)
    }

    /// As `new`, but with cells of at least `cell` (>= `range`): a coarser grid for points
    /// much denser than the range (pieces of trash against a pickup radius).
    pub fn with_cell(points: &[Vector2<f64>], range: f64, cell: f64) -> Self {
        let size = range.max(cell).max(1e-6) * PAD;
        let finite = || points.iter().filter(|p| p.x.is_finite() && p.y.is_finite());
        let (lo, hi) = finite().fold(
            (
                Vector2::repeat(f64::INFINITY),
                Vector2::repeat(f64::NEG_INFINITY),
            ),
            |(lo, hi), p| (lo.inf(p), hi.sup(p)),
        );
        if lo.x > hi.x {
            // No finite point at all.
            return Self {
                size,
                origin: Vector2::zeros(),
                cells: Cells::Sparse {
                    keys: Vec::new(),
                    items: Vec::new(),
                },
            };
        }
        let span = (hi - lo) / size;
        let (fx, fy) = (span.x.floor() + 1.0, span.y.floor() + 1.0);
        let budget = CELLS_PER_POINT * points.len() as f64 + 64.0;
        let mut grid = Self {
            size,
            origin: lo,
            cells: Cells::Sparse {
                keys: Vec::new(),
                items: Vec::new(),
            },
        };
        if fx * fy <= budget {
            let (nx, ny) = (fx as i64, fy as i64);
            let index = |p: &Vector2<f64>| {
                let (cx, cy) = grid.cell(*p);
                (cy.clamp(0, ny - 1) * nx + cx.clamp(0, nx - 1)) as usize
            };
            let mut start = vec![0u32; (nx * ny) as usize + 1];
            for p in finite() {
                start[index(p) + 1] += 1;
            }
            for c in 1..start.len() {
                start[c] += start[c - 1];
            }
            let mut fill = start.clone();
            let mut items = vec![0u32; start[start.len() - 1] as usize];
            for (i, p) in points.iter().enumerate() {
                if p.x.is_finite() && p.y.is_finite() {
                    let c = index(p);
                    items[fill[c] as usize] = i as u32;
                    fill[c] += 1;
                }
            }
            grid.cells = Cells::Dense {
                nx,
                ny,
                start,
                items,
            };
        } else {
            let mut entries: Vec<((i64, i64), u32)> = points
                .iter()
                .enumerate()
                .filter(|(_, p)| p.x.is_finite() && p.y.is_finite())
                .map(|(i, p)| {
                    let (cx, cy) = grid.cell(*p);
                    ((cy, cx), i as u32)
                })
                .collect();
            entries.sort_unstable();
            let (keys, items) = entries.into_iter().unzip();
            grid.cells = Cells::Sparse { keys, items };
        }
        grid
    }

    /// The cell (cx, cy) of a point, counted from the bounding box's corner.
    fn cell(&self, p: Vector2<f64>) -> (i64, i64) {
        let q = (p - self.origin) / self.size;
        (q.x.floor() as i64, q.y.floor() as i64)
    }

    /// The indices of the points in the 3 x 3 cells around `p`, as (at most) three
    /// slices, one per row of cells; each cell's indices ascend. Every point within the
    /// grid's range of `p` is among them (and others may be).
    pub fn around(&self, p: Vector2<f64>) -> [&[u32]; 3] {
        let mut rows: [&[u32]; 3] = [&[]; 3];
        if !(p.x.is_finite() && p.y.is_finite()) {
            return rows;
        }
        let (cx, cy) = self.cell(p);
        for (row, dy) in rows.iter_mut().zip(-1..=1) {
            *row = self.row(cx - 1, cx + 1, cy + dy);
        }
        rows
    }

    /// The indices in cells x0..=x1 of row y, as one slice.
    fn row(&self, x0: i64, x1: i64, y: i64) -> &[u32] {
        match &self.cells {
            Cells::Dense {
                nx,
                ny,
                start,
                items,
            } => {
                let (x0, x1) = (x0.max(0), x1.min(nx - 1));
                if y < 0 || y >= *ny || x0 > x1 {
                    return &[];
                }
                let a = start[(y * nx + x0) as usize] as usize;
                let b = start[(y * nx + x1) as usize + 1] as usize;
                &items[a..b]
            }
            Cells::Sparse { keys, items } => {
                let a = keys.partition_point(|k| *k < (y, x0));
                let b = keys.partition_point(|k| *k <= (y, x1));
                &items[a..b]
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Every pair within the range is found, by brute force, for dense and sparse grids.
    #[test]
    fn every_pair_within_range_is_in_the_cells_around() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for (n, spread) in [(1, 1.0), (50, 1.0), (400, 5.0), (30, 1e4), (200, 0.01)] {
            let pts: Vec<_> = (0..n)
                .map(|_| {
                    Vector2::new(
                        rng.random_range(-spread..spread),
                        rng.random_range(-spread..spread),
                    )
                })
                .collect();
            for range in [0.05, 0.5, 3.0] {
                let g = Grid::new(&pts, range);
                for (i, p) in pts.iter().enumerate() {
                    let found: Vec<u32> = g.around(*p).concat();
                    assert!(found.contains(&(i as u32)));
                    for (j, q) in pts.iter().enumerate() {
                        if (p - q).norm() <= range {
                            assert!(found.contains(&(j as u32)), "n {n}, range {range}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn non_finite_points_have_no_neighbours() {
        let pts = [Vector2::new(0.0, 0.0), Vector2::new(f64::NAN, 0.0)];
        let g = Grid::new(&pts, 1.0);
        assert_eq!(g.around(pts[0]).concat(), vec![0]);
        assert!(g.around(pts[1]).concat().is_empty());
        let none = Grid::new(&pts[1..], 1.0);
        assert!(none.around(pts[0]).concat().is_empty());
    }
}
