//! A linear model kept in our own rows, handed to HiGHS whole (the MIPs) or row by row (LP
//! relaxations by row generation).
//!
//! The covering models have many more rows than columns (hundreds of covering and clique rows
//! over 144 views) and only a few of them bind at the relaxation's optimum, so the simplex
//! works on a basis of every row for little. The relaxation is therefore solved over the most
//! violated rows first, adding the rows the solution violates and solving again from the
//! previous basis until it meets every row: the optimum is then the whole model's (a
//! relaxation of it that is feasible for it).

use highs::{HighsModelStatus, RowProblem, Sense};

use super::CoveringError;

/// Rows added per round of the row generation: the most violated ones.
const ROWS_PER_ROUND: usize = 24;

/// A row counts as violated beyond this (HiGHS's default primal feasibility tolerance, which
/// the rows inside the model are solved to).
const FEASIBILITY_TOLERANCE: f64 = 1e-7;

/// Columns and rows in the order HiGHS receives them.
#[derive(Clone, Debug, Default)]
pub(super) struct LinearModel {
    columns: Vec<Column>,
    rows: Vec<Row>,
}

#[derive(Clone, Debug)]
struct Column {
    cost: f64,
    lower: f64,
    upper: f64,
    integer: bool,
}

#[derive(Clone, Debug)]
struct Row {
    lower: f64,
    upper: f64,
    terms: Vec<(usize, f64)>,
}

impl Row {
    /// The row's terms on HiGHS's columns `cols`.
    fn terms_in(&self, cols: &[highs::Col]) -> Vec<(highs::Col, f64)> {
        self.terms.iter().map(|&(c, a)| (cols[c], a)).collect()
    }

    /// How far `x` is outside the row's bounds, over the norm of its coefficients (the
    /// distance of `x` to the row's half-space); zero inside (within the tolerance).
    fn violation(&self, x: &[f64]) -> f64 {
        let activity: f64 = self.terms.iter().map(|&(c, a)| a * x[c]).sum();
        let outside = (self.lower - activity).max(activity - self.upper);
        if outside <= FEASIBILITY_TOLERANCE {
            return 0.0;
        }
        let norm = self.terms.iter().map(|&(_, a)| a * a).sum::<f64>().sqrt();
        outside / norm.max(f64::MIN_POSITIVE)
    }
}

/// The LP relaxation's optimum.
pub(super) struct Relaxation {
    /// Column values.
    pub columns: Vec<f64>,
    /// Each row's dual value, in the model's row order (zero for rows the row generation never
    /// needed: they do not bind).
    pub row_duals: Vec<f64>,
}

/// The fewest views an integral selection can have when a solver bounds its count from below
/// by `bound` (a relaxation's objective, a MIP's dual bound): `bound` rounded up, less a
/// tolerance for the solver's rounding.
pub(super) fn count_floor(bound: f64) -> usize {
    (bound - 1e-6).ceil().max(0.0) as usize
}

impl LinearModel {
    /// Adds a column with `cost` and bounds `[lower, upper]`; returns its index.
    pub fn add_column(&mut self, cost: f64, lower: f64, upper: f64, integer: bool) -> usize {
        self.columns.push(Column {
            cost,
            lower,
            upper,
            integer,
        });
        self.columns.len() - 1
    }

    /// Adds the row `lower ≤ Σ a·x_c ≤ upper` over `terms` `(c, a)` (infinite bounds: none).
    pub fn add_row(
        &mut self,
        lower: f64,
        upper: f64,
        terms: impl IntoIterator<Item = (usize, f64)>,
    ) {
        self.rows.push(Row {
            lower,
            upper,
            terms: terms.into_iter().collect(),
        });
    }

    /// Number of columns.
    pub fn n_columns(&self) -> usize {
        self.columns.len()
    }

    /// The whole model as a HiGHS problem, columns and rows in their order.
    pub fn problem(&self) -> RowProblem {
        self.row_problem(false, &self.rows).0
    }

    /// A HiGHS problem with every column (integrality dropped where `relaxed`) and `rows`, and
    /// its columns.
    fn row_problem<'r>(
        &self,
        relaxed: bool,
        rows: impl IntoIterator<Item = &'r Row>,
    ) -> (RowProblem, Vec<highs::Col>) {
        let mut pb = RowProblem::default();
        let cols: Vec<highs::Col> = self
            .columns
            .iter()
            .map(|c| {
                if c.integer && !relaxed {
                    pb.add_integer_column(c.cost, c.lower..=c.upper)
                } else {
                    pb.add_column(c.cost, c.lower..=c.upper)
                }
            })
            .collect();
        for r in rows {
            pb.add_row(r.lower..=r.upper, r.terms_in(&cols));
        }
        (pb, cols)
    }

    /// The LP relaxation (integrality dropped), minimised by row generation: `None` when it is
    /// infeasible. Deterministic: the rows enter in the same order on every run.
    pub fn solve_relaxation(&self) -> Result<Option<Relaxation>, CoveringError> {
        // Without rows the optimum has every column at its cheaper bound.
        let start: Vec<f64> = self
            .columns
            .iter()
            .map(|c| if c.cost < 0.0 { c.upper } else { c.lower })
            .collect();
        let mut inside = vec![false; self.rows.len()];
        // The model's rows, in the order they entered: indices into `self.rows`.
        let mut entered = self.most_violated(&start, &mut inside);
        let (pb, cols) = self.row_problem(true, entered.iter().map(|&r| &self.rows[r]));
        let mut model = pb.optimise(Sense::Minimise);
        let _ = model.try_set_option("threads", 1);
        // Presolve finds little in these models and costs more than it saves (README, covering
        // stage).
        let _ = model.try_set_option("presolve", "off");
        loop {
            let solved = model
                .try_solve()
                .map_err(|e| CoveringError::Solver(format!("{e:?}")))?;
            match solved.status() {
                HighsModelStatus::Optimal => {}
                // Some of the rows already admit no solution, so all of them admit none.
                HighsModelStatus::Infeasible => return Ok(None),
                other => {
                    return Err(CoveringError::Solver(format!(
                        "LP relaxation: unexpected status {other:?}"
                    )))
                }
            }
            let solution = solved.get_solution();
            let more = self.most_violated(solution.columns(), &mut inside);
            if more.is_empty() {
                let mut row_duals = vec![0.0; self.rows.len()];
                for (&r, &dual) in entered.iter().zip(solution.dual_rows()) {
                    row_duals[r] = dual;
                }
                return Ok(Some(Relaxation {
                    columns: solution.columns().to_vec(),
                    row_duals,
                }));
            }
            // Solved again from this basis: the new rows' slacks enter it.
            model = highs::Model::from(solved);
            for r in more {
                let row = &self.rows[r];
                model
                    .try_add_row(row.lower..=row.upper, row.terms_in(&cols))
                    .map_err(|e| CoveringError::Solver(format!("adding a row: {e:?}")))?;
                entered.push(r);
            }
        }
    }

    /// The rows not yet `inside` that `x` violates most (at most [`ROWS_PER_ROUND`], the
    /// largest distance first, ties by index), marked inside.
    fn most_violated(&self, x: &[f64], inside: &mut [bool]) -> Vec<usize> {
        let mut violated: Vec<(f64, usize)> = self
            .rows
            .iter()
            .enumerate()
            .filter(|&(r, _)| !inside[r])
            .filter_map(|(r, row)| {
                let v = row.violation(x);
                (v > 0.0).then_some((v, r))
            })
            .collect();
        violated.sort_unstable_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        violated.truncate(ROWS_PER_ROUND);
        let rows: Vec<usize> = violated.into_iter().map(|(_, r)| r).collect();
        for &r in &rows {
            inside[r] = true;
        }
        rows
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Random covering LPs (rows `Σ x ≥ need`, clique rows `Σ x ≤ 1`, some columns fixed): the
    /// row generation reaches the whole relaxation's objective, its solution meets every row,
    /// and it agrees on infeasibility.
    #[test]
    fn row_generation_reaches_the_whole_relaxations_optimum() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut infeasible = 0;
        for _ in 0..40 {
            let n = rng.random_range(10..60);
            let mut m = LinearModel::default();
            for _ in 0..n {
                let (lo, hi) = match rng.random_range(0..10) {
                    0 => (1.0, 1.0),
                    1 => (0.0, 0.0),
                    _ => (0.0, 1.0),
                };
                m.add_column(1.0, lo, hi, true);
            }
            for _ in 0..rng.random_range(20..200) {
                let terms: Vec<(usize, f64)> = (0..n)
                    .filter(|_| rng.random_bool(0.2))
                    .map(|c| (c, 1.0))
                    .collect();
                if terms.is_empty() {
                    continue;
                }
                let need = rng.random_range(1..=terms.len().min(4)) as f64;
                m.add_row(need, f64::INFINITY, terms);
            }
            for _ in 0..rng.random_range(0..30) {
                let a = rng.random_range(0..n);
                let b = rng.random_range(0..n);
                if a != b {
                    m.add_row(f64::NEG_INFINITY, 1.0, [(a, 1.0), (b, 1.0)]);
                }
            }
            let whole = {
                let mut model = m.problem().optimise(Sense::Minimise);
                // As every covering solve: HiGHS's thread pool is per process, set by the first
                // solve.
                let _ = model.try_set_option("threads", 1);
                let _ = model.try_set_option("solve_relaxation", true);
                model.try_solve().expect("HiGHS runs")
            };
            let lazy = m.solve_relaxation().expect("HiGHS runs");
            match (whole.status(), lazy) {
                (HighsModelStatus::Optimal, Some(lazy)) => {
                    let objective: f64 = lazy.columns.iter().sum();
                    assert!(
                        (objective - whole.objective_value()).abs() < 1e-6,
                        "{objective} vs {}",
                        whole.objective_value()
                    );
                    assert!(m.rows.iter().all(|r| r.violation(&lazy.columns) == 0.0));
                    assert_eq!(lazy.row_duals.len(), m.rows.len());
                }
                (HighsModelStatus::Infeasible, None) => infeasible += 1,
                (status, lazy) => panic!("whole {status:?}, rows {:?}", lazy.is_some()),
            }
        }
        // Both outcomes were exercised.
        assert!(infeasible > 0 && infeasible < 40, "{infeasible} infeasible");
    }
}
