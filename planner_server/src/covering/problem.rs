//! Building the covering model: rows from visibility and requirements, the β-independent row
//! reduction, the geometry of the distance rule, feasibility checks and unit propagation.

use super::{bit, coverage, ones, popcount, set_bit, CoverRow, CoveringError, CoveringProblem};
use crate::visibility::Visibility;

impl CoveringProblem {
    /// Builds the model from visibility and per-point requirements.
    ///
    /// `positions` are the candidate view positions; `allowed` masks unreachable views (they are
    /// removed from every point's view set before the exclusion test); `fixed` views are forced on.
    pub fn new(
        vis: &Visibility,
        requirements: &[u32],
        positions: &[nalgebra::Point3<f64>],
        allowed: &[bool],
        fixed: &[usize],
        min_views: usize,
    ) -> Result<Self, CoveringError> {
        let n = vis.n_views();
        if positions.len() != n || allowed.len() != n || requirements.len() != vis.n_points() {
            return Err(CoveringError::Input(format!(
                "{} views, {} positions, {} allowed flags, {} points, {} requirements",
                n,
                positions.len(),
                allowed.len(),
                vis.n_points(),
                requirements.len()
            )));
        }
        let words = vis.words();
        let mut fixed_mask = vec![false; n];
        for &f in fixed {
            if f >= n {
                return Err(CoveringError::Input(format!(
                    "fixed view {f} does not exist ({n} views)"
                )));
            }
            fixed_mask[f] = true;
        }
        let mut allowed_bits = vec![0u64; words];
        for (v, &a) in allowed.iter().enumerate() {
            if a || fixed_mask[v] {
                set_bit(&mut allowed_bits, v);
            }
        }
        let mut rows = Vec::new();
        let mut constrained = Vec::new();
        let mut cover_rows = Vec::new();
        let mut coverage_points = Vec::new();
        for (p, &need) in requirements.iter().enumerate() {
            let views: Vec<u64> = vis
                .row(p)
                .iter()
                .zip(&allowed_bits)
                .map(|(a, b)| a & b)
                .collect();
            let count = popcount(&views) as usize;
            if need == 0 || count <= min_views || count < need as usize {
                if count > 0 {
                    coverage_points.push(p);
                    cover_rows.push(CoverRow { views, need: 1 });
                }
                continue;
            }
            constrained.push(p);
            rows.push(CoverRow { views, need });
        }
        let mut distances = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                distances[i * n + j] = (positions[i] - positions[j]).norm();
            }
        }
        let nearest = (0..n)
            .map(|i| {
                (0..n)
                    .filter(|&j| j != i)
                    .map(|j| distances[i * n + j])
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        let mut problem = Self {
            n_views: n,
            words,
            rows,
            distances,
            nearest,
            fixed: fixed_mask,
            allowed: (0..n).map(|v| bit(&allowed_bits, v)).collect(),
            constrained_points: constrained,
            coverage_points,
            cover_rows: Vec::new(),
        };
        problem.reduce_rows();
        problem.cover_rows = coverage::reduce_coverage_rows(cover_rows, &problem.rows);
        Ok(problem)
    }

    /// Merges identical rows (keeping the largest need) and drops dominated rows.
    pub(super) fn reduce_rows(&mut self) {
        self.rows = without_dominated(std::mem::take(&mut self.rows));
    }

    /// The rows left once forced views are applied: forced-on views count towards each need,
    /// forced-off views leave, met rows go, and rows the others dominate go (HiGHS runs without
    /// presolve, which would otherwise find these).
    pub(super) fn residual_rows(&self, forced: &(Vec<u64>, Vec<u64>)) -> Vec<CoverRow> {
        let rows = self
            .rows
            .iter()
            .filter_map(|r| residual_row(r, forced))
            .collect();
        without_dominated(rows)
    }

    /// Distance between two views.
    pub fn distance(&self, a: usize, b: usize) -> f64 {
        self.distances[a * self.n_views + b]
    }

    /// Whether the distance rule at `beta` forbids selecting both views.
    pub fn conflict(&self, a: usize, b: usize, beta: f64) -> bool {
        if a == b || (self.fixed[a] && self.fixed[b]) || beta <= 0.0 {
            return false;
        }
        self.distance(a, b) <= beta * self.nearest[a].max(self.nearest[b]) * (1.0 + 1e-9)
    }

    /// Index into `grid` of the largest β at which `selection` has no conflicting pair
    /// (the selection's own proof of feasibility for every smaller grid value).
    pub fn largest_beta_index(&self, selection: &[usize], grid: &[f64]) -> usize {
        let mut k = grid.len() - 1;
        while k > 0
            && selection.iter().enumerate().any(|(i, &a)| {
                selection[i + 1..]
                    .iter()
                    .any(|&b| self.conflict(a, b, grid[k]))
            })
        {
            k -= 1;
        }
        k
    }

    /// Whether `selection` meets every row and (at `beta`) the distance rule.
    pub fn is_feasible(&self, selection: &[usize], beta: f64) -> bool {
        let mut sel = vec![0u64; self.words];
        for &v in selection {
            if v >= self.n_views || !self.allowed[v] {
                return false;
            }
            set_bit(&mut sel, v);
        }
        if (0..self.n_views).any(|v| self.fixed[v] && !bit(&sel, v)) {
            return false;
        }
        let rows_ok = self.rows.iter().all(|r| {
            r.views
                .iter()
                .zip(&sel)
                .map(|(a, b)| (a & b).count_ones())
                .sum::<u32>()
                >= r.need
        });
        let pairs_ok = selection.iter().enumerate().all(|(i, &a)| {
            selection[i + 1..]
                .iter()
                .all(|&b| !self.conflict(a, b, beta))
        });
        rows_ok && pairs_ok
    }

    /// Unit propagation at `beta`: `None` if infeasible, else the forced-on and forced-off sets.
    pub(super) fn propagate(&self, beta: f64) -> Option<(Vec<u64>, Vec<u64>)> {
        let n = self.n_views;
        let mut on = vec![0u64; self.words];
        let mut off = vec![0u64; self.words];
        for v in 0..n {
            if !self.allowed[v] {
                set_bit(&mut off, v);
            }
        }
        let mut queue: Vec<usize> = (0..n).filter(|&v| self.fixed[v]).collect();
        for &v in &queue {
            set_bit(&mut on, v);
        }
        loop {
            while let Some(v) = queue.pop() {
                for u in 0..n {
                    if self.conflict(v, u, beta) {
                        if bit(&on, u) {
                            return None;
                        }
                        set_bit(&mut off, u);
                    }
                }
            }
            let mut changed = false;
            for r in &self.rows {
                let mut avail_count = 0u32;
                let mut on_count = 0u32;
                for w in 0..self.words {
                    let word = r.views[w] & !off[w];
                    avail_count += word.count_ones();
                    on_count += (word & on[w]).count_ones();
                }
                if avail_count < r.need {
                    return None;
                }
                if avail_count == r.need && on_count < r.need {
                    for w in 0..self.words {
                        let new = r.views[w] & !off[w] & !on[w];
                        on[w] |= new;
                        let mut bits = new;
                        while bits != 0 {
                            queue.push(w * 64 + bits.trailing_zeros() as usize);
                            bits &= bits - 1;
                        }
                    }
                    changed = true;
                }
            }
            if !changed && queue.is_empty() {
                return Some((on, off));
            }
        }
    }

    /// Each view's conflict neighbours at `beta`, as a bitset over views.
    pub(super) fn conflict_sets(&self, beta: f64) -> Vec<Vec<u64>> {
        (0..self.n_views)
            .map(|v| {
                let mut set = vec![0u64; self.words];
                for u in 0..self.n_views {
                    if self.conflict(v, u, beta) {
                        set_bit(&mut set, u);
                    }
                }
                set
            })
            .collect()
    }

    /// Whether some row cannot be met at `beta` under the fixings `forced` because its open
    /// views hold too few mutually conflict-free views: views that pairwise conflict (a clique
    /// of the conflict graph) hold at most one selected view, so a partition of a row's open
    /// views into fewer cliques than the views it still needs proves the β infeasible. The
    /// partition is greedy (each view joins the first clique it conflicts with entirely), in
    /// ascending and in descending view order; a row either order proves suffices. It is the
    /// LP relaxation's clique argument applied to one row at a time, without a solve.
    pub(super) fn clique_bound_infeasible(&self, beta: f64, forced: &(Vec<u64>, Vec<u64>)) -> bool {
        let conflicts = self.conflict_sets(beta);
        // The views every member of a clique conflicts with: those that may join it.
        let mut joinable: Vec<Vec<u64>> = Vec::new();
        let mut fewer_cliques = |views: &mut dyn Iterator<Item = usize>, deficit: usize| {
            joinable.clear();
            for v in views {
                if let Some(c) = joinable.iter_mut().find(|c| bit(c, v)) {
                    c.iter_mut().zip(&conflicts[v]).for_each(|(a, b)| *a &= b);
                } else if joinable.len() + 1 >= deficit {
                    return false;
                } else {
                    joinable.push(conflicts[v].clone());
                }
            }
            true
        };
        self.rows.iter().any(|r| {
            let Some(residual) = residual_row(r, forced) else {
                return false;
            };
            let deficit = residual.need as usize;
            let ascending: Vec<usize> = ones(&residual.views).collect();
            fewer_cliques(&mut ascending.iter().copied(), deficit)
                || fewer_cliques(&mut ascending.iter().rev().copied(), deficit)
        })
    }
}

/// Row `r` under the fixings `forced` (views on, views off): its views neither on nor off and
/// what it still needs beyond its views that are on; `None` when those already meet it.
fn residual_row(r: &CoverRow, (on, off): &(Vec<u64>, Vec<u64>)) -> Option<CoverRow> {
    let have: u32 = r
        .views
        .iter()
        .zip(on)
        .map(|(a, b)| (a & b).count_ones())
        .sum();
    (have < r.need).then(|| CoverRow {
        views: r
            .views
            .iter()
            .zip(on)
            .zip(off)
            .map(|((a, b), c)| a & !b & !c)
            .collect(),
        need: r.need - have,
    })
}

/// Merges identical rows (keeping the largest need) and drops rows another row dominates
/// (`S_p ⊆ S_q` and `r_p ≥ r_q` make q redundant).
pub(super) fn without_dominated(rows: Vec<CoverRow>) -> Vec<CoverRow> {
    use std::collections::HashMap;
    let mut by_set: HashMap<Vec<u64>, u32> = HashMap::new();
    for r in rows {
        let e = by_set.entry(r.views).or_insert(0);
        *e = (*e).max(r.need);
    }
    let mut rows: Vec<CoverRow> = by_set
        .into_iter()
        .map(|(views, need)| CoverRow { views, need })
        .collect();
    // Small sets first: a row can only be dominated by a row with fewer (or equal) views.
    rows.sort_by(|a, b| {
        popcount(&a.views)
            .cmp(&popcount(&b.views))
            .then(b.need.cmp(&a.need))
            .then(a.views.cmp(&b.views))
    });
    let mut kept: Vec<CoverRow> = Vec::with_capacity(rows.len());
    for r in rows {
        let dominated = kept
            .iter()
            .any(|k| k.need >= r.need && k.views.iter().zip(&r.views).all(|(a, b)| a & !b == 0));
        if !dominated {
            kept.push(r);
        }
    }
    kept
}
