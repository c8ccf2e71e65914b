//! Coverage-only rows: every surface point that some allowed candidate sees is seen by the plan.
//!
//! The paper's model constrains only the points seen by more than `min_views` candidates and by
//! at least their requirement ⌈αC(p)⌉; the others (concave pockets, low parts) carry no row and
//! may be left unseen. Each of them gets a coverage-only row `Σ_{v ∈ S_p} (x_v + y_v) ≥ 1`,
//! met by the selection `x` or by extra views `y` that the distance rule does not apply to and
//! that do not count towards any ⌈αC(p)⌉ row. So the β search and the ⌈αC(p)⌉ rows keep their
//! meaning for the points they constrain: a coverage row can never make a β infeasible.
//!
//! Two ways to meet them ([`CoverageRule`]):
//! - `sequential`: the β search and the minimisation as before, then the fewest extra views
//!   that see what the selection leaves unseen (an exact set cover of those rows);
//! - `joint`: the minimisation at β* counts both, `min Σx + Σy`, so a selection that sees the
//!   pockets itself is preferred over one that needs extra views; started from the sequential
//!   answer, HiGHS proves it minimal (or finds a smaller one). Its extra views are only those
//!   some minimal selection may need (`extra_view_columns`, in `joint`), each next to a selected
//!   covering view.

use std::fmt;
use std::str::FromStr;

use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::bits::from_views;
use super::linear::LinearModel;
use super::{
    bit, ones, popcount, without_dominated, CoverRow, CoveringError, CoveringProblem, HighsOutcome,
};

/// How the coverage-only rows are met.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum CoverageRule {
    /// The paper's model: points without a ⌈αC(p)⌉ row may stay unseen.
    Off,
    /// After β and the selection are fixed, the fewest extra views that see the rest.
    Sequential,
    /// One minimisation at β* of the selection plus the extra views.
    #[default]
    Joint,
}

impl CoverageRule {
    /// All rules.
    pub const ALL: [CoverageRule; 3] = [Self::Off, Self::Sequential, Self::Joint];

    /// The command-line (and serde) name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Off => "off",
            Self::Sequential => "sequential",
            Self::Joint => "joint",
        }
    }
}

impl fmt::Display for CoverageRule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for CoverageRule {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .iter()
            .copied()
            .find(|r| r.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| format!("unknown coverage rule '{s}' (expected off, sequential, joint)"))
    }
}

/// Coverage rows reduced against the covering rows: a row whose view set contains a covering
/// row's set is met whenever that row is (it needs at least one of those views), and among
/// coverage rows the supersets go.
pub(super) fn reduce_coverage_rows(cover: Vec<CoverRow>, rows: &[CoverRow]) -> Vec<CoverRow> {
    let cover: Vec<CoverRow> = cover
        .into_iter()
        .filter(|c| {
            !rows
                .iter()
                .any(|r| r.views.iter().zip(&c.views).all(|(a, b)| a & !b == 0))
        })
        .collect();
    without_dominated(cover)
}

/// The result of meeting the coverage rows.
#[derive(Clone)]
pub(super) struct CoverageOutcome {
    /// The whole selection (covering views and extra views), unsorted.
    pub selection: Vec<usize>,
    /// Views that are there only for coverage rows.
    pub extra: Vec<usize>,
    /// Whether the result is proven minimal for its rule.
    pub optimal: bool,
    /// Lower bound on the number of views (equal to the count when optimal).
    pub bound: f64,
    /// HiGHS solves.
    pub solver_calls: usize,
}

impl CoverageOutcome {
    /// The covering views: the selection without the extra views.
    pub(super) fn covering_views(&self) -> Vec<usize> {
        self.selection
            .iter()
            .copied()
            .filter(|v| !self.extra.contains(v))
            .collect()
    }
}

pub(super) fn hits(row: &CoverRow, bits: &[u64]) -> bool {
    row.views.iter().zip(bits).any(|(a, b)| a & b != 0)
}

/// How many of `row`'s views are in `bits`.
pub(super) fn seen_by(row: &CoverRow, bits: &[u64]) -> u32 {
    row.views
        .iter()
        .zip(bits)
        .map(|(a, b)| (a & b).count_ones())
        .sum()
}

impl CoveringProblem {
    /// The fewest extra views that see every point with a coverage-only row that `selection`
    /// leaves unseen (for selections made outside [`CoveringProblem::solve`]), ascending.
    pub fn unseen_cover(
        &self,
        selection: &[usize],
        time_limit: f64,
    ) -> Result<Vec<usize>, CoveringError> {
        let mut extra = self.cover_holes(selection, time_limit)?.extra;
        extra.sort_unstable();
        Ok(extra)
    }

    /// Coverage rows that `selection` does not meet.
    pub(super) fn holes(&self, selection: &[usize]) -> Vec<CoverRow> {
        let sel = from_views(self.words, selection);
        self.cover_rows
            .iter()
            .filter(|r| !hits(r, &sel))
            .cloned()
            .collect()
    }

    /// The fewest extra views that meet every coverage row `selection` leaves unmet: a greedy
    /// cover, then HiGHS with it as warm start (the instances are small set covers).
    pub(super) fn cover_holes(
        &self,
        selection: &[usize],
        time_limit: f64,
    ) -> Result<CoverageOutcome, CoveringError> {
        let holes = without_dominated(self.holes(selection));
        if holes.is_empty() {
            return Ok(CoverageOutcome {
                selection: selection.to_vec(),
                extra: Vec::new(),
                optimal: true,
                bound: selection.len() as f64,
                solver_calls: 0,
            });
        }
        let greedy = greedy_cover(self.n_views, self.words, &holes);
        let mut calls = 0;
        let (extra, optimal, bound) = if greedy.len() <= 1 {
            (greedy, true, 1.0)
        } else {
            let mut model = LinearModel::default();
            for _ in 0..self.n_views {
                model.add_column(1.0, 0.0, 1.0, true);
            }
            for r in &holes {
                model.add_row(1.0, f64::INFINITY, ones(&r.views).map(|v| (v, 1.0)));
            }
            calls += 1;
            match super::run_mip(&model, &greedy, time_limit, super::MipGoal::Search)? {
                HighsOutcome::Solved(s) if s.len() <= greedy.len() => {
                    let k = s.len() as f64;
                    (s, true, k)
                }
                HighsOutcome::Solved(_) | HighsOutcome::Infeasible => {
                    return Err(CoveringError::Solver(
                        "the cover of the unseen points disagrees with its greedy start".into(),
                    ))
                }
                HighsOutcome::TimeLimit { selection, bound } => {
                    tracing::warn!(
                        views = greedy.len(),
                        time_limit_s = time_limit,
                        "covering: the cover of the unseen points hit the time limit; it has a gap"
                    );
                    let best = selection
                        .filter(|s| s.len() < greedy.len())
                        .unwrap_or(greedy);
                    (best, false, bound)
                }
            }
        };
        let mut whole = selection.to_vec();
        whole.extend(extra.iter().copied());
        Ok(CoverageOutcome {
            bound: selection.len() as f64 + bound,
            selection: whole,
            extra,
            optimal,
            solver_calls: calls,
        })
    }

    /// This problem with the coverage rows as covering rows (need 1): its selections meet
    /// every coverage row without extra views.
    pub(super) fn with_coverage_rows(&self) -> CoveringProblem {
        let mut whole = self.clone();
        whole.rows.extend(self.cover_rows.iter().cloned());
        whole
    }

    /// A selection of at most `size` views that meets the covering rows, the distance rule and
    /// every coverage row by itself (no extra views), searched from `start`, then shrunk
    /// towards `floor` (a lower bound on the covering views): `None` when the search finds
    /// none.
    pub(super) fn joint_search(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        start: &[usize],
        size: usize,
        floor: usize,
        seed: u64,
    ) -> Option<Vec<usize>> {
        let t = Instant::now();
        let whole = self.with_coverage_rows();
        let found = super::LocalSearch::new(&whole, beta, &forced.0, &forced.1, seed)
            .repair(start, size)
            .map(|found| {
                super::LocalSearch::new(&whole, beta, &forced.0, &forced.1, seed + 1).minimise(
                    &found,
                    floor,
                    super::JOINT_SEARCH_MOVES,
                )
            })
            .filter(|found| whole.is_feasible(found, beta));
        tracing::debug!(
            ms = t.elapsed().as_secs_f64() * 1e3,
            from = size + 1,
            to = found.as_ref().map(Vec::len),
            "joint local search"
        );
        found
    }

    /// Covering views `x` of `size` views whose unmet coverage rows need fewer extra views than
    /// `start`'s: a local search over the covering and coverage rows together holding `size`
    /// views, where every state that meets all covering rows is scored by its views plus a
    /// greedy cover of the coverage rows it leaves unmet, until a total of `floor` (a lower
    /// bound). Returns the best such `x` whose greedy total is below `total`.
    pub(super) fn joint_start_search(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        start: &[usize],
        total: usize,
        floor: usize,
        seed: u64,
    ) -> Option<Vec<usize>> {
        let t = Instant::now();
        let whole = self.with_coverage_rows();
        let first_soft = self.rows.len();
        let mut best: Option<(usize, Vec<usize>)> = None;
        let mut scored = 0usize;
        // More covering views can leave fewer rows to extra views: every size below the total.
        for size in start.len()..total.min(start.len() + super::JOINT_START_SIZES) {
            if best.as_ref().is_some_and(|b| b.0 <= floor) {
                break;
            }
            let mut fewest_unmet = usize::MAX;
            let mut search = super::LocalSearch::new(&whole, beta, &forced.0, &forced.1, seed);
            let mut start = start.to_vec();
            // The start's views and the best views of what it leaves unmet, up to `size`.
            let extra = greedy_cover(
                self.n_views,
                self.words,
                &without_dominated(self.holes(&start)),
            );
            start.extend(extra.iter().take(size - start.len()));
            search.explore(
                &start,
                size,
                super::JOINT_START_MOVES,
                first_soft,
                |members, unmet| {
                    if unmet.len() > fewest_unmet {
                        return true;
                    }
                    fewest_unmet = unmet.len();
                    scored += 1;
                    let rows: Vec<CoverRow> =
                        unmet.iter().map(|&r| whole.rows[r].clone()).collect();
                    let extra =
                        greedy_cover(self.n_views, self.words, &without_dominated(rows)).len();
                    let score = members.len() + extra;
                    if score < best.as_ref().map_or(total, |b| b.0) {
                        best = Some((score, members.to_vec()));
                    }
                    score > floor
                },
            );
        }
        tracing::debug!(
            ms = t.elapsed().as_secs_f64() * 1e3,
            from = total,
            to = best.as_ref().map(|b| b.0),
            scored,
            "joint start search"
        );
        best.map(|(_, x)| x).filter(|x| self.is_feasible(x, beta))
    }
}

/// Greedy set cover of `rows` (need 1 each): the view meeting most open rows, lowest index on
/// ties, then views no row needs are dropped.
fn greedy_cover(n: usize, words: usize, rows: &[CoverRow]) -> Vec<usize> {
    let mut open: Vec<bool> = vec![true; rows.len()];
    let mut chosen = Vec::new();
    while open.iter().any(|&o| o) {
        let mut count = vec![0usize; n];
        for (r, row) in rows.iter().enumerate() {
            if open[r] {
                for v in ones(&row.views) {
                    count[v] += 1;
                }
            }
        }
        let Some((v, _)) = count
            .iter()
            .enumerate()
            .filter(|(_, &c)| c > 0)
            .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)))
        else {
            break;
        };
        chosen.push(v);
        for (r, row) in rows.iter().enumerate() {
            if bit(&row.views, v) {
                open[r] = false;
            }
        }
    }
    // Drop views every row they meet can spare, latest pick first.
    let mut i = chosen.len();
    while i > 0 {
        i -= 1;
        let without: Vec<usize> = chosen
            .iter()
            .enumerate()
            .filter(|&(j, _)| j != i)
            .map(|(_, &v)| v)
            .collect();
        let bits = from_views(words, &without);
        if rows.iter().all(|r| hits(r, &bits)) {
            chosen = without;
        }
    }
    debug_assert!(rows.iter().all(|r| popcount(&r.views) > 0));
    chosen
}

#[cfg(test)]
#[path = "coverage_tests.rs"]
mod tests;
