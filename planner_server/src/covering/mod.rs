//! Stage 10: the covering ILP with multi-view and distance constraints, and the β search.
//!
//! ```text
//! min Σ x_v   s.t.  x_v ∈ {0,1};  Σ_v I(p,v) x_v ≥ ⌈α C(p)⌉ ∀ constrained p;
//!                   x_v + x_v' ≤ 1  whenever d(v,v') ≤ β · max(d_min(v), d_min(v'))
//! ```
//! (the public code's "either view's bound" rule). A point is constrained when more than
//! `min_views` allowed candidates see it and at least as many as its requirement; the others are
//! excluded, so the model is feasible at β = 0. Fixed views (already captured) are forced to 1
//! and the distance rule is not applied between two fixed views.
//! β is the largest value of {0, 1.0, 1.1, …, 10.0} that stays feasible. Feasibility is monotone
//! in β (the conflict sets only grow), so any search that brackets the boundary finds the value
//! the paper's binary search finds. This one needs few solver calls:
//! 1. β-independent reduction: identical rows merged, dominated rows dropped (`S_p ⊆ S_q` and
//!    `r_p ≥ r_q` make q redundant).
//! 2. Per β, unit propagation (a row whose available views equal its need forces them on, which
//!    forces their conflict neighbours off) proves many β infeasible without a solver.
//! 3. Walking up one grid step at a time from the best known β, a short local search
//!    ([`local_search`]) repairs the selection found below into one feasible at the probed β
//!    (a few dozen moves when it exists). Failing that,
//!    the LP relaxation (with the clique inequalities of step 4) proves the β infeasible when it
//!    is itself infeasible; otherwise its fractional values steer a randomised greedy
//!    construction. A selection's own smallest spacing ratio `min d(v,v') / max(d_min)` proves
//!    every grid β below it feasible at once.
//! 4. HiGHS answers the remaining probes as pure feasibility problems, with the distance rule as
//!    clique inequalities of the conflict graph (a much tighter relaxation than pairwise rows)
//!    and the rows left after applying the propagated fixings.
//! 5. At β*, the local search shrinks the incumbent down to the LP bound ⌈LP⌉ (reaching it
//!    proves optimality without a MIP), then one more local search with another seed tries.
//!    Every search is bounded by a number of moves, never by time, so the selection does not
//!    depend on the machine's speed or load. Otherwise the final model minimises Σx under the
//!    cut `Σx ≤ k − 1` (HiGHS without primal heuristics: a proof): infeasibility proves the
//!    incumbent optimal. HiGHS runs on one thread with a fixed seed (deterministic); its time
//!    limit is only a safety net, and a hit is reported as a gap.
//! 6. The points without a row that some allowed candidate sees get coverage-only rows
//!    ([`coverage`]), met by extra views the distance rule does not apply to, so they cannot
//!    change β. Under the joint rule, an incumbent that leaves such rows unmet skips the proof
//!    of step 5: the joint minimisation proves the total minimal by itself; one that meets them
//!    all stays a candidate start for it when step 5 finds fewer covering views.

use std::time::Instant;

use highs::{HighsModelStatus, RowProblem, Sense};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::visibility::Visibility;

mod coverage;
mod local_search;

pub use coverage::CoverageRule;
use local_search::LocalSearch;

/// Local searches (other seeds) run before the final HiGHS call when the first one stopped
/// above the LP bound (a second one cost more where the first was optimal than it saved).
const EXTRA_SEARCHES: u64 = 1;

/// Moves per size of the local search before the final model: the last size tried usually
/// has no solution, so this is mostly spent in vain where the incumbent is already optimal.
const FIRST_SEARCH_MOVES: usize = 5_000;

/// Moves per size of each extra search (spent in vain where the incumbent is optimal already;
/// with a quarter of them the soccer ball at α = 6 leaves its better selection to HiGHS).
const EXTRA_SEARCH_MOVES: usize = 20_000;

/// The β values searched: 0, then 1.0 to 10.0 in steps of 0.1.
pub fn beta_grid() -> Vec<f64> {
    std::iter::once(0.0)
        .chain((10..=100).map(|k| f64::from(k) / 10.0))
        .collect()
}

/// A multi-view covering constraint on the reduced model.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CoverRow {
    /// Views that see the point (bitset over candidates).
    pub views: Vec<u64>,
    /// Required number of selected views.
    pub need: u32,
}

/// A covering instance: rows, view geometry and fixed / allowed views.
#[derive(Clone, Debug)]
pub struct CoveringProblem {
    /// Number of candidate views.
    pub n_views: usize,
    /// Words per bitset.
    pub words: usize,
    /// Reduced covering rows.
    pub rows: Vec<CoverRow>,
    /// Pairwise view distances, row-major `n × n`.
    pub distances: Vec<f64>,
    /// `d_min(v)`.
    pub nearest: Vec<f64>,
    /// Views forced on.
    pub fixed: Vec<bool>,
    /// Views that may be selected (reachable).
    pub allowed: Vec<bool>,
    /// Surface points that carry a constraint (before row reduction).
    pub constrained_points: Vec<usize>,
    /// Surface points that some allowed candidate sees but that carry no constraint: each
    /// gets a coverage-only row (see [`coverage`]).
    pub coverage_points: Vec<usize>,
    /// Their rows (need 1), reduced: rows a covering row implies and supersets dropped.
    pub cover_rows: Vec<CoverRow>,
}

/// Parameters of the covering stage.
#[derive(Clone, Copy, Debug)]
pub struct CoveringParams {
    /// Points seen by at most this many allowed candidates are not constrained (public code: 20).
    pub min_views: usize,
    /// Wall-clock limit of each HiGHS call, seconds.
    pub time_limit: f64,
    /// Whether distance constraints are used (β search); `false` fixes β = 0.
    pub distance_constraints: bool,
    /// Greedy restarts per heuristic probe.
    pub heuristic_restarts: usize,
    /// Seed of the randomised heuristics (the result is optimal whatever the seed; the
    /// selection among equally small ones and the time taken depend on it).
    pub seed: u64,
    /// How the points without a covering row are seen (`Off` by default here: the paper's
    /// model; the planner's default is in `PlanConfig`).
    pub coverage: CoverageRule,
    /// The whole plan's deadline: no HiGHS call gets more than what is left of it (a call cut
    /// short is reported as a gap, like [`Self::time_limit`]).
    pub deadline: Option<Instant>,
}

impl CoveringParams {
    /// The time limit for the next HiGHS call: [`Self::time_limit`], or less when the deadline
    /// is nearer.
    pub fn limit_s(&self) -> f64 {
        match self.deadline {
            Some(deadline) => {
                let left = deadline
                    .saturating_duration_since(Instant::now())
                    .as_secs_f64();
                self.time_limit.min(left).max(0.001)
            }
            None => self.time_limit,
        }
    }
}

impl Default for CoveringParams {
    fn default() -> Self {
        Self {
            min_views: 20,
            time_limit: 60.0,
            distance_constraints: true,
            heuristic_restarts: 3,
            seed: 0,
            coverage: CoverageRule::Off,
            deadline: None,
        }
    }
}

/// How a β probe was decided.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ProbeMethod {
    /// Unit propagation proved it infeasible.
    Propagation,
    /// The greedy heuristic found a selection.
    Heuristic,
    /// The local search found a selection (from one at a smaller β).
    LocalSearch,
    /// The LP relaxation (with clique inequalities) is infeasible.
    Relaxation,
    /// HiGHS decided it.
    Highs,
    /// HiGHS hit its time limit; treated as infeasible (β not certified).
    TimeLimit,
}

impl ProbeMethod {
    /// The name written to `plan.json` (the same as its serde name).
    pub fn name(self) -> &'static str {
        match self {
            Self::Propagation => "propagation",
            Self::Heuristic => "heuristic",
            Self::LocalSearch => "local_search",
            Self::Relaxation => "relaxation",
            Self::Highs => "highs",
            Self::TimeLimit => "time_limit",
        }
    }
}

/// One decided β value.
#[derive(Clone, Debug, Serialize)]
pub struct BetaProbe {
    /// The β value.
    pub beta: f64,
    /// Whether it was found feasible.
    pub feasible: bool,
    /// How it was decided.
    pub method: ProbeMethod,
    /// Time spent, milliseconds.
    pub ms: f64,
}

/// Result of the covering stage.
#[derive(Clone, Debug, Serialize)]
pub struct CoveringSolution {
    /// Selected views, ascending.
    pub selected: Vec<usize>,
    /// The β used.
    pub beta: f64,
    /// Whether β is certified (every probe decided exactly).
    pub beta_certified: bool,
    /// Whether the selection is proven minimal at β.
    pub optimal: bool,
    /// Relative gap `(k − bound) / k` (0 when optimal).
    pub gap: f64,
    /// Number of constrained surface points.
    pub constrained_points: usize,
    /// Number of points with a coverage-only row.
    pub coverage_points: usize,
    /// Selected views that are there only for coverage rows (free of the distance rule).
    pub coverage_views: Vec<usize>,
    /// The coverage rule used.
    pub coverage: CoverageRule,
    /// Rows left after merging identical and dominated rows.
    pub reduced_rows: usize,
    /// The β probes in the order they were decided.
    pub probes: Vec<BetaProbe>,
    /// Milliseconds from the stage start until the final selection was known.
    pub time_to_incumbent_ms: f64,
    /// Milliseconds from the stage start until optimality was proven (or the limit hit).
    pub time_to_proof_ms: f64,
    /// Number of HiGHS solves.
    pub solver_calls: usize,
}

/// Why covering failed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CoveringError {
    /// The model is infeasible even at β = 0 (only possible with fixed views conflicting with
    /// requirements, or no allowed views).
    #[error("the covering model is infeasible even without distance constraints")]
    Infeasible,
    /// HiGHS failed.
    #[error("HiGHS failed: {0}")]
    Solver(String),
    /// Inputs disagree.
    #[error("invalid covering input: {0}")]
    Input(String),
}

fn bit(set: &[u64], i: usize) -> bool {
    set[i / 64] & (1 << (i % 64)) != 0
}

fn set_bit(set: &mut [u64], i: usize) {
    set[i / 64] |= 1 << (i % 64);
}

fn popcount(set: &[u64]) -> u32 {
    set.iter().map(|w| w.count_ones()).sum()
}

fn ones(set: &[u64]) -> impl Iterator<Item = usize> + '_ {
    set.iter().enumerate().flat_map(|(w, &word)| {
        let mut bits = word;
        std::iter::from_fn(move || {
            if bits == 0 {
                return None;
            }
            let b = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            Some(w * 64 + b)
        })
    })
}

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
    fn reduce_rows(&mut self) {
        self.rows = without_dominated(std::mem::take(&mut self.rows));
    }

    /// The rows left once forced views are applied: forced-on views count towards each need,
    /// forced-off views leave, met rows go, and rows the others dominate go (HiGHS runs without
    /// presolve, which would otherwise find these).
    fn residual_rows(&self, forced: &(Vec<u64>, Vec<u64>)) -> Vec<CoverRow> {
        let (on, off) = forced;
        let rows = self
            .rows
            .iter()
            .filter_map(|r| {
                let have: u32 = r
                    .views
                    .iter()
                    .zip(on)
                    .map(|(a, b)| (a & b).count_ones())
                    .sum();
                let views: Vec<u64> = r
                    .views
                    .iter()
                    .zip(on)
                    .zip(off)
                    .map(|((a, b), c)| a & !b & !c)
                    .collect();
                (have < r.need).then(|| CoverRow {
                    views,
                    need: r.need - have,
                })
            })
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
    fn propagate(&self, beta: f64) -> Option<(Vec<u64>, Vec<u64>)> {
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

    /// Randomised greedy construction at `beta`, then redundant views pruned.
    fn greedy(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        rng: &mut ChaCha8Rng,
        guide: &[f64],
        noise: f64,
    ) -> Option<Vec<usize>> {
        let n = self.n_views;
        let (on, off) = forced;
        let mut chosen = on.clone();
        let mut blocked = off.clone();
        for v in ones(on).collect::<Vec<_>>() {
            for u in 0..n {
                if self.conflict(v, u, beta) {
                    set_bit(&mut blocked, u);
                }
            }
        }
        let mut score = vec![0.0f64; n];
        loop {
            score.iter_mut().for_each(|s| *s = 0.0);
            let mut open = false;
            let mut forced_pick = None;
            for r in &self.rows {
                let mut have = 0u32;
                let mut avail = 0u32;
                for w in 0..self.words {
                    have += (r.views[w] & chosen[w]).count_ones();
                    avail += (r.views[w] & !chosen[w] & !blocked[w]).count_ones();
                }
                if have >= r.need {
                    continue;
                }
                open = true;
                let deficit = r.need - have;
                if avail < deficit {
                    return None;
                }
                let slack = avail - deficit;
                let weight = f64::from(deficit) / f64::from(slack + 1);
                for w in 0..self.words {
                    let mut bits = r.views[w] & !chosen[w] & !blocked[w];
                    while bits != 0 {
                        let v = w * 64 + bits.trailing_zeros() as usize;
                        if slack == 0 && forced_pick.is_none() {
                            forced_pick = Some(v);
                        }
                        score[v] += weight;
                        bits &= bits - 1;
                    }
                }
            }
            if !open {
                break;
            }
            let pick = match forced_pick {
                Some(v) => v,
                None => {
                    // Penalise views whose pick would block useful neighbours.
                    let mut best = None;
                    let mut best_value = f64::NEG_INFINITY;
                    for v in 0..n {
                        if score[v] <= 0.0 {
                            continue;
                        }
                        let penalty: f64 = (0..n)
                            .filter(|&u| u != v && score[u] > 0.0 && self.conflict(v, u, beta))
                            .map(|u| score[u])
                            .sum();
                        // The LP relaxation's value of the view steers the choice.
                        let weight = guide.get(v).map_or(1.0, |x| x + 0.05);
                        let value = (score[v] - 0.25 * penalty)
                            * weight
                            * (1.0 + noise * rng.random::<f64>());
                        if value > best_value {
                            best_value = value;
                            best = Some(v);
                        }
                    }
                    best?
                }
            };
            set_bit(&mut chosen, pick);
            for u in 0..n {
                if self.conflict(pick, u, beta) {
                    set_bit(&mut blocked, u);
                }
            }
        }
        let mut selection: Vec<usize> = ones(&chosen).collect();
        self.prune(&mut selection);
        Some(selection)
    }

    /// Removes selected (non-fixed) views that no row needs, least useful first.
    fn prune(&self, selection: &mut Vec<usize>) {
        loop {
            let mut sel = vec![0u64; self.words];
            for &v in selection.iter() {
                set_bit(&mut sel, v);
            }
            let mut removable = Vec::new();
            for &v in selection.iter() {
                if self.fixed[v] {
                    continue;
                }
                let ok = self.rows.iter().all(|r| {
                    if !bit(&r.views, v) {
                        return true;
                    }
                    let have: u32 = r
                        .views
                        .iter()
                        .zip(&sel)
                        .map(|(a, b)| (a & b).count_ones())
                        .sum();
                    have > r.need
                });
                if ok {
                    let slack: u32 = self
                        .rows
                        .iter()
                        .filter(|r| bit(&r.views, v))
                        .map(|r| {
                            r.views
                                .iter()
                                .zip(&sel)
                                .map(|(a, b)| (a & b).count_ones())
                                .sum::<u32>()
                                - r.need
                        })
                        .sum();
                    removable.push((slack, v));
                }
            }
            let Some(&(_, v)) = removable.iter().max() else {
                return;
            };
            selection.retain(|&x| x != v);
        }
    }

    /// The heuristics at `beta`: the local search from `start` (a selection feasible at a
    /// smaller β); else an infeasible LP relaxation proves the β infeasible; else the LP-guided
    /// randomised greedy.
    fn heuristic(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        start: Option<&[usize]>,
        restarts: usize,
        seed: u64,
    ) -> Result<Guess, CoveringError> {
        // A short repair first: when it succeeds, the LP is not needed.
        if let Some(s) = start.and_then(|start| self.local_search(beta, forced, start, seed)) {
            return Ok(Guess::Found(s, ProbeMethod::LocalSearch));
        }
        let Some(guide) = self.solve_lp(beta, forced)? else {
            return Ok(Guess::Infeasible);
        };
        let best = self.guided_greedy(beta, forced, &guide, restarts, seed);
        Ok(best.map_or(Guess::Unknown, |s| Guess::Found(s, ProbeMethod::Heuristic)))
    }

    /// The smallest of `restarts` greedy constructions steered by the LP values `guide`.
    fn guided_greedy(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        guide: &[f64],
        restarts: usize,
        seed: u64,
    ) -> Option<Vec<usize>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut best: Option<Vec<usize>> = None;
        for k in 0..restarts.max(1) {
            // The first run follows the LP exactly; later ones perturb it, then drop it.
            let (g, noise) = if k == 0 {
                (guide, 0.0)
            } else if k % 3 == 2 {
                (&[][..], 0.3)
            } else {
                (guide, 0.3)
            };
            if let Some(s) = self.greedy(beta, forced, &mut rng, g, noise) {
                if best.as_ref().is_none_or(|b| s.len() < b.len()) {
                    best = Some(s);
                }
            }
        }
        best
    }

    /// Local search at `beta` from `start` (feasible at a smaller β): a feasible selection of at
    /// most `start.len() + 3` views, if the search finds one.
    fn local_search(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        start: &[usize],
        seed: u64,
    ) -> Option<Vec<usize>> {
        let mut search = LocalSearch::new(self, beta, &forced.0, &forced.1, seed);
        let found = search.repair(start, start.len() + 3)?;
        // The search keeps its own counts; the model's check is cheap insurance.
        Some(found).filter(|s| self.is_feasible(s, beta))
    }

    /// Greedy clique cover of the conflict graph's edges among views not forced off.
    fn conflict_cliques(&self, beta: f64, off: &[u64]) -> Vec<Vec<usize>> {
        let n = self.n_views;
        let free: Vec<usize> = (0..n).filter(|&v| !bit(off, v)).collect();
        let mut covered = vec![false; n * n];
        let mut cliques = Vec::new();
        for (ia, &a) in free.iter().enumerate() {
            for &b in &free[ia + 1..] {
                if covered[a * n + b] || !self.conflict(a, b, beta) {
                    continue;
                }
                let mut clique = vec![a, b];
                // Grow with common neighbours, closest first (cliques are small caps).
                let mut cands: Vec<usize> = free
                    .iter()
                    .copied()
                    .filter(|&c| {
                        c != a && c != b && self.conflict(a, c, beta) && self.conflict(b, c, beta)
                    })
                    .collect();
                cands.sort_by(|&x, &y| {
                    (self.distance(a, x) + self.distance(b, x))
                        .total_cmp(&(self.distance(a, y) + self.distance(b, y)))
                });
                for c in cands {
                    if clique.iter().all(|&m| self.conflict(m, c, beta)) {
                        clique.push(c);
                    }
                }
                for (i, &x) in clique.iter().enumerate() {
                    for &y in &clique[i + 1..] {
                        covered[x * n + y] = true;
                        covered[y * n + x] = true;
                    }
                }
                cliques.push(clique);
            }
        }
        cliques
    }

    /// The model at `beta` as HiGHS rows: covering rows over views not forced off, the distance
    /// rule as clique inequalities, and optionally `Σx ≤ cap`.
    fn model(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        integer: bool,
        cost: f64,
        cap: Option<usize>,
    ) -> RowProblem {
        self.model_with_columns(beta, forced, integer, cost, cap).0
    }

    /// [`Self::model`] with its columns (one per view, in view order), for callers that add
    /// columns and rows of their own.
    fn model_with_columns(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        integer: bool,
        cost: f64,
        cap: Option<usize>,
    ) -> (RowProblem, Vec<highs::Col>) {
        let (on, off) = forced;
        let mut pb = RowProblem::default();
        let cols: Vec<highs::Col> = (0..self.n_views)
            .map(|v| {
                let bounds = if bit(on, v) {
                    1.0..=1.0
                } else if bit(off, v) {
                    0.0..=0.0
                } else {
                    0.0..=1.0
                };
                if integer {
                    pb.add_integer_column(cost, bounds)
                } else {
                    pb.add_column(cost, bounds)
                }
            })
            .collect();
        for r in self.residual_rows(forced) {
            let terms: Vec<(highs::Col, f64)> = ones(&r.views).map(|v| (cols[v], 1.0)).collect();
            pb.add_row(f64::from(r.need).., &terms);
        }
        for clique in self.conflict_cliques(beta, off) {
            let terms: Vec<(highs::Col, f64)> = clique.iter().map(|&v| (cols[v], 1.0)).collect();
            pb.add_row(..=1.0, &terms);
        }
        if let Some(cap) = cap {
            let terms: Vec<(highs::Col, f64)> = cols.iter().map(|&c| (c, 1.0)).collect();
            pb.add_row(..=cap as f64, &terms);
        }
        (pb, cols)
    }

    /// LP relaxation at `beta` minimising Σx: the fractional solution, or `None` when even the
    /// relaxation is infeasible (which proves the β infeasible).
    fn solve_lp(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
    ) -> Result<Option<Vec<f64>>, CoveringError> {
        let mut model = self
            .model(beta, forced, false, 1.0, None)
            .optimise(Sense::Minimise);
        let _ = model.try_set_option("threads", 1);
        // Measured on the duck: 6–16 ms per relaxation without presolve, 10–18 ms with it.
        let _ = model.try_set_option("presolve", "off");
        let solved = model
            .try_solve()
            .map_err(|e| CoveringError::Solver(format!("{e:?}")))?;
        Ok(match solved.status() {
            HighsModelStatus::Optimal => Some(solved.get_solution().columns().to_vec()),
            HighsModelStatus::Infeasible => None,
            other => {
                return Err(CoveringError::Solver(format!(
                    "LP relaxation: unexpected status {other:?}"
                )))
            }
        })
    }

    /// Solves the model at `beta` with HiGHS: without `cap`, a pure feasibility search; with
    /// it, the minimisation of Σx under `Σx ≤ cap` as a proof (a cap one below the best known
    /// count, so a warm start would violate it and is not given).
    fn solve_highs(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        cap: Option<usize>,
        time_limit: f64,
    ) -> Result<HighsOutcome, CoveringError> {
        let (cost, goal) = match cap {
            Some(_) => (1.0, MipGoal::Proof),
            None => (0.0, MipGoal::Search),
        };
        let pb = self.model(beta, forced, true, cost, cap);
        let t_solve = Instant::now();
        let outcome = run_mip(pb, self.n_views, &[], time_limit, goal)?;
        tracing::debug!(
            beta,
            ?cap,
            ms = t_solve.elapsed().as_secs_f64() * 1e3,
            "HiGHS"
        );
        Ok(outcome)
    }

    /// The whole stage: β search (if enabled) and the final minimisation.
    pub fn solve(&self, params: &CoveringParams) -> Result<CoveringSolution, CoveringError> {
        let t0 = Instant::now();
        let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
        let grid = if params.distance_constraints {
            beta_grid()
        } else {
            vec![0.0]
        };
        let mut probes = Vec::new();
        let mut calls = 0usize;
        let mut certified = true;
        let forced0 = self.propagate(0.0).ok_or(CoveringError::Infeasible)?;
        let mut best =
            match self.heuristic(0.0, &forced0, None, params.heuristic_restarts, params.seed)? {
                Guess::Found(s, _) => Some(s),
                Guess::Infeasible => return Err(CoveringError::Infeasible),
                Guess::Unknown => None,
            };
        if best.is_none() {
            calls += 1;
            match self.solve_highs(0.0, &forced0, None, params.limit_s())? {
                HighsOutcome::Solved(s) => best = Some(s),
                _ => return Err(CoveringError::Infeasible),
            }
        }
        let mut best = best.ok_or(CoveringError::Infeasible)?;
        let mut t_incumbent = ms(t0);
        let mut lo = self.largest_beta_index(&best, &grid);
        // Smallest grid index known infeasible (grid.len() = none known).
        let mut hi = grid.len();
        // Propagation bound by bisection (propagation infeasibility is monotone in β too).
        {
            let (mut a, mut b) = (lo, grid.len());
            while b - a > 1 {
                let mid = (a + b) / 2;
                let t = Instant::now();
                if self.propagate(grid[mid]).is_none() {
                    b = mid;
                    probes.push(BetaProbe {
                        beta: grid[mid],
                        feasible: false,
                        method: ProbeMethod::Propagation,
                        ms: ms(t),
                    });
                } else {
                    a = mid;
                }
            }
            hi = hi.min(b);
        }
        // Heuristic walk: one grid step above lo at a time, each repaired from the selection
        // below (a millisecond or two when it succeeds; a selection's own spacing ratio often
        // jumps several steps), so only the first infeasible step needs an LP. Measured against
        // bisection over the asset sweep: time to incumbent down 20–40 % on most cases (duck,
        // α = 6: 103–107 vs 137–144 ms), where bisection spent LPs on values far above β*.
        // Grid indices where the local search failed are not searched again.
        let mut searched = vec![false; grid.len()];
        {
            let (mut a, mut b) = (lo, hi);
            while b - a > 1 {
                let mid = a + 1;
                let t = Instant::now();
                let found = match self.propagate(grid[mid]) {
                    Some(f) => {
                        searched[mid] = true;
                        self.heuristic(
                            grid[mid],
                            &f,
                            Some(&best),
                            params.heuristic_restarts,
                            params.seed.wrapping_add(mid as u64),
                        )?
                    }
                    None => Guess::Infeasible,
                };
                match found {
                    Guess::Infeasible => {
                        probes.push(BetaProbe {
                            beta: grid[mid],
                            feasible: false,
                            method: ProbeMethod::Relaxation,
                            ms: ms(t),
                        });
                        b = mid;
                        hi = mid;
                    }
                    Guess::Found(s, method) => {
                        let k = self.largest_beta_index(&s, &grid).max(mid).min(hi - 1);
                        probes.push(BetaProbe {
                            beta: grid[mid],
                            feasible: true,
                            method,
                            ms: ms(t),
                        });
                        a = k;
                        if k > lo {
                            lo = k;
                            best = s;
                            t_incumbent = ms(t0);
                        }
                    }
                    Guess::Unknown => {
                        tracing::debug!(
                            beta = grid[mid],
                            ms = ms(t),
                            "heuristic found no selection"
                        );
                        b = mid;
                    }
                }
            }
        }
        // Exact probes, galloping up from lo (the boundary is usually a step or two above the
        // heuristic's β), then bisection once an infeasible value brackets it.
        let mut step = 1usize;
        let mut bracketed = false;
        while hi - lo > 1 {
            let mid = if bracketed {
                (lo + hi) / 2
            } else {
                (lo + step).min(hi - 1)
            };
            let t = Instant::now();
            let Some(forced) = self.propagate(grid[mid]) else {
                hi = mid;
                bracketed = true;
                probes.push(BetaProbe {
                    beta: grid[mid],
                    feasible: false,
                    method: ProbeMethod::Propagation,
                    ms: ms(t),
                });
                continue;
            };
            let searched_here = std::mem::replace(&mut searched[mid], true);
            let found = if searched_here {
                None
            } else {
                self.local_search(
                    grid[mid],
                    &forced,
                    &best,
                    params.seed.wrapping_add(mid as u64),
                )
            };
            if let Some(s) = found {
                probes.push(BetaProbe {
                    beta: grid[mid],
                    feasible: true,
                    method: ProbeMethod::LocalSearch,
                    ms: ms(t),
                });
                lo = self.largest_beta_index(&s, &grid).max(mid).min(hi - 1);
                best = s;
                t_incumbent = ms(t0);
                step *= 2;
                continue;
            }
            calls += 1;
            let outcome = self.solve_highs(grid[mid], &forced, None, params.limit_s())?;
            let (feasible, method, selection) = match outcome {
                HighsOutcome::Solved(s) => (true, ProbeMethod::Highs, Some(s)),
                HighsOutcome::TimeLimit {
                    selection: Some(s), ..
                } => (true, ProbeMethod::Highs, Some(s)),
                HighsOutcome::Infeasible => (false, ProbeMethod::Highs, None),
                HighsOutcome::TimeLimit {
                    selection: None, ..
                } => {
                    // The safety net: the probe counts as infeasible, so β may be below the
                    // largest feasible value, and the plan says so (β not certified).
                    tracing::warn!(
                        beta = grid[mid],
                        time_limit_s = params.limit_s(),
                        "covering: a β probe hit the time limit; β is not certified"
                    );
                    certified = false;
                    (false, ProbeMethod::TimeLimit, None)
                }
            };
            probes.push(BetaProbe {
                beta: grid[mid],
                feasible,
                method,
                ms: ms(t),
            });
            match selection {
                Some(s) => {
                    lo = self.largest_beta_index(&s, &grid).max(mid).min(hi - 1);
                    best = s;
                    t_incumbent = ms(t0);
                    step *= 2;
                }
                None => {
                    hi = mid;
                    bracketed = true;
                }
            }
        }
        let beta = grid[lo];
        let forced = self
            .propagate(beta)
            .ok_or_else(|| CoveringError::Solver("feasible β failed propagation".into()))?;
        // The LP relaxation at β* bounds the optimum from below and steers a greedy start.
        let guide = self.solve_lp(beta, &forced)?.ok_or_else(|| {
            CoveringError::Solver("feasible β has an infeasible relaxation".into())
        })?;
        let lp_bound = (guide.iter().sum::<f64>() - 1e-6).ceil().max(0.0) as usize;
        if let Some(s) = self.guided_greedy(
            beta,
            &forced,
            &guide,
            params.heuristic_restarts,
            params.seed.wrapping_add(99),
        ) {
            if s.len() < best.len() {
                best = s;
                t_incumbent = ms(t0);
            }
        }
        let t_ls = Instant::now();
        let smaller = LocalSearch::new(
            self,
            beta,
            &forced.0,
            &forced.1,
            params.seed.wrapping_add(7),
        )
        .minimise(&best, lp_bound, FIRST_SEARCH_MOVES);
        tracing::debug!(
            ms = ms(t_ls),
            from = best.len(),
            to = smaller.len(),
            lp_bound,
            "local search"
        );
        if smaller.len() < best.len() && self.is_feasible(&smaller, beta) {
            best = smaller;
            t_incumbent = ms(t0);
        }
        if !self.is_feasible(&best, beta) {
            return Err(CoveringError::Solver("incumbent violates the model".into()));
        }
        // Final: is there a selection with fewer views?
        let t_final = Instant::now();
        tracing::debug!(
            beta,
            views = best.len(),
            lp_bound,
            at_ms = ms(t0),
            "final model"
        );
        let mut floor = lp_bound.max(popcount(&forced.0) as usize);
        let mut optimal = best.len() <= floor;
        let mut gap = 0.0;
        // More local searches with other seeds before HiGHS: where the first one stopped above
        // the optimum they find the better selection far sooner than HiGHS does. They are
        // bounded by move counts, not by time, so the answer does not depend on the machine's
        // speed or load; HiGHS then only has to prove it (its time limit is a safety net).
        if !optimal {
            for seed in 0..EXTRA_SEARCHES {
                if best.len() <= floor {
                    break;
                }
                let smaller = LocalSearch::new(
                    self,
                    beta,
                    &forced.0,
                    &forced.1,
                    params.seed.wrapping_add(11 + seed),
                )
                .minimise(&best, floor, EXTRA_SEARCH_MOVES);
                if smaller.len() < best.len() && self.is_feasible(&smaller, beta) {
                    best = smaller;
                    t_incumbent = ms(t0);
                }
            }
            optimal = best.len() <= floor;
        }
        // Under the joint rule, an incumbent that leaves coverage rows unmet goes on to the
        // joint minimisation, which counts every view and proves the total minimal by itself:
        // proving the covering views alone minimal first would only raise that model's floor on
        // the covering views from the LP bound by a view, and that proof is the slowest solve of
        // the hard cases (mug at α = 6).
        let joint = params.coverage == CoverageRule::Joint && !self.cover_rows.is_empty();
        let joint_decides = joint && !self.holes(&best).is_empty();
        // An incumbent that meets every coverage row is a joint selection too: when the proof
        // below finds fewer covering views that leave rows unmet, it may still be the smaller
        // total, and the joint minimisation then starts from it.
        let mut joint_incumbent = (joint && !optimal && !joint_decides).then(|| best.clone());
        if !optimal && !joint_decides {
            calls += 1;
            // Measured on the duck, mug and soccer ball: with the cap the proof is far faster
            // than a minimisation from the incumbent.
            match self.solve_highs(beta, &forced, Some(best.len() - 1), params.limit_s())? {
                HighsOutcome::Infeasible => optimal = true,
                HighsOutcome::Solved(s) => {
                    best = s;
                    t_incumbent = ms(t0);
                    optimal = true;
                }
                HighsOutcome::TimeLimit { selection, bound } => {
                    // The safety net: the best selection known, and the gap says so.
                    tracing::warn!(
                        beta,
                        views = best.len(),
                        time_limit_s = params.limit_s(),
                        "covering: the proof hit the time limit; the selection has a gap"
                    );
                    if let Some(s) = selection.filter(|s| s.len() < best.len()) {
                        best = s;
                        t_incumbent = ms(t0);
                    }
                    floor = floor.max((bound - 1e-6).ceil().max(0.0) as usize);
                    optimal = best.len() <= floor;
                    if !optimal {
                        let k = best.len() as f64;
                        gap = ((k - floor as f64) / k).max(0.0);
                    }
                }
            }
        }
        tracing::debug!(
            ms = ms(t_final),
            optimal,
            views = best.len(),
            "final model solved"
        );
        // Coverage-only rows: the points without a covering row that the selection leaves
        // unseen get extra views (the covering rows and β are settled above).
        let mut coverage_views = Vec::new();
        if params.coverage != CoverageRule::Off && !self.cover_rows.is_empty() {
            let t_cov = Instant::now();
            let main_optimal = optimal;
            let mut out = self.cover_holes(&best, params.limit_s())?;
            if let Some(earlier) = joint_incumbent
                .take()
                .filter(|s| s.len() < out.selection.len())
            {
                out = coverage::CoverageOutcome {
                    selection: earlier,
                    extra: Vec::new(),
                    optimal: false,
                    // The covering views' lower bound is one on the total too.
                    bound: floor as f64,
                    solver_calls: out.solver_calls,
                };
            }
            let needed_extra = out.selection.len() > best.len();
            if params.coverage == CoverageRule::Joint
                && (!out.extra.is_empty() || (main_optimal && needed_extra))
            {
                let x_floor = if main_optimal { best.len() } else { floor };
                out = self.solve_joint(beta, &forced, out, x_floor, params.limit_s())?;
                optimal = out.optimal;
            } else {
                // Sequential, or nothing to add: the covering proof stands, and the extra
                // views are the fewest for what is left unseen.
                optimal = main_optimal && out.optimal;
            }
            calls += out.solver_calls;
            let k = out.selection.len() as f64;
            gap = if optimal {
                0.0
            } else {
                gap.max(((k - out.bound) / k).max(0.0))
            };
            if needed_extra {
                t_incumbent = ms(t0);
            }
            tracing::debug!(
                ms = ms(t_cov),
                rule = %params.coverage,
                rows = self.cover_rows.len(),
                extra = out.extra.len(),
                views = out.selection.len(),
                "coverage rows"
            );
            best = out.selection;
            coverage_views = out.extra;
            coverage_views.sort_unstable();
        }
        best.sort_unstable();
        Ok(CoveringSolution {
            selected: best,
            beta,
            beta_certified: certified,
            optimal,
            gap,
            constrained_points: self.constrained_points.len(),
            coverage_points: self.coverage_points.len(),
            coverage_views,
            coverage: params.coverage,
            reduced_rows: self.rows.len(),
            probes,
            time_to_incumbent_ms: t_incumbent,
            time_to_proof_ms: ms(t0),
            solver_calls: calls,
        })
    }
}

/// Merges identical rows (keeping the largest need) and drops rows another row dominates
/// (`S_p ⊆ S_q` and `r_p ≥ r_q` make q redundant).
fn without_dominated(rows: Vec<CoverRow>) -> Vec<CoverRow> {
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

/// The covering stage's HiGHS settings: exact gaps, one thread, a fixed seed (so a solve is
/// deterministic: the time limit is only a safety net), no feasibility jump, no presolve.
fn set_mip_options(
    model: &mut highs::Model,
    time_limit: f64,
    goal: MipGoal,
) -> Result<(), CoveringError> {
    for (name, value) in [
        ("mip_rel_gap", 0.0),
        ("mip_abs_gap", 0.0),
        ("time_limit", time_limit.max(0.001)),
    ] {
        model
            .try_set_option(name, value)
            .map_err(|e| CoveringError::Solver(format!("{name}: {e:?}")))?;
    }
    let _ = model.try_set_option("threads", 1);
    let _ = model.try_set_option("random_seed", 0);
    // HiGHS is called where the local search found nothing, so mostly to prove
    // infeasibility: its feasibility-jump heuristic then only costs time.
    let _ = model.try_set_option("mip_heuristic_run_feasibility_jump", false);
    // Presolve finds little in these models (a few fixed columns, no rows) and costs more
    // than it saves (README, covering stage).
    let _ = model.try_set_option("presolve", "off");
    if goal == MipGoal::Proof {
        // A proof starts from the best selection known: primal heuristics (sub-MIPs at the
        // root) mostly search for what the cap rules out, and branching finds a better
        // selection where one exists.
        let _ = model.try_set_option("mip_heuristic_effort", 0.0);
        for name in [
            "mip_heuristic_run_rins",
            "mip_heuristic_run_rens",
            "mip_heuristic_run_root_reduced_cost",
        ] {
            let _ = model.try_set_option(name, false);
        }
    }
    Ok(())
}

/// What a HiGHS call is for: `Search` finds a feasible selection (β probes, small covers),
/// `Proof` shows that nothing beats a known selection (a cap of one view fewer).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum MipGoal {
    Search,
    Proof,
}

/// What the heuristic learned about one β.
enum Guess {
    Found(Vec<usize>, ProbeMethod),
    Infeasible,
    Unknown,
}

enum HighsOutcome {
    /// Optimal; the columns at 1.
    Solved(Vec<usize>),
    Infeasible,
    TimeLimit {
        selection: Option<Vec<usize>>,
        bound: f64,
    },
}

/// Solves a MIP with the covering stage's HiGHS settings, `start` (columns at 1, none: no warm
/// start) as warm start; `columns` is the model's column count.
fn run_mip(
    pb: RowProblem,
    columns: usize,
    start: &[usize],
    time_limit: f64,
    goal: MipGoal,
) -> Result<HighsOutcome, CoveringError> {
    let mut model = pb.optimise(Sense::Minimise);
    set_mip_options(&mut model, time_limit, goal)?;
    if !start.is_empty() {
        let mut x = vec![0.0; columns];
        for &c in start {
            x[c] = 1.0;
        }
        // A rejected warm start only costs time.
        let _ = model.try_set_solution(Some(&x), None, None, None);
    }
    let solved = model
        .try_solve()
        .map_err(|e| CoveringError::Solver(format!("{e:?}")))?;
    let ones = |s: &highs::SolvedModel| -> Vec<usize> {
        s.get_solution()
            .columns()
            .iter()
            .enumerate()
            .filter(|(_, &v)| v > 0.5)
            .map(|(c, _)| c)
            .collect()
    };
    Ok(match solved.status() {
        HighsModelStatus::Optimal => HighsOutcome::Solved(ones(&solved)),
        HighsModelStatus::Infeasible => HighsOutcome::Infeasible,
        HighsModelStatus::ReachedTimeLimit => {
            let has_solution =
                solved.primal_solution_status() == highs::HighsSolutionStatus::Feasible;
            HighsOutcome::TimeLimit {
                selection: has_solution.then(|| ones(&solved)),
                bound: solved.double_info_value(c"mip_dual_bound").unwrap_or(0.0),
            }
        }
        other => {
            return Err(CoveringError::Solver(format!(
                "unexpected status {other:?}"
            )))
        }
    })
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use nalgebra::{Point3, Vector3};

    /// Random instance: `n` views on a ring, `m` points each seen by a random arc of views.
    pub(super) fn instance(
        n: usize,
        m: usize,
        seed: u64,
    ) -> (Visibility, Vec<u32>, Vec<Point3<f64>>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let positions: Vec<Point3<f64>> = (0..n)
            .map(|i| {
                // Slightly uneven spacing so nearest distances differ between views.
                let a = (i as f64 + 0.3 * rng.random::<f64>()) / n as f64 * std::f64::consts::TAU;
                Point3::from(Vector3::new(a.cos(), a.sin(), 0.2 * rng.random::<f64>()) * 3.0)
            })
            .collect();
        let mut vis = Visibility::new(m, n);
        let mut reqs = Vec::new();
        for p in 0..m {
            let start = rng.random_range(0..n);
            let len = rng.random_range(2..=n / 2);
            for k in 0..len {
                if rng.random::<f64>() < 0.85 {
                    vis.set(p, (start + k) % n);
                }
            }
            reqs.push(rng.random_range(1..=3));
        }
        (vis, reqs, positions)
    }

    pub(super) fn brute_force(problem: &CoveringProblem, grid: &[f64]) -> (f64, usize) {
        let n = problem.n_views;
        let mut best = (0.0, usize::MAX);
        for &beta in grid {
            let mut min_count = usize::MAX;
            for mask in 0u32..(1 << n) {
                let sel: Vec<usize> = (0..n).filter(|&v| mask & (1 << v) != 0).collect();
                if sel.len() < min_count && problem.is_feasible(&sel, beta) {
                    min_count = sel.len();
                }
            }
            if min_count == usize::MAX {
                break;
            }
            best = (beta, min_count);
        }
        best
    }

    /// A random instance of 10–13 views and 25 points; every third seed fixes view `fixed`.
    pub(super) fn seeded_problem(seed: u64, fixed: usize) -> (CoveringProblem, Vec<usize>) {
        let n = 10 + (seed as usize % 4);
        let (vis, reqs, positions) = instance(n, 25, seed);
        let fixed: Vec<usize> = if seed % 3 == 0 { vec![fixed] } else { vec![] };
        let problem = CoveringProblem::new(&vis, &reqs, &positions, &vec![true; n], &fixed, 0)
            .expect("valid");
        (problem, fixed)
    }

    #[test]
    fn beta_search_and_optimum_match_brute_force() {
        let grid = beta_grid();
        for seed in 0..12u64 {
            let (problem, fixed) = seeded_problem(seed, 0);
            let sol = problem
                .solve(&CoveringParams {
                    min_views: 0,
                    ..Default::default()
                })
                .expect("solves");
            let (beta, count) = brute_force(&problem, &grid);
            assert!(
                (sol.beta - beta).abs() < 1e-12,
                "seed {seed}: β {} vs brute force {}",
                sol.beta,
                beta
            );
            assert_eq!(sol.selected.len(), count, "seed {seed}: views");
            assert!(sol.optimal && sol.gap == 0.0);
            assert!(problem.is_feasible(&sol.selected, sol.beta));
            for &f in &fixed {
                assert!(sol.selected.contains(&f));
            }
            // Without distance constraints: the plain minimum cover.
            let raw = problem
                .solve(&CoveringParams {
                    min_views: 0,
                    distance_constraints: false,
                    ..Default::default()
                })
                .expect("solves");
            assert_eq!(raw.beta, 0.0);
            assert_eq!(
                raw.selected.len(),
                brute_force(&problem, &[0.0]).1,
                "seed {seed}: setraw"
            );
        }
    }

    #[test]
    fn probe_method_names_are_the_serde_names() {
        for m in [
            ProbeMethod::Propagation,
            ProbeMethod::Heuristic,
            ProbeMethod::LocalSearch,
            ProbeMethod::Relaxation,
            ProbeMethod::Highs,
            ProbeMethod::TimeLimit,
        ] {
            assert_eq!(
                serde_json::to_value(m).expect("serialises"),
                serde_json::Value::String(m.name().into())
            );
        }
    }

    #[test]
    fn exclusion_and_the_view_filter() {
        // Point 0 seen by 2 views needs 3: excluded. Point 1 seen by 3 views needs 1: kept unless
        // the filter asks for more than 3 views.
        let mut vis = Visibility::new(2, 4);
        vis.set(0, 0);
        vis.set(0, 1);
        for v in 0..3 {
            vis.set(1, v);
        }
        let positions: Vec<Point3<f64>> = (0..4)
            .map(|i| Point3::new(f64::from(i), 0.0, 0.0))
            .collect();
        let p = CoveringProblem::new(&vis, &[3, 1], &positions, &[true; 4], &[], 0).expect("valid");
        assert_eq!(p.constrained_points, vec![1]);
        let p = CoveringProblem::new(&vis, &[3, 1], &positions, &[true; 4], &[], 3).expect("valid");
        assert!(p.constrained_points.is_empty());
        // Unreachable views do not count towards the filter.
        let p = CoveringProblem::new(
            &vis,
            &[3, 1],
            &positions,
            &[true, false, true, true],
            &[],
            2,
        )
        .expect("valid");
        assert!(p.constrained_points.is_empty());
        assert!(CoveringProblem::new(&vis, &[1], &positions, &[true; 4], &[], 0).is_err());
        assert!(CoveringProblem::new(&vis, &[1, 1], &positions, &[true; 4], &[9], 0).is_err());
    }
}
