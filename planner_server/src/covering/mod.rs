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
//! 3. Walking up one grid step at a time from the best known β (from plain greedy
//!    constructions at β = 0), a short local search ([`local_search`]) repairs the selection
//!    found below into one feasible at the probed β (a few dozen moves when it exists). Failing
//!    that, a row whose open views split into fewer cliques of the conflict graph than it still
//!    needs views proves the β infeasible without a solve; else the LP relaxation (with the
//!    clique inequalities of step 4) does when it is itself infeasible; otherwise its
//!    fractional values steer a randomised greedy construction. A selection's own smallest
//!    spacing ratio `min d(v,v') / max(d_min)` proves every grid β below it feasible at once.
//! 4. HiGHS answers the remaining probes as pure feasibility problems, with the distance rule as
//!    clique inequalities of the conflict graph (a much tighter relaxation than pairwise rows)
//!    and the rows left after applying the propagated fixings.
//! 5. At β*, the local search shrinks the incumbent down to the LP bound ⌈LP⌉ (reaching it
//!    proves optimality without a MIP), then one more local search with another seed tries.
//!    Every search is bounded by a number of moves, never by time, so the selection does not
//!    depend on the machine's speed or load. Otherwise the final model minimises Σx under the
//!    cut `Σx ≤ k − 1` (HiGHS without primal heuristics and with pseudocost branching: a
//!    proof): infeasibility proves the incumbent optimal. HiGHS runs on one thread with a
//!    fixed seed (deterministic); its time limit is only a safety net, and a hit is reported
//!    as a gap.
//! 6. The points without a row that some allowed candidate sees get coverage-only rows
//!    ([`coverage`]), met by extra views the distance rule does not apply to, so they cannot
//!    change β. Under the joint rule, an incumbent that leaves such rows unmet skips the proof
//!    and the extra local search of step 5: the joint minimisation proves the total minimal by
//!    itself and finds a smaller one where it exists; one that meets them all stays a
//!    candidate start for it when step 5 finds fewer covering views. Before that minimisation
//!    a local search over the covering and coverage rows together looks for covering views
//!    that meet every coverage row themselves (fewer views in all than covering views plus
//!    extra ones, and the minimisation's start); and when the start is one view above the
//!    covering views' lower bound, fewer views in all can only be that many covering views and
//!    no extra one, so the covering model with the coverage rows added decides it, without the
//!    extra views' columns. Otherwise the joint LP relaxation bounds the total, a joint start
//!    search (covering views scored with the extra views their holes need) looks for a smaller
//!    start, and HiGHS first proves the start over part of the covering rows, stopped at its
//!    first selection within the cap ([`coverage`]).

use std::time::Instant;

use serde::Serialize;

mod bits;
mod coverage;
mod heuristic;
mod joint;
mod linear;
mod local_search;
mod model;
mod problem;

use bits::{bit, clear_bit, ones, popcount, set_bit};
pub use coverage::CoverageRule;
use heuristic::Guess;
use linear::count_floor;
use local_search::LocalSearch;
use model::{run_mip, HighsOutcome, MipGoal};
use problem::without_dominated;

/// Local searches (other seeds) run before the final HiGHS call when the first one stopped
/// above the LP bound (a second one cost more where the first was optimal than it saved).
const EXTRA_SEARCHES: u64 = 1;

/// Moves per size of the local search before the final model: the last size tried usually
/// has no solution, so this is mostly spent in vain where the incumbent is already optimal.
const FIRST_SEARCH_MOVES: usize = 5_000;

/// [`FIRST_SEARCH_MOVES`] under the joint coverage rule with coverage rows: the joint
/// minimisation then counts every view and decides the total itself, so this search only gives
/// it a start, and its last, mostly vain, size costs less (README, covering stage).
const JOINT_FIRST_SEARCH_MOVES: usize = 2_000;

/// Moves per size of each extra search (spent in vain where the incumbent is optimal already;
/// with a quarter of them the soccer ball at α = 6 leaves its better selection to HiGHS).
const EXTRA_SEARCH_MOVES: usize = 20_000;

/// Moves of the joint start search per size (covering views whose holes need fewer extra
/// views).
const JOINT_START_MOVES: usize = 2_000;

/// Sizes the joint start search tries: the covering views' count and this many above it, less.
const JOINT_START_SIZES: usize = 2;

/// Moves per size of the joint search (coverage rows met by the covering views themselves).
const JOINT_SEARCH_MOVES: usize = 5_000;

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
    /// A row's open views split into fewer cliques of the conflict graph than it still needs
    /// views (no solve).
    CliqueBound,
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
            Self::CliqueBound => "clique_bound",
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

impl CoveringProblem {
    /// A feasible selection smaller than `best` from the local search at `beta` with `seed` and
    /// `moves` per size, stopping at `floor` views; `None` when it finds none.
    fn search_smaller(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        best: &[usize],
        floor: usize,
        (seed, moves): (u64, usize),
    ) -> Option<Vec<usize>> {
        let t = Instant::now();
        let smaller =
            LocalSearch::new(self, beta, &forced.0, &forced.1, seed).minimise(best, floor, moves);
        tracing::debug!(
            ms = t.elapsed().as_secs_f64() * 1e3,
            moves,
            from = best.len(),
            to = smaller.len(),
            floor,
            "local search"
        );
        (smaller.len() < best.len() && self.is_feasible(&smaller, beta)).then_some(smaller)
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
        // With the β search on, the start at β = 0 only seeds the walk up the grid (the LP at
        // β* steers the final selection), so plain greedy constructions make it without an LP.
        let mut best = if params.distance_constraints {
            self.guided_greedy(0.0, &forced0, &[], params.heuristic_restarts, params.seed)
        } else {
            match self.heuristic(0.0, &forced0, None, params.heuristic_restarts, params.seed)? {
                Guess::Found(s, _) => Some(s),
                Guess::Infeasible(_) => return Err(CoveringError::Infeasible),
                Guess::Unknown => None,
            }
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
                    None => Guess::Infeasible(ProbeMethod::Propagation),
                };
                match found {
                    Guess::Infeasible(method) => {
                        probes.push(BetaProbe {
                            beta: grid[mid],
                            feasible: false,
                            method,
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
            // Ok: still open after the propagation, the local search and the clique bound.
            let open = match self.propagate(grid[mid]) {
                None => Err(ProbeMethod::Propagation),
                Some(forced) => {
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
                    if self.clique_bound_infeasible(grid[mid], &forced) {
                        Err(ProbeMethod::CliqueBound)
                    } else {
                        Ok(forced)
                    }
                }
            };
            let forced = match open {
                Ok(forced) => forced,
                Err(method) => {
                    hi = mid;
                    bracketed = true;
                    probes.push(BetaProbe {
                        beta: grid[mid],
                        feasible: false,
                        method,
                        ms: ms(t),
                    });
                    continue;
                }
            };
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
        let lp_bound = count_floor(guide.iter().sum());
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
        let joint = params.coverage == CoverageRule::Joint && !self.cover_rows.is_empty();
        let first_moves = if joint {
            JOINT_FIRST_SEARCH_MOVES
        } else {
            FIRST_SEARCH_MOVES
        };
        let first = (params.seed.wrapping_add(7), first_moves);
        if let Some(smaller) = self.search_smaller(beta, &forced, &best, lp_bound, first) {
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
        // Under the joint rule, an incumbent that leaves coverage rows unmet goes on to the
        // joint minimisation (below), which proves the total minimal by itself. The extra local
        // search for fewer covering views does not run for such an incumbent: the joint
        // minimisation finds a smaller total itself where one exists, and the search would only
        // give it a start (spent in vain where the incumbent is optimal; README, covering stage).
        let leaves_holes = joint && !optimal && !self.holes(&best).is_empty();
        // More local searches with other seeds before HiGHS: where the first one stopped above
        // the optimum they find the better selection far sooner than HiGHS does. They are
        // bounded by move counts, not by time, so the answer does not depend on the machine's
        // speed or load; HiGHS then only has to prove it (its time limit is a safety net).
        if !optimal && !leaves_holes {
            for seed in 0..EXTRA_SEARCHES {
                if best.len() <= floor {
                    break;
                }
                let extra = (params.seed.wrapping_add(11 + seed), EXTRA_SEARCH_MOVES);
                if let Some(smaller) = self.search_smaller(beta, &forced, &best, floor, extra) {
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
                    floor = floor.max(count_floor(bound));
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
            // The fewest extra views for what the selection leaves unseen.
            let mut out = self.cover_holes(&best, params.limit_s())?;
            // Under the joint rule, a selection that meets the coverage rows itself may need
            // fewer views in all than the covering views plus extra ones (the joint local
            // search; its answer is the joint minimisation's start).
            let mut joint_found = false;
            if joint && !out.extra.is_empty() {
                let found = self.joint_search(
                    beta,
                    &forced,
                    &best,
                    out.selection.len() - 1,
                    floor,
                    params.seed.wrapping_add(23),
                );
                if let Some(s) = found {
                    joint_found = true;
                    out = coverage::CoverageOutcome {
                        selection: s,
                        extra: Vec::new(),
                        optimal: false,
                        bound: floor as f64,
                        solver_calls: out.solver_calls,
                    };
                }
            }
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
                && (!out.extra.is_empty() || joint_found || (main_optimal && needed_extra))
            {
                let x_floor = if main_optimal { best.len() } else { floor };
                out = self.solve_joint(
                    beta,
                    &forced,
                    out,
                    x_floor,
                    params.limit_s(),
                    params.seed.wrapping_add(29),
                )?;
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

#[cfg(test)]
pub(super) mod tests;
