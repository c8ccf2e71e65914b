//! The covering model in HiGHS: clique inequalities of the conflict graph, the MIP and LP
//! relaxation at one β, and the solver settings (deterministic; proofs without primal
//! heuristics).

use std::time::Instant;

use highs::{HighsModelStatus, Sense};

use super::linear::LinearModel;
use super::{bit, ones, CoverRow, CoveringError, CoveringProblem};

impl CoveringProblem {
    /// Greedy clique cover of the conflict graph's edges among views not forced off.
    pub(super) fn conflict_cliques(&self, beta: f64, off: &[u64]) -> Vec<Vec<usize>> {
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

    /// The model at `beta`: covering rows over views not forced off, the distance rule as
    /// clique inequalities, and optionally `Σx ≤ cap`.
    pub(super) fn model(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        integer: bool,
        cost: f64,
        cap: Option<usize>,
    ) -> LinearModel {
        let rows = self.residual_rows(forced);
        self.model_with_rows(beta, forced, integer, cost, cap, &rows)
    }

    /// [`Self::model`] over the given covering rows (the residual rows after the fixings, or
    /// some of them), first and in their order; column `v` is view `v`'s, for callers that
    /// add columns and rows of their own.
    pub(super) fn model_with_rows(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        integer: bool,
        cost: f64,
        cap: Option<usize>,
        rows: &[CoverRow],
    ) -> LinearModel {
        let (on, off) = forced;
        let mut model = LinearModel::default();
        for v in 0..self.n_views {
            let (lower, upper) = if bit(on, v) {
                (1.0, 1.0)
            } else if bit(off, v) {
                (0.0, 0.0)
            } else {
                (0.0, 1.0)
            };
            model.add_column(cost, lower, upper, integer);
        }
        for r in rows {
            model.add_row(
                f64::from(r.need),
                f64::INFINITY,
                ones(&r.views).map(|v| (v, 1.0)),
            );
        }
        for clique in self.conflict_cliques(beta, off) {
            model.add_row(f64::NEG_INFINITY, 1.0, clique.iter().map(|&v| (v, 1.0)));
        }
        if let Some(cap) = cap {
            model.add_row(
                f64::NEG_INFINITY,
                cap as f64,
                (0..self.n_views).map(|v| (v, 1.0)),
            );
        }
        model
    }

    /// LP relaxation at `beta` minimising Σx: the fractional solution, or `None` when even the
    /// relaxation is infeasible (which proves the β infeasible).
    pub(super) fn solve_lp(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
    ) -> Result<Option<Vec<f64>>, CoveringError> {
        let model = self.model(beta, forced, false, 1.0, None);
        Ok(model.solve_relaxation()?.map(|lp| lp.columns))
    }

    /// Solves the model at `beta` with HiGHS: without `cap`, a pure feasibility search; with
    /// it, the minimisation of Σx under `Σx ≤ cap` as a proof (a cap one below the best known
    /// count, so a warm start would violate it and is not given).
    pub(super) fn solve_highs(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        cap: Option<usize>,
        time_limit: f64,
    ) -> Result<HighsOutcome, CoveringError> {
        let (cost, goal) = match cap {
            Some(cap) => (1.0, MipGoal::Proof { cap }),
            None => (0.0, MipGoal::Search),
        };
        let model = self.model(beta, forced, true, cost, cap);
        let t_solve = Instant::now();
        let outcome = run_mip(&model, &[], time_limit, goal)?;
        tracing::debug!(
            beta,
            ?cap,
            ms = t_solve.elapsed().as_secs_f64() * 1e3,
            "HiGHS"
        );
        Ok(outcome)
    }
}

/// The covering stage's HiGHS settings: exact gaps, one thread, a fixed seed (so a solve is
/// deterministic: the time limit is only a safety net), no feasibility jump, no presolve.
pub(super) fn set_mip_options(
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
    if let MipGoal::Proof { cap } | MipGoal::Refute { cap } = goal {
        // The cap is a row, so HiGHS has no incumbent and hence no cutoff: no reduced-cost
        // fixing, no objective propagation. Give it the cutoff it would set itself after
        // finding `cap + 1` views (`cap` plus its feasibility tolerance, so a selection of
        // exactly `cap` views is still found).
        model
            .try_set_option("objective_bound", cap as f64 + CUTOFF_TOLERANCE)
            .map_err(|e| CoveringError::Solver(format!("objective_bound: {e:?}")))?;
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
    if let MipGoal::Refute { .. } = goal {
        model
            .try_set_option("mip_max_improving_sols", 1)
            .map_err(|e| CoveringError::Solver(format!("mip_max_improving_sols: {e:?}")))?;
    }
    // Branch on pseudocosts from the first node instead of strong branching each candidate
    // until its pseudocost is reliable: in the proofs the strong-branching LPs were most of the
    // tree's work, and a search is called where the local search found nothing, so it is
    // mostly a proof of infeasibility too (README, covering stage).
    let _ = model.try_set_option("mip_pscost_minreliable", 0);
    // A small cut pool: above this many cuts the pool ages its cuts out sooner and the tableau
    // separator (most of the separation work here) adds none, so each node's LPs and
    // separation stay cheap (README, covering stage).
    model
        .try_set_option("mip_pool_soft_limit", CUT_POOL)
        .map_err(|e| CoveringError::Solver(format!("mip_pool_soft_limit: {e:?}")))?;
    Ok(())
}

/// The cut pool's soft limit (HiGHS's default: 10 000).
const CUT_POOL: i32 = 50;

/// HiGHS's MIP feasibility tolerance (its default `mip_feasibility_tolerance`), which it adds
/// to an integral objective's cutoff.
const CUTOFF_TOLERANCE: f64 = 1e-6;

/// What a HiGHS call is for: `Search` finds a feasible selection (β probes, small covers),
/// `Proof` shows that nothing beats a known selection: the model's objective counts views, has
/// the row `objective ≤ cap` (one view fewer than the best known), and the solve looks for a
/// selection within it. `Refute` is `Proof` stopped at its first selection within the cap (not
/// necessarily the smallest): a proof over some of the rows, whose selection is then checked
/// against the others.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum MipGoal {
    Search,
    Proof { cap: usize },
    Refute { cap: usize },
}

pub(super) enum HighsOutcome {
    /// Optimal (for `Refute`: the first selection within the cap); the columns at 1.
    Solved(Vec<usize>),
    Infeasible,
    TimeLimit {
        selection: Option<Vec<usize>>,
        bound: f64,
    },
}

/// Solves a MIP with the covering stage's HiGHS settings, `start` (columns at 1, none: no warm
/// start) as warm start.
pub(super) fn run_mip(
    linear: &LinearModel,
    start: &[usize],
    time_limit: f64,
    goal: MipGoal,
) -> Result<HighsOutcome, CoveringError> {
    let columns = linear.n_columns();
    let mut model = linear.problem().optimise(Sense::Minimise);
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
    let feasible = solved.primal_solution_status() == highs::HighsSolutionStatus::Feasible;
    Ok(match solved.status() {
        HighsModelStatus::Optimal => HighsOutcome::Solved(ones(&solved)),
        HighsModelStatus::ReachedSolutionLimit
            if feasible && matches!(goal, MipGoal::Refute { .. }) =>
        {
            HighsOutcome::Solved(ones(&solved))
        }
        HighsModelStatus::Infeasible => HighsOutcome::Infeasible,
        HighsModelStatus::ReachedTimeLimit => {
            HighsOutcome::TimeLimit {
                selection: feasible.then(|| ones(&solved)),
                // Only a finite bound says something (a stop leaves open nodes below the
                // cutoff); anything else is read as no bound at all.
                bound: solved
                    .double_info_value(c"mip_dual_bound")
                    .ok()
                    .filter(|b| b.is_finite())
                    .unwrap_or(0.0),
            }
        }
        other => {
            return Err(CoveringError::Solver(format!(
                "unexpected status {other:?}"
            )))
        }
    })
}
