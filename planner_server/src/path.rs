//! Stage 11: the global path — the shortest open Hamiltonian path over the selected views from
//! the start view (free end), with collision-free local paths as edge costs.
//!
//! Local paths around the object's safety sphere (straight, or line–arc–line) live in
//! `protocol::local_path`, shared with the agent that moves along them.
//!
//! Exactness: paths over ≤ 13 views are solved by Held–Karp dynamic programming (and those over
//! ≤ 16 views whose LP bound does not settle them at once); larger ones as a
//! symmetric TSP with a zero-cost dummy node joined to the start (forcing the tour to open there)
//! in HiGHS: degree constraints, subtour-elimination cuts separated on the LP relaxation (minimum
//! cuts by Stoer–Wagner) and then blossom cuts (`cuts`) until none is violated, then a branch
//! and cut on that LP (one HiGHS model throughout, warm from the previous basis: branching
//! changes column bounds, every node separates subtours and blossoms again). The heuristic path
//! (nearest neighbour, then the iterated 2-opt / Or-opt search of `tour`) is the first
//! incumbent; every node's LP point is also rounded to a path (its edges by LP value, then a
//! 2-opt / Or-opt descent) that becomes the incumbent where it is shorter. The LP's reduced
//! costs fix at 0 every edge that no path shorter than the incumbent can use (at the root for
//! the whole tree, at each node for its subtree); the LP bound alone closes the gap when the
//! heuristic is already optimal.

use std::time::Instant;

mod cuts;
mod tour;

use highs::{HighsModelStatus, RowProblem, Sense};

pub use protocol::local_path::{local_path_length, local_path_points, segment_hits_sphere};
use serde::Serialize;

use cuts::{blossom_bound, blossoms, components, min_cut};

/// Result of the path stage.
#[derive(Clone, Debug, Serialize)]
pub struct PathSolution {
    /// Visiting order as indices into the node list, first = start.
    pub order: Vec<usize>,
    /// Total length.
    pub cost: f64,
    /// Relative gap to the proven lower bound (0 when optimal).
    pub gap: f64,
    /// How the path was solved.
    pub method: &'static str,
}

/// Why the path failed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PathError {
    /// Bad inputs.
    #[error("invalid path input: {0}")]
    Input(String),
    /// HiGHS failed.
    #[error("HiGHS failed: {0}")]
    Solver(String),
}

/// Shortest open Hamiltonian path over all nodes of the symmetric cost matrix `cost`
/// (row-major `n × n`), starting at `start`, with a free end.
pub fn shortest_open_path(
    cost: &[f64],
    n: usize,
    start: usize,
    time_limit: f64,
) -> Result<PathSolution, PathError> {
    if cost.len() != n * n || start >= n || cost.iter().any(|c| !c.is_finite() || *c < 0.0) {
        return Err(PathError::Input(format!(
            "{} costs for {n} nodes, start {start}",
            cost.len()
        )));
    }
    if n <= 2 {
        let order: Vec<usize> = std::iter::once(start)
            .chain((0..n).filter(|&i| i != start))
            .collect();
        let c = path_cost(cost, n, &order);
        return Ok(PathSolution {
            order,
            cost: c,
            gap: 0.0,
            method: "trivial",
        });
    }
    if n <= LP_FIRST_MIN {
        return Ok(held_karp(cost, n, start));
    }
    tsp_highs(cost, n, start, time_limit)
}

/// Length of a path given as an order (`+0`, not the `−0` of an empty float sum, for a path of
/// one view: a re-plan with nothing left to visit reports it).
pub fn path_cost(cost: &[f64], n: usize, order: &[usize]) -> f64 {
    order
        .windows(2)
        .fold(0.0, |length, w| length + cost[w[0] * n + w[1]])
}

fn held_karp(cost: &[f64], n: usize, start: usize) -> PathSolution {
    // dp[mask][j]: shortest path from start through `mask` (bits over the other nodes) ending at j.
    let others: Vec<usize> = (0..n).filter(|&i| i != start).collect();
    let m = others.len();
    let full = 1usize << m;
    let mut dp = vec![f64::INFINITY; full * m];
    let mut parent = vec![u8::MAX; full * m];
    for (j, &o) in others.iter().enumerate() {
        dp[(1 << j) * m + j] = cost[start * n + o];
    }
    for mask in 1..full {
        for j in 0..m {
            let cur = dp[mask * m + j];
            if mask & (1 << j) == 0 || !cur.is_finite() {
                continue;
            }
            for k in 0..m {
                if mask & (1 << k) != 0 {
                    continue;
                }
                let next = mask | (1 << k);
                let c = cur + cost[others[j] * n + others[k]];
                if c < dp[next * m + k] {
                    dp[next * m + k] = c;
                    parent[next * m + k] = j as u8;
                }
            }
        }
    }
    let last = full - 1;
    let (mut j, best) = (0..m)
        .map(|j| (j, dp[last * m + j]))
        .fold((0, f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a });
    let mut order = Vec::with_capacity(n);
    let mut mask = last;
    loop {
        order.push(others[j]);
        let p = parent[mask * m + j];
        mask &= !(1 << j);
        if p == u8::MAX {
            break;
        }
        j = p as usize;
    }
    order.push(start);
    order.reverse();
    PathSolution {
        order,
        cost: best,
        gap: 0.0,
        method: "held-karp",
    }
}

/// Nearest neighbour from the start, then the iterated local search of [`tour`].
pub fn heuristic_path(cost: &[f64], n: usize, start: usize) -> Vec<usize> {
    tour::improve(cost, n, &nearest_neighbour(cost, n, start))
}

/// The path that always moves to the closest node not visited yet.
fn nearest_neighbour(cost: &[f64], n: usize, start: usize) -> Vec<usize> {
    let mut order = vec![start];
    let mut used = vec![false; n];
    used[start] = true;
    for _ in 1..n {
        let last = *order.last().unwrap_or(&start);
        let next = (0..n)
            .filter(|&j| !used[j])
            .min_by(|&a, &b| cost[last * n + a].total_cmp(&cost[last * n + b]));
        let Some(next) = next else { break };
        used[next] = true;
        order.push(next);
    }
    order
}

/// Paths over at most this many views are solved by Held–Karp alone.
const LP_FIRST_MIN: usize = 13;
/// Up to this many views, a path whose LP bound does not meet the heuristic is finished by
/// Held–Karp (2^(n−1)·n² steps) instead of the branch and cut.
const HELD_KARP_MAX: usize = 16;

/// LP rounds of subtour separation, at most (a safety net: they end when no cut is violated).
const MAX_LP_ROUNDS: usize = 200;

fn tsp_highs(
    cost: &[f64],
    n: usize,
    start: usize,
    time_limit: f64,
) -> Result<PathSolution, PathError> {
    let t0 = Instant::now();
    let heuristic = heuristic_path(cost, n, start);
    tsp_highs_from(cost, n, heuristic, HELD_KARP_MAX, time_limit, t0)
}

/// [`tsp_highs`] from a given heuristic path (a permutation starting at the start view), with
/// Held–Karp instead of the branch and cut up to `held_karp_max` views.
fn tsp_highs_from(
    cost: &[f64],
    n: usize,
    heuristic: Vec<usize>,
    held_karp_max: usize,
    time_limit: f64,
    t0: Instant,
) -> Result<PathSolution, PathError> {
    let start = heuristic[0];
    let heuristic_cost = path_cost(cost, n, &heuristic);
    // Nodes 0..n plus dummy node n; edge (i, j) for i < j.
    let m = n + 1;
    let edges: Vec<(usize, usize)> = (0..m)
        .flat_map(|i| (i + 1..m).map(move |j| (i, j)))
        .collect();
    let edge_cost = |&(i, j): &(usize, usize)| if j == n { 0.0 } else { cost[i * n + j] };
    // The edges crossing the cut around `s`, as row terms.
    let cut_terms = |s: &[usize], cols: &[highs::Col]| -> Vec<(highs::Col, f64)> {
        let mut inside = vec![false; m];
        for &v in s {
            inside[v] = true;
        }
        edges
            .iter()
            .enumerate()
            .filter(|(_, e)| inside[e.0] != inside[e.1])
            .map(|(k, _)| (cols[k], 1.0))
            .collect()
    };
    // `usable[k] = false` fixes edge k at 0 (only ever for edges no shorter path can use).
    let blossom_terms = |(handle, teeth): &(Vec<usize>, Vec<usize>), cols: &[highs::Col]| {
        let mut inside = vec![false; m];
        for &v in handle {
            inside[v] = true;
        }
        let terms: Vec<(highs::Col, f64)> = edges
            .iter()
            .enumerate()
            .filter(|(k, e)| (inside[e.0] && inside[e.1]) || teeth.contains(k))
            .map(|(k, _)| (cols[k], 1.0))
            .collect();
        let bound = blossom_bound(handle.len(), teeth.len());
        (terms, bound)
    };
    // The LP: one column per edge (the start's edge to the dummy fixed at 1, which opens the
    // tour there) and a degree row of 2 per node.
    let build = || {
        let mut pb = RowProblem::default();
        let cols: Vec<highs::Col> = edges
            .iter()
            .map(|e| {
                let fixed_open = e.1 == n && e.0 == start;
                let bounds = if fixed_open { 1.0..=1.0 } else { 0.0..=1.0 };
                pb.add_column(edge_cost(e), bounds)
            })
            .collect();
        for v in 0..m {
            let terms: Vec<(highs::Col, f64)> = edges
                .iter()
                .enumerate()
                .filter(|(_, e)| e.0 == v || e.1 == v)
                .map(|(k, _)| (cols[k], 1.0))
                .collect();
            pb.add_row(2.0..=2.0, &terms);
        }
        (pb, cols)
    };
    let remaining = |t0: Instant| (time_limit - t0.elapsed().as_secs_f64()).max(0.01);
    struct Solved {
        status: HighsModelStatus,
        x: Vec<f64>,
        reduced_costs: Vec<f64>,
    }
    // HiGHS's run clock adds up every solve of a model, and its time limit is read against that
    // sum: each solve's limit is the time the model's solves have taken so far plus what is
    // left of the stage's.
    let solving = std::cell::Cell::new(0.0);
    // Solves `model` and hands it back (with its basis, so an LP with rows added or bounds
    // changed starts warm).
    let solve =
        |mut model: highs::Model, t0: Instant| -> Result<(Solved, highs::Model), PathError> {
            model
                .try_set_option("time_limit", solving.get() + remaining(t0))
                .map_err(|e| PathError::Solver(format!("time_limit: {e:?}")))?;
            let _ = model.try_set_option("threads", 1);
            let t_solve = Instant::now();
            let solved = model
                .try_solve()
                .map_err(|e| PathError::Solver(format!("{e:?}")))?;
            solving.set(solving.get() + t_solve.elapsed().as_secs_f64());
            let solution = solved.get_solution();
            let out = Solved {
                status: solved.status(),
                x: solution.columns().to_vec(),
                reduced_costs: solution.dual_columns().to_vec(),
            };
            Ok((out, highs::Model::from(solved)))
        };
    let support = |x: &[f64]| {
        let mut adj = vec![0.0; m * m];
        for (k, &(i, j)) in edges.iter().enumerate() {
            adj[i * m + j] = x[k];
            adj[j * m + i] = x[k];
        }
        adj
    };
    let mut lp_bound = 0.0;
    let mut usable = vec![true; edges.len()];
    // Subtour and blossom cuts added to the LP.
    let mut cuts = 0usize;
    let objective = |x: &[f64]| -> f64 { edges.iter().zip(x).map(|(e, v)| edge_cost(e) * v).sum() };
    // One LP model throughout: each round adds its cuts and starts from the previous basis,
    // and the branch and cut below changes column bounds on it.
    let (pb, lp_cols) = build();
    let mut lp_model = pb.optimise(Sense::Minimise);
    // Adds the cuts the LP point `x` violates (subtours, then blossoms) to the model: how many
    // (0 when it violates none).
    let separate = |model: &mut highs::Model, x: &[f64]| -> Result<usize, PathError> {
        let adj = support(x);
        let mut subtours = components(&adj, m, 1e-6);
        if subtours.len() == 1 {
            let (w, side) = min_cut(&adj, m);
            subtours = if w < 2.0 - 1e-6 {
                vec![side]
            } else {
                Vec::new()
            };
        }
        let add = |e: highs::HighsStatus| PathError::Solver(format!("adding a cut: {e:?}"));
        if !subtours.is_empty() {
            for s in &subtours {
                model
                    .try_add_row(2.0.., cut_terms(s, &lp_cols))
                    .map_err(add)?;
            }
            return Ok(subtours.len());
        }
        let combs = blossoms(x, &edges, m);
        for c in &combs {
            let (terms, bound) = blossom_terms(c, &lp_cols);
            model.try_add_row(..=bound, terms).map_err(add)?;
        }
        Ok(combs.len())
    };
    // Root: LP rounds until no cut is violated.
    for _ in 0..MAX_LP_ROUNDS {
        let (lp, model) = solve(lp_model, t0)?;
        lp_model = model;
        if lp.status != HighsModelStatus::Optimal {
            break;
        }
        lp_bound = objective(&lp.x);
        if lp_bound >= heuristic_cost - 1e-9 {
            return Ok(PathSolution {
                order: heuristic,
                cost: heuristic_cost,
                gap: 0.0,
                method: "heuristic+lp-bound",
            });
        }
        // Reduced-cost fixing: a tour through edge k costs at least the LP bound plus k's
        // reduced cost (LP duality), so an edge that way above the heuristic's length is
        // in no shorter path; every tour within that length keeps all its edges.
        let slack = heuristic_cost - lp_bound + 1e-7 * heuristic_cost.max(1.0);
        usable = lp.reduced_costs.iter().map(|&d| d <= slack).collect();
        let added = separate(&mut lp_model, &lp.x)?;
        cuts += added;
        if added == 0 {
            break;
        }
    }
    if n <= held_karp_max {
        return Ok(held_karp(cost, n, start));
    }
    // Branch and cut on the LP model over the usable edges, depth first: each node branches on
    // the fractional edge whose fractional part costs the most (`min(x, 1 − x)` times its
    // length), the branch that puts it into the path first; every node separates subtours and
    // blossoms (global cuts, kept for every later node), and is pruned once its LP bound
    // reaches the best path known. An integral LP point that violates no subtour cut is one
    // tour through the dummy, i.e. a path. (Integer solves of the whole model, with the
    // subtours they returned as cuts for the next, were far slower on some objects: each round
    // was a branch and bound of its own, unaware of the cuts the next one needed; README,
    // path stage.)
    let open_bounds = |k: usize| -> (f64, f64) {
        let (i, j) = edges[k];
        if j == n && i == start {
            (1.0, 1.0)
        } else if usable[k] {
            (0.0, 1.0)
        } else {
            (0.0, 0.0)
        }
    };
    for (k, &col) in lp_cols.iter().enumerate() {
        if !usable[k] {
            let (lo, hi) = open_bounds(k);
            lp_model.change_column_bounds(col, lo..=hi);
        }
    }
    let mut best: Option<(Vec<usize>, f64)> = None;
    let mut best_cost = heuristic_cost;
    // Each open node: its fixings (edge, value) and its parent's LP bound.
    let mut stack: Vec<(Vec<(usize, f64)>, f64)> = vec![(Vec::new(), lp_bound)];
    let mut applied: Vec<(usize, f64)> = Vec::new();
    let mut nodes = 0usize;
    // Nodes whose rounded path beat the best known.
    let mut rounded_better = 0usize;
    let t_tree = Instant::now();
    // The best path known when the tree stops early (the safety net), with the root's bound.
    let stopped = |best: Option<(Vec<usize>, f64)>, method: &'static str| {
        let (order, c) = best.unwrap_or_else(|| (heuristic.clone(), heuristic_cost));
        PathSolution {
            gap: ((c - lp_bound) / c.max(1e-12)).max(0.0),
            order,
            cost: c,
            method,
        }
    };
    while let Some((fixes, parent_bound)) = stack.pop() {
        let prune_at = best_cost - 1e-9 * best_cost.max(1.0);
        if parent_bound >= prune_at {
            continue;
        }
        if t0.elapsed().as_secs_f64() >= time_limit {
            return Ok(stopped(best, "heuristic (time limit)"));
        }
        nodes += 1;
        for &(k, _) in &applied {
            let (lo, hi) = open_bounds(k);
            lp_model.change_column_bounds(lp_cols[k], lo..=hi);
        }
        for &(k, v) in &fixes {
            lp_model.change_column_bounds(lp_cols[k], v..=v);
        }
        applied.clone_from(&fixes);
        // The node's LP point once it violates no cut; `None` once it is pruned (infeasible,
        // or its bound reached the best path known).
        let mut node_lp = None;
        let mut rounds = 0;
        loop {
            if rounds == MAX_LP_ROUNDS {
                return Ok(stopped(best, "heuristic (separation limit)"));
            }
            rounds += 1;
            let (lp, model) = solve(lp_model, t0)?;
            lp_model = model;
            match lp.status {
                HighsModelStatus::Optimal => {}
                HighsModelStatus::Infeasible => break,
                HighsModelStatus::ReachedTimeLimit => {
                    return Ok(stopped(best, "heuristic (time limit)"))
                }
                other => {
                    return Err(PathError::Solver(format!(
                        "branch and cut LP: unexpected status {other:?}"
                    )))
                }
            }
            let bound = objective(&lp.x);
            if bound >= prune_at {
                break;
            }
            let added = separate(&mut lp_model, &lp.x)?;
            cuts += added;
            if added == 0 {
                node_lp = Some((lp.x, bound, lp.reduced_costs));
                break;
            }
        }
        let Some((x, bound, reduced_costs)) = node_lp else {
            continue;
        };
        // A path rounded from the node's LP point (its edges by LP value, then a descent): the
        // LPs under the fixings lie near other tours than the search's start, so better paths
        // turn up here early and every later node prunes against them.
        let rounded = tour::polish(cost, n, &tour::from_lp(cost, n, start, &edges, &x));
        let c = path_cost(cost, n, &rounded);
        if is_path_from(&rounded, n, start) && c < best_cost - 1e-9 * best_cost.max(1.0) {
            best_cost = c;
            best = Some((rounded, c));
            rounded_better += 1;
            if bound >= best_cost - 1e-9 * best_cost.max(1.0) {
                continue;
            }
        }
        let fractional = x
            .iter()
            .enumerate()
            .filter(|(_, &v)| v > 1e-6 && v < 1.0 - 1e-6)
            .max_by(|a, b| {
                let score = |(k, v): &(usize, &f64)| v.min(1.0 - **v) * edge_cost(&edges[*k]);
                // Ties go to the lower index (`max_by` keeps the last of equals).
                score(a).total_cmp(&score(b)).then(b.0.cmp(&a.0))
            });
        match fractional {
            Some((k, _)) => {
                // Reduced-cost fixing within the subtree: a path through an edge at 0 costs at
                // least the node's bound plus its reduced cost (the cuts are valid for every
                // tour), so an edge that way above the best path known is fixed at 0 (with the
                // root's margin for the reduced costs' tolerance).
                let fix_above = best_cost + 1e-7 * best_cost.max(1.0);
                let mut inherited = fixes.clone();
                for (e, (&d, &v)) in reduced_costs.iter().zip(&x).enumerate() {
                    if e != k
                        && v < 1e-9
                        && bound + d > fix_above
                        && open_bounds(e).1 > 0.0
                        && !fixes.iter().any(|f| f.0 == e)
                    {
                        inherited.push((e, 0.0));
                    }
                }
                let child = |v: f64| {
                    let mut f = inherited.clone();
                    f.push((k, v));
                    (f, bound)
                };
                stack.push(child(0.0));
                stack.push(child(1.0));
            }
            None => {
                let order = read_path(&support(&x), m, n, start)?;
                let c = path_cost(cost, n, &order);
                if c < best_cost {
                    best_cost = c;
                    best = Some((order, c));
                }
            }
        }
    }
    tracing::debug!(
        n,
        nodes,
        rounded_better,
        cuts,
        usable = usable.iter().filter(|&&u| u).count(),
        lp_bound,
        heuristic_cost,
        best_cost,
        ms = t_tree.elapsed().as_secs_f64() * 1e3,
        "path: branch and cut"
    );
    let (order, c) = best.unwrap_or((heuristic, heuristic_cost));
    Ok(PathSolution {
        order,
        cost: c,
        gap: 0.0,
        method: "branch-and-cut",
    })
}

/// Whether `order` visits each of the `n` nodes once, from `start`.
fn is_path_from(order: &[usize], n: usize, start: usize) -> bool {
    let mut seen = vec![false; n];
    order.len() == n
        && order.first() == Some(&start)
        && order
            .iter()
            .all(|&v| v < n && !std::mem::replace(&mut seen[v], true))
}

/// The path from `start` in the tour of the integral edge values `adj` (over `m = n + 1`
/// nodes, the dummy `n` last), leaving the dummy out.
fn read_path(adj: &[f64], m: usize, n: usize, start: usize) -> Result<Vec<usize>, PathError> {
    let mut order = vec![start];
    let mut seen = vec![false; n];
    seen[start] = true;
    let mut cur = start;
    while order.len() < n {
        let next = (0..n).find(|&v| !seen[v] && adj[cur * m + v] > 0.5);
        let Some(next) = next else { break };
        seen[next] = true;
        order.push(next);
        cur = next;
    }
    if order.len() == n {
        Ok(order)
    } else {
        Err(PathError::Solver("integer tour could not be read".into()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Vector3};
    use rand::{Rng, SeedableRng};

    #[test]
    fn a_path_of_one_view_costs_positive_zero() {
        // A re-plan with nothing left reports this cost; `Sum` of no floats is −0.
        let sol = shortest_open_path(&[0.0], 1, 0, 1.0).expect("one view");
        assert_eq!(sol.order, vec![0]);
        assert!(
            sol.cost == 0.0 && sol.cost.is_sign_positive(),
            "{}",
            sol.cost
        );
        assert_eq!(format!("{:.2}", sol.cost), "0.00");
    }

    fn brute_force(cost: &[f64], n: usize, start: usize) -> f64 {
        fn rec(
            cost: &[f64],
            n: usize,
            cur: usize,
            used: &mut Vec<bool>,
            depth: usize,
            acc: f64,
            best: &mut f64,
        ) {
            if depth == n {
                *best = best.min(acc);
                return;
            }
            for v in 0..n {
                if !used[v] {
                    used[v] = true;
                    rec(cost, n, v, used, depth + 1, acc + cost[cur * n + v], best);
                    used[v] = false;
                }
            }
        }
        let mut used = vec![false; n];
        used[start] = true;
        let mut best = f64::INFINITY;
        rec(cost, n, start, &mut used, 1, 0.0, &mut best);
        best
    }

    fn sphere_instance(n: usize, seed: u64) -> Vec<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let pts: Vec<Point3<f64>> = (0..n)
            .map(|_| {
                let v = Vector3::new(
                    rng.random::<f64>() - 0.5,
                    rng.random::<f64>() - 0.5,
                    rng.random::<f64>() * 0.5,
                )
                .normalize()
                    * 3.0;
                Point3::from(v)
            })
            .collect();
        let c = Point3::origin();
        (0..n * n)
            .map(|k| local_path_length(&pts[k / n], &pts[k % n], &c, 1.2))
            .collect()
    }

    #[test]
    fn exact_paths_match_brute_force() {
        for n in 3..=9 {
            for seed in 0..4 {
                let cost = sphere_instance(n, seed * 31 + n as u64);
                let start = (seed as usize) % n;
                let sol = shortest_open_path(&cost, n, start, 10.0).expect("solves");
                assert_eq!(sol.order[0], start);
                assert_eq!(sol.order.len(), n);
                let brute = brute_force(&cost, n, start);
                assert!(
                    (sol.cost - brute).abs() < 1e-9,
                    "n={n}: {} vs {}",
                    sol.cost,
                    brute
                );
                // The TSP route (branch and cut, no Held–Karp) must agree on the same instances.
                let from = heuristic_path(&cost, n, start);
                let ilp = tsp_highs_from(&cost, n, from, 0, 10.0, Instant::now()).expect("solves");
                assert!(
                    (ilp.cost - brute).abs() < 1e-6,
                    "ILP n={n}: {} vs {}",
                    ilp.cost,
                    brute
                );
            }
        }
    }

    #[test]
    fn large_paths_are_certified() {
        for n in [15, 20, 40, 60] {
            let cost = sphere_instance(n, n as u64);
            let sol = shortest_open_path(&cost, n, 0, 30.0).expect("solves");
            assert_eq!(sol.gap, 0.0, "{}", sol.method);
            let mut seen = sol.order.clone();
            seen.sort_unstable();
            assert_eq!(seen, (0..n).collect::<Vec<_>>());
            assert!(sol.cost <= path_cost(&cost, n, &heuristic_path(&cost, n, 0)) + 1e-9);
        }
    }

    /// The TSP route fixes edges by reduced cost (at the root and in the tree) and starts from
    /// the heuristic: on instances small enough for Held–Karp both must find the same length.
    #[test]
    fn the_tsp_route_agrees_with_held_karp_up_to_sixteen_views() {
        let mut trees = 0;
        for n in 10..=16 {
            for seed in 0..5 {
                let cost = sphere_instance(n, 1000 + seed * 13 + n as u64);
                let start = (seed as usize * 3) % n;
                let dp = held_karp(&cost, n, start);
                // From the searched heuristic (usually the optimum already) and from the plain
                // nearest-neighbour path, which leaves the branch and cut work to do and loosens
                // the reduced-cost fixing.
                for from in [
                    heuristic_path(&cost, n, start),
                    nearest_neighbour(&cost, n, start),
                ] {
                    // The branch and cut throughout (no Held–Karp below 13 views).
                    let ilp =
                        tsp_highs_from(&cost, n, from, 0, 30.0, Instant::now()).expect("solves");
                    assert_eq!(ilp.gap, 0.0, "n={n} seed={seed}: {}", ilp.method);
                    assert_eq!(ilp.order[0], start);
                    assert!(
                        (ilp.cost - dp.cost).abs() < 1e-6,
                        "n={n} seed={seed}: {} ({}) vs {}",
                        ilp.cost,
                        ilp.method,
                        dp.cost
                    );
                    assert!((path_cost(&cost, n, &ilp.order) - ilp.cost).abs() < 1e-9);
                    trees += usize::from(ilp.method == "branch-and-cut");
                }
            }
        }
        // Most nearest-neighbour starts are above the optimum and the LP bound below it.
        assert!(
            trees >= 20,
            "only {trees} instances reached the branch and cut"
        );
    }
}
