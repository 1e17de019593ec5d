//! A uniform grid over the arena binning the bodies by cell, so that sight, proximity rays and
//! collisions look at the bodies near a point rather than at every body: a tick's cost stays
//! linear in the number of robots.
//!
//! The grid only chooses candidates; every candidate is then tested with the very arithmetic the
//! full scan used, and every query window is a little wider than the reach it serves, so the
//! results are the same bits as a scan of all bodies (the callers make the order in which they
//! see candidates irrelevant: a minimum, an any, or a sort with ties broken by id).

use crate::body::Body;

/// Bodies binned by cell (a counting sort, rebuilt in O(N) without allocating once grown).
#[derive(Clone, Debug, Default)]
pub(crate) struct Grid {
    x0: f64,
    y0: f64,
    /// 1 / cell size.
    inv: f64,
    cols: usize,
    rows: usize,
    /// `order[cell_start[c]..cell_start[c + 1]]`: the bodies in cell `c` (row-major), in id order.
    cell_start: Vec<u32>,
    order: Vec<u32>,
    /// Each body's cell at the last rebuild.
    cell_of: Vec<u32>,
    /// `pts[k]`: the position of body `order[k]` (a copy, the same bits), so that a query reads
    /// contiguous memory and touches a body only when it is near.
    pts: Vec<[f64; 2]>,
    /// `slot[i]`: where body `i` is in `order` and `pts`.
    slot: Vec<u32>,
}

/// Widening of every query window, relative and absolute (m): far above the rounding of the
/// distance tests it serves, so a body those tests accept is never outside the window.
const SLACK_REL: f64 = 1e-6;
const SLACK_ABS: f64 = 1e-6;

impl Grid {
    /// A grid over the box [-half_w, half_w] x [-half_h, half_h] with cells of at least `cell` m
    /// (wider when that would make more than about 4 cells per body), for `n` bodies.
    pub(crate) fn new(half_w: f64, half_h: f64, cell: f64, n: usize) -> Grid {
        let (w, h) = (2.0 * half_w, 2.0 * half_h);
        let max_cells = (4 * n + 64) as f64;
        let mut cell = if cell.is_finite() && cell > 0.0 {
            cell
        } else {
            w.max(h)
        };
        cell = cell.max((w * h / max_cells).sqrt());
        let cols = ((w / cell).ceil() as usize).clamp(1, 1 << 16);
        let rows = ((h / cell).ceil() as usize).clamp(1, 1 << 16);
        Grid {
            x0: -half_w,
            y0: -half_h,
            inv: 1.0 / cell,
            cols,
            rows,
            cell_start: vec![0; cols * rows + 1],
            order: Vec::with_capacity(n),
            cell_of: Vec::with_capacity(n),
            pts: Vec::with_capacity(n),
            slot: Vec::with_capacity(n),
        }
    }

    /// The column (or row) of coordinate `v` from origin `v0`: monotonic in `v`, clamped.
    #[inline]
    fn index(v: f64, v0: f64, inv: f64, len: usize) -> usize {
        let i = ((v - v0) * inv).floor();
        if i >= 0.0 {
            (i as usize).min(len - 1)
        } else {
            0
        }
    }

    /// Bins every body (dead ones too: the callers test fates) by its current position.
    pub(crate) fn rebuild(&mut self, bodies: &[Body]) {
        let cells = self.cols * self.rows;
        self.cell_start.clear();
        self.cell_start.resize(cells + 1, 0);
        self.cell_of.clear();
        for b in bodies {
            let cx = Self::index(b.x, self.x0, self.inv, self.cols);
            let cy = Self::index(b.y, self.y0, self.inv, self.rows);
            let c = cy * self.cols + cx;
            self.cell_of.push(c as u32);
            self.cell_start[c + 1] += 1;
        }
        for c in 0..cells {
            self.cell_start[c + 1] += self.cell_start[c];
        }
        self.order.clear();
        self.order.resize(bodies.len(), 0);
        // Fill each cell from its end, walking the bodies backwards: ids ascend within a cell.
        for (i, &c) in self.cell_of.iter().enumerate().rev() {
            let c = c as usize + 1;
            self.cell_start[c] -= 1;
            self.order[self.cell_start[c] as usize] = i as u32;
        }
        // cell_start[c + 1] now holds the start of cell c; shift back.
        for c in 0..cells {
            self.cell_start[c] = self.cell_start[c + 1];
        }
        self.cell_start[cells] = bodies.len() as u32;
        self.pts.clear();
        self.slot.clear();
        self.slot.resize(bodies.len(), 0);
        for (k, &i) in self.order.iter().enumerate() {
            let b = &bodies[i as usize];
            self.pts.push([b.x, b.y]);
            self.slot[i as usize] = k as u32;
        }
    }

    /// Body `i` moved to `p` (it stays binned in its old cell until the next rebuild: queries
    /// made before then widen their window by the farthest a body moves).
    #[inline]
    pub(crate) fn moved(&mut self, i: usize, p: [f64; 2]) {
        self.pts[self.slot[i] as usize] = p;
    }

    /// Calls `f` with the index and the position of every body binned within `reach` of `p` (a
    /// superset: some are farther), cell by cell.
    #[inline]
    pub(crate) fn for_each_near(
        &self,
        p: [f64; 2],
        reach: f64,
        mut f: impl FnMut(usize, [f64; 2]),
    ) {
        let reach = reach + reach.abs() * SLACK_REL + SLACK_ABS;
        let cx0 = Self::index(p[0] - reach, self.x0, self.inv, self.cols);
        let cx1 = Self::index(p[0] + reach, self.x0, self.inv, self.cols);
        let cy0 = Self::index(p[1] - reach, self.y0, self.inv, self.rows);
        let cy1 = Self::index(p[1] + reach, self.y0, self.inv, self.rows);
        for cy in cy0..=cy1 {
            let row = cy * self.cols;
            let start = self.cell_start[row + cx0] as usize;
            let end = self.cell_start[row + cx1 + 1] as usize;
            for (&j, &q) in self.order[start..end].iter().zip(&self.pts[start..end]) {
                f(j as usize, q);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Grid;
    use crate::body::{Body, Fate};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn body(id: u32, x: f64, y: f64) -> Body {
        Body {
            id,
            x,
            y,
            heading: 0.0,
            essential: vec![],
            fate: Fate::Alive,
            died_at: None,
            discovered_at: vec![],
            satisfied_mask: 0,
        }
    }

    #[test]
    fn every_body_within_reach_is_a_candidate_once_and_cells_keep_id_order() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let bodies: Vec<Body> = (0..500)
            .map(|i| {
                let x = rng.random_range(-10.0..10.0);
                let y = rng.random_range(-6.0..6.0);
                body(i, x, y)
            })
            .collect();
        for cell in [0.3, 1.0, 2.5, 50.0, f64::INFINITY] {
            let mut grid = Grid::new(10.0, 6.0, cell, bodies.len());
            grid.rebuild(&bodies);
            for c in 0..grid.cols * grid.rows {
                let ids = &grid.order[grid.cell_start[c] as usize..grid.cell_start[c + 1] as usize];
                assert!(ids.windows(2).all(|w| w[0] < w[1]));
            }
            for _ in 0..200 {
                let p = [rng.random_range(-11.0..11.0), rng.random_range(-7.0..7.0)];
                let reach = rng.random_range(0.0..3.0);
                let mut seen = vec![0u32; bodies.len()];
                grid.for_each_near(p, reach, |j, q| {
                    assert_eq!(q, bodies[j].pos());
                    seen[j] += 1;
                });
                for (j, b) in bodies.iter().enumerate() {
                    assert!(seen[j] <= 1);
                    let (dx, dy) = (b.x - p[0], b.y - p[1]);
                    if dx * dx + dy * dy <= reach * reach {
                        assert_eq!(seen[j], 1, "body {j} within {reach} of {p:?} missed");
                    }
                }
            }
        }
    }
}
