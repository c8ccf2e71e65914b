//! The joint rule's minimisation at β*: `min Σx + Σy` over the covering views `x` and the extra
//! views `y` (coverage rows only), proven minimal by HiGHS from the joint searches' start
//! ([`super::coverage`]): the joint LP relaxation, a first solve over part of the rows, and the
//! whole model only where that first solve finds a selection.

use std::time::{Duration, Instant};

use super::bits::from_views;
use super::coverage::{hits, seen_by, CoverageOutcome};
use super::linear::{count_floor, LinearModel};
use super::{bit, ones, popcount, set_bit, CoverRow, CoveringError, CoveringProblem, HighsOutcome};

/// The joint proof's first solve keeps the covering rows that the start meets with at most this
/// many views to spare ([`CoveringProblem::joint_proof`]).
const KEPT_SLACK: u32 = 1;

/// Duals of the joint LP relaxation above this count as nonzero.
const DUAL_TOLERANCE: f64 = 1e-9;

impl CoveringProblem {
    /// The joint minimisation at `beta`: `min Σx + Σy` over the covering model's views `x`
    /// (distance rule, ⌈αC(p)⌉ rows) and extra views `y` (coverage rows only), from `start`
    /// (a sequential answer: `x` = `start.selection` minus `start.extra`). With `Σx + Σy ≤ k − 1`
    /// an infeasible model proves `start` minimal. `x_floor` is a lower bound on the covering
    /// views alone (their proven optimum, where known): the row `Σx ≥ x_floor` tightens the
    /// relaxation.
    pub(super) fn solve_joint(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        start: CoverageOutcome,
        x_floor: usize,
        time_limit: f64,
        seed: u64,
    ) -> Result<CoverageOutcome, CoveringError> {
        let n = self.n_views;
        let k = start.selection.len();
        // A count of views that no selection can undercut needs no solve: the covering views
        // alone need `x_floor`, so no extra view on top of that many is minimal.
        if (start.extra.is_empty() && k <= x_floor) || k == 0 {
            return Ok(start);
        }
        // Fewer views in all than `x_floor + 1` means the covering views alone, `k − 1` of
        // them, meeting every coverage row too: the covering model with those rows added
        // decides it without the extra views' columns (`y_index` is then empty).
        let reduced = k - 1 <= x_floor;
        let t = Instant::now();
        let (outcome, y_index, calls, start) = if reduced {
            let (outcome, calls) = self.reduced_proof(beta, forced, &start, time_limit)?;
            (outcome, Vec::new(), calls, start)
        } else {
            self.joint_proof(beta, forced, start, x_floor, time_limit, seed)?
        };
        tracing::debug!(
            ms = t.elapsed().as_secs_f64() * 1e3,
            k,
            reduced,
            calls,
            "joint proof"
        );
        let read = |cols: &[usize]| -> (Vec<usize>, Vec<usize>) {
            let mut sel = Vec::new();
            let mut extra = Vec::new();
            for &c in cols {
                if c < n {
                    sel.push(c);
                } else if let Some(v) = y_index.iter().position(|&i| i == c) {
                    extra.push(v);
                }
            }
            // A view chosen as both counts once (the model never prefers that: it costs two).
            extra.retain(|v| !sel.contains(v));
            sel.extend(extra.iter().copied());
            (sel, extra)
        };
        let start = CoverageOutcome {
            solver_calls: start.solver_calls + calls - 1,
            ..start
        };
        Ok(joint_result(start, outcome, read, beta, time_limit))
    }

    /// The joint proof that no selection beats `start`. The joint LP relaxation bounds the
    /// total from below; the joint start search ([`Self::joint_start_search`], stopping at that
    /// bound) looks for a smaller start; a start at the bound is minimal without a MIP. Then
    /// HiGHS solves the joint model over part of the covering rows: those the start meets with
    /// at most [`KEPT_SLACK`] views to spare and those with a nonzero dual in the relaxation (so
    /// its relaxation has the same bound), stopped at its first selection within the cap. No
    /// such selection proves the start minimal; otherwise the whole model decides, from that
    /// selection as incumbent where it meets every row. Every solve and search is
    /// deterministic. Returns the outcome for the returned start's count, the column of each
    /// view's `y`, the HiGHS solves and the start.
    fn joint_proof(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        start: CoverageOutcome,
        x_floor: usize,
        time_limit: f64,
        seed: u64,
    ) -> Result<(HighsOutcome, Vec<usize>, usize, CoverageOutcome), CoveringError> {
        // One safety net for the whole proof: each solve gets what is left of it.
        let deadline = Instant::now() + Duration::from_secs_f64(time_limit.max(0.0));
        let left = || seconds_left(deadline);
        let rows = self.residual_rows(forced);
        let k = start.selection.len();
        // The whole model, built once: its relaxation now, the model itself where the round
        // below does not decide.
        let (whole, y_index) = self.joint_model(beta, forced, k, x_floor, &rows);
        let first_k = k;
        let Some(lp) = whole.solve_relaxation()? else {
            // No selection within the cap at all.
            return Ok((HighsOutcome::Infeasible, y_index, 1, start));
        };
        // Below the cap `k − 1`, which is one of the model's rows.
        let lp_floor = count_floor(lp.columns.iter().sum());
        let mut start = start;
        let covering = start.covering_views();
        if let Some(x) = self.joint_start_search(beta, forced, &covering, k, lp_floor, seed) {
            let other = self.cover_holes(&x, left())?;
            if other.selection.len() < start.selection.len() {
                start = CoverageOutcome {
                    solver_calls: start.solver_calls + other.solver_calls,
                    optimal: false,
                    bound: start.bound,
                    ..other
                };
            }
        }
        let k = start.selection.len();
        if k <= lp_floor {
            return Ok((HighsOutcome::Infeasible, y_index, 1, start));
        }
        let subset = proof_rows(self.words, &rows, &lp.row_duals, &start.covering_views());
        let (part, _) = self.joint_model(beta, forced, k, x_floor, &subset);
        let incumbent = match self.solve_part(&part, subset.len(), &rows, k - 1, left(), "joint")? {
            PartOutcome::Decided(outcome) => return Ok((outcome, y_index, 1, start)),
            PartOutcome::Undecided(incumbent) => incumbent,
        };
        // The cap goes below the start, which the search may have made smaller.
        let whole = if k < first_k {
            self.joint_model(beta, forced, k, x_floor, &rows).0
        } else {
            whole
        };
        let goal = super::MipGoal::Proof { cap: k - 1 };
        let outcome = super::run_mip(&whole, &incumbent, left(), goal)?;
        Ok((outcome, y_index, 2, start))
    }

    /// The proof that no `k − 1` covering views (`k` = `start`'s count) meet the covering and
    /// coverage rows together (where the covering views alone need `k − 1`, no extra view can
    /// be part of a smaller selection), in the joint proof's two steps: HiGHS first decides the
    /// model over part of the rows ([`proof_rows`], from the relaxation's duals), stopped at its
    /// first selection within the cap. No such selection proves `start` minimal; otherwise the
    /// whole model decides, from that selection as incumbent where it meets every row. Returns
    /// the outcome and the HiGHS solves.
    fn reduced_proof(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        start: &CoverageOutcome,
        time_limit: f64,
    ) -> Result<(HighsOutcome, usize), CoveringError> {
        let deadline = Instant::now() + Duration::from_secs_f64(time_limit.max(0.0));
        let left = || seconds_left(deadline);
        let k = start.selection.len();
        let whole = self.with_coverage_rows();
        let rows = whole.residual_rows(forced);
        let model = whole.model_with_rows(beta, forced, true, 1.0, Some(k - 1), &rows);
        // The cap is one of the model's rows: a relaxation above it is infeasible.
        let Some(lp) = model.solve_relaxation()? else {
            return Ok((HighsOutcome::Infeasible, 1));
        };
        let subset = proof_rows(self.words, &rows, &lp.row_duals, &start.selection);
        let part = whole.model_with_rows(beta, forced, true, 1.0, Some(k - 1), &subset);
        let incumbent =
            match self.solve_part(&part, subset.len(), &rows, k - 1, left(), "reduced")? {
                PartOutcome::Decided(outcome) => return Ok((outcome, 1)),
                PartOutcome::Undecided(incumbent) => incumbent,
            };
        let goal = super::MipGoal::Proof { cap: k - 1 };
        Ok((super::run_mip(&model, &incumbent, left(), goal)?, 2))
    }

    /// A proof's first solve: HiGHS on `part`, the model over `kept` of `rows`, stopped at its
    /// first selection within `cap` (`proof` names the proof in the log).
    fn solve_part(
        &self,
        part: &LinearModel,
        kept: usize,
        rows: &[CoverRow],
        cap: usize,
        time_limit: f64,
        proof: &str,
    ) -> Result<PartOutcome, CoveringError> {
        let t = Instant::now();
        let outcome = super::run_mip(part, &[], time_limit, super::MipGoal::Refute { cap })?;
        tracing::debug!(
            ms = t.elapsed().as_secs_f64() * 1e3,
            k = cap + 1,
            kept,
            of = rows.len(),
            decided = matches!(outcome, HighsOutcome::Infeasible),
            proof,
            "proof over part of the rows"
        );
        Ok(match outcome {
            HighsOutcome::Solved(cols) if self.meets_rows(&cols, rows) => {
                PartOutcome::Undecided(cols)
            }
            HighsOutcome::Solved(_) => PartOutcome::Undecided(Vec::new()),
            HighsOutcome::TimeLimit { selection, bound } => {
                // The smaller model's bound holds for the whole one; its selection only where
                // it meets every row.
                let selection = selection.filter(|cols| self.meets_rows(cols, rows));
                PartOutcome::Decided(HighsOutcome::TimeLimit { selection, bound })
            }
            HighsOutcome::Infeasible => PartOutcome::Decided(HighsOutcome::Infeasible),
        })
    }

    /// Whether a joint selection's covering views (its columns below `n_views`) meet `rows`.
    fn meets_rows(&self, cols: &[usize], rows: &[CoverRow]) -> bool {
        let x: Vec<usize> = cols.iter().copied().filter(|&c| c < self.n_views).collect();
        let bits = from_views(self.words, &x);
        rows.iter().all(|r| seen_by(r, &bits) >= r.need)
    }

    /// The joint model with `Σx + Σy ≤ k − 1` and `Σx ≥ x_floor` (its columns: `x` in view
    /// order, then the `y`s) and the column of each view's `y` (`usize::MAX`: none).
    fn joint_model(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        k: usize,
        x_floor: usize,
        rows: &[CoverRow],
    ) -> (LinearModel, Vec<usize>) {
        let n = self.n_views;
        let (on, _) = forced;
        let mut model = self.model_with_rows(beta, forced, true, 1.0, None, rows);
        let open: Vec<&CoverRow> = self.cover_rows.iter().filter(|r| !hits(r, on)).collect();
        let columns = self.extra_view_columns(beta, forced, &open);
        // The y columns follow the x columns (column v is view v's x), in view order.
        let y: Vec<Option<usize>> = columns
            .iter()
            .map(|c| c.as_ref().map(|_| model.add_column(1.0, 0.0, 1.0, true)))
            .collect();
        tracing::debug!(
            extra_columns = y.iter().flatten().count(),
            rows = open.len(),
            "joint model"
        );
        // An extra view that conflicts with no selected covering view could be a covering view
        // instead (the distance rule allows it, and it only helps the ⌈αC(p)⌉ rows), so some
        // minimal selection has every extra view next to a selected covering view:
        // `y_v ≤ Σ_{u conflicting with v} x_u`. This removes the twin selections that differ
        // only in which of the two columns holds such a view (and tightens the relaxation).
        for (yv, next_to) in y.iter().zip(&columns) {
            if let (Some(yv), Some(next_to)) = (*yv, next_to) {
                if !next_to.is_empty() {
                    let terms =
                        std::iter::once((yv, 1.0)).chain(next_to.iter().map(|&u| (u, -1.0)));
                    model.add_row(f64::NEG_INFINITY, 0.0, terms);
                }
            }
        }
        for r in open {
            let terms = ones(&r.views)
                .flat_map(|v| std::iter::once(v).chain(y[v]))
                .map(|c| (c, 1.0));
            model.add_row(1.0, f64::INFINITY, terms);
        }
        let all = (0..n).chain(y.iter().flatten().copied()).map(|c| (c, 1.0));
        model.add_row(f64::NEG_INFINITY, (k - 1) as f64, all);
        model.add_row(x_floor as f64, f64::INFINITY, (0..n).map(|c| (c, 1.0)));
        // The cap is one below the start's count, so the start is no warm start.
        let y_index = y.iter().map(|c| c.unwrap_or(usize::MAX)).collect();
        (model, y_index)
    }

    /// The joint model's extra-view columns: for each view that gets one, the selectable views
    /// it conflicts with, which its row `y_v ≤ Σ x_u` sums (empty: no row, for a view forced off,
    /// which cannot be a covering view, and one next to a view forced on). Some minimal selection
    /// uses no other extra view: one that meets no `open` row is of no use; one whose open rows
    /// another candidate's include (the lowest index among equals) can be replaced by that one;
    /// and one not forced off that conflicts with no selectable view could be a covering view.
    fn extra_view_columns(
        &self,
        beta: f64,
        (on, off): &(Vec<u64>, Vec<u64>),
        open: &[&CoverRow],
    ) -> Vec<Option<Vec<usize>>> {
        let n = self.n_views;
        let row_words = open.len().div_ceil(64);
        let candidate: Vec<bool> = (0..n).map(|v| self.allowed[v] && !bit(on, v)).collect();
        // Each candidate's open rows, as a bit row over `open`.
        let meets: Vec<Vec<u64>> = (0..n)
            .map(|v| {
                let mut set = vec![0u64; row_words];
                if candidate[v] {
                    for (i, r) in open.iter().enumerate() {
                        if bit(&r.views, v) {
                            set_bit(&mut set, i);
                        }
                    }
                }
                set
            })
            .collect();
        let within = |a: &[u64], b: &[u64]| a.iter().zip(b).all(|(p, q)| p & !q == 0);
        (0..n)
            .map(|v| {
                let dominated = (0..n).any(|w| {
                    w != v
                        && candidate[w]
                        && within(&meets[v], &meets[w])
                        && (w < v || !within(&meets[w], &meets[v]))
                });
                if !candidate[v] || popcount(&meets[v]) == 0 || dominated {
                    return None;
                }
                if bit(off, v) {
                    return Some(Vec::new());
                }
                let next_to: Vec<usize> = (0..n)
                    .filter(|&u| !bit(off, u) && self.conflict(v, u, beta))
                    .collect();
                if next_to.is_empty() {
                    None
                } else if next_to.iter().any(|&u| bit(on, u)) {
                    Some(Vec::new())
                } else {
                    Some(next_to)
                }
            })
            .collect()
    }
}

/// What a proof's first solve, over part of the rows, leaves.
enum PartOutcome {
    /// The proof's outcome: no selection within the cap (the start is minimal), or a time limit.
    Decided(HighsOutcome),
    /// The whole model decides, from this selection (one that meets every row; empty: none) as
    /// its incumbent.
    Undecided(Vec<usize>),
}

/// Seconds left until `deadline`, at least a millisecond (so a solve still starts and reports
/// its time limit).
fn seconds_left(deadline: Instant) -> f64 {
    deadline
        .saturating_duration_since(Instant::now())
        .as_secs_f64()
        .max(0.001)
}

/// The rows a proof's first solve keeps (in their order): those that `start`'s covering views
/// meet with at most [`KEPT_SLACK`] views to spare, and those with a nonzero dual in the
/// relaxation (`duals`: the covering rows' come first, in their order), so the smaller model's
/// relaxation has the same bound.
fn proof_rows(words: usize, rows: &[CoverRow], duals: &[f64], start: &[usize]) -> Vec<CoverRow> {
    let start_bits = from_views(words, start);
    rows.iter()
        .zip(duals)
        .filter(|(r, dual)| {
            seen_by(r, &start_bits) <= r.need + KEPT_SLACK || dual.abs() > DUAL_TOLERANCE
        })
        .map(|(r, _)| r.clone())
        .collect()
}

/// The joint minimisation's answer from its HiGHS outcome: infeasible under the cap proves
/// `start` minimal; a solution (its columns read by `read` as selection and extra views) is the
/// smaller optimum; a time limit keeps the better of the two with the gap.
fn joint_result(
    start: CoverageOutcome,
    outcome: HighsOutcome,
    read: impl Fn(&[usize]) -> (Vec<usize>, Vec<usize>),
    beta: f64,
    time_limit: f64,
) -> CoverageOutcome {
    let k = start.selection.len();
    let solver_calls = start.solver_calls + 1;
    match outcome {
        HighsOutcome::Infeasible => CoverageOutcome {
            optimal: true,
            bound: k as f64,
            solver_calls,
            ..start
        },
        HighsOutcome::Solved(cols) => {
            let (selection, extra) = read(&cols);
            CoverageOutcome {
                bound: selection.len() as f64,
                selection,
                extra,
                optimal: true,
                solver_calls,
            }
        }
        HighsOutcome::TimeLimit { selection, bound } => {
            tracing::warn!(
                beta,
                views = k,
                time_limit_s = time_limit,
                "covering: the joint proof hit the time limit; the selection has a gap"
            );
            match selection {
                Some(cols) if cols.len() < k => {
                    let (selection, extra) = read(&cols);
                    CoverageOutcome {
                        selection,
                        extra,
                        optimal: false,
                        bound,
                        solver_calls,
                    }
                }
                _ => CoverageOutcome {
                    optimal: false,
                    bound,
                    solver_calls,
                    ..start
                },
            }
        }
    }
}
