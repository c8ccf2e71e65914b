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
//! cuts by Stoer–Wagner) and then blossom cuts (`cuts`) until none is violated, then integer
//! solves with component cuts until the
//! integer solution is one tour (the LP keeps its basis between rounds and receives the integer
//! rounds' subtours too). The heuristic path (nearest neighbour, then the iterated 2-opt /
//! Or-opt search of `tour`) is each integer solve's warm start, and the LP's reduced costs fix
//! at 0 every edge that no path shorter than it can use; the LP bound alone closes the gap when
//! the heuristic is already optimal.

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

/// Length of a path given as an order.
pub fn path_cost(cost: &[f64], n: usize, order: &[usize]) -> f64 {
    order.windows(2).map(|w| cost[w[0] * n + w[1]]).sum()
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
/// Held–Karp (2^(n−1)·n² steps) instead of integer rounds: cheaper than HiGHS's setup for each
/// of them.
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
/// Held–Karp instead of integer rounds up to `held_karp_max` views.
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
    let mut cuts: Vec<Vec<usize>> = Vec::new();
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
    let mut combs: Vec<(Vec<usize>, Vec<usize>)> = Vec::new();
    let build = |integer: bool,
                 cuts: &[Vec<usize>],
                 combs: &[(Vec<usize>, Vec<usize>)],
                 usable: &[bool]| {
        let mut pb = RowProblem::default();
        let cols: Vec<highs::Col> = edges
            .iter()
            .zip(usable)
            .map(|(e, &usable)| {
                let c = edge_cost(e);
                let fixed_open = e.1 == n && e.0 == start;
                let bounds = if fixed_open {
                    1.0..=1.0
                } else if usable {
                    0.0..=1.0
                } else {
                    0.0..=0.0
                };
                if integer {
                    pb.add_integer_column(c, bounds)
                } else {
                    pb.add_column(c, bounds)
                }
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
        for s in cuts {
            pb.add_row(2.0.., cut_terms(s, &cols));
        }
        for c in combs {
            let (terms, bound) = blossom_terms(c, &cols);
            pb.add_row(..=bound, terms);
        }
        (pb, cols)
    };
    let remaining = |t0: Instant| (time_limit - t0.elapsed().as_secs_f64()).max(0.01);
    // The heuristic path as a tour's edge values (the dummy closes it): it meets every cut, so
    // it is a warm start for every integer solve.
    let heuristic_x: Vec<f64> = {
        let mut on = vec![false; m * m];
        let last = heuristic[heuristic.len() - 1];
        let closing = [(start, n), (last, n)];
        for (a, b) in heuristic.windows(2).map(|w| (w[0], w[1])).chain(closing) {
            on[a * m + b] = true;
            on[b * m + a] = true;
        }
        edges
            .iter()
            .map(|&(i, j)| f64::from(u8::from(on[i * m + j])))
            .collect()
    };
    struct Solved {
        status: HighsModelStatus,
        x: Vec<f64>,
        bound: f64,
        reduced_costs: Vec<f64>,
    }
    // Solves `model` and hands it back (with its basis, so an LP with rows added starts warm).
    let solve = |mut model: highs::Model,
                 t0: Instant,
                 warm: Option<&[f64]>|
     -> Result<(Solved, highs::Model), PathError> {
        for (name, value) in [
            ("mip_rel_gap", 0.0),
            ("mip_abs_gap", 1e-9),
            ("time_limit", remaining(t0)),
        ] {
            model
                .try_set_option(name, value)
                .map_err(|e| PathError::Solver(format!("{name}: {e:?}")))?;
        }
        let _ = model.try_set_option("threads", 1);
        if let Some(x) = warm {
            // A rejected warm start only costs time.
            let _ = model.try_set_solution(Some(x), None, None, None);
        }
        let solved = model
            .try_solve()
            .map_err(|e| PathError::Solver(format!("{e:?}")))?;
        let solution = solved.get_solution();
        let out = Solved {
            status: solved.status(),
            x: solution.columns().to_vec(),
            bound: solved
                .double_info_value(c"mip_dual_bound")
                .unwrap_or(solved.objective_value()),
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
    let all_usable = vec![true; edges.len()];
    let mut lp_bound = 0.0;
    let mut usable = all_usable.clone();
    // One LP model: each round adds its cuts and starts from the previous basis.
    let (pb, lp_cols) = build(false, &cuts, &combs, &all_usable);
    let mut lp_model = pb.optimise(Sense::Minimise);
    let mut lp_rounds = 0;
    // Cuts found since the LP was last solved (from the integer rounds' subtours).
    let mut fresh: Vec<Vec<usize>> = Vec::new();
    loop {
        // LP rounds: fractional subtour cuts until none is violated.
        while lp_rounds < MAX_LP_ROUNDS {
            for c in fresh.drain(..) {
                lp_model
                    .try_add_row(2.0.., cut_terms(&c, &lp_cols))
                    .map_err(|e| PathError::Solver(format!("adding a cut: {e:?}")))?;
                cuts.push(c);
            }
            lp_rounds += 1;
            let (lp, model) = solve(lp_model, t0, None)?;
            lp_model = model;
            if lp.status != HighsModelStatus::Optimal {
                break;
            }
            lp_bound = edges.iter().zip(&lp.x).map(|(e, v)| edge_cost(e) * v).sum();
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
            let adj = support(&lp.x);
            let comps = components(&adj, m, 1e-6);
            if comps.len() > 1 {
                fresh = comps;
            } else {
                let (w, side) = min_cut(&adj, m);
                if w < 2.0 - 1e-6 {
                    fresh = vec![side];
                }
            }
            if fresh.is_empty() {
                // No subtour is violated: blossoms, if the LP point violates some.
                let found = blossoms(&lp.x, &edges, m);
                if found.is_empty() {
                    break;
                }
                for c in found {
                    let (terms, bound) = blossom_terms(&c, &lp_cols);
                    lp_model
                        .try_add_row(..=bound, terms)
                        .map_err(|e| PathError::Solver(format!("adding a cut: {e:?}")))?;
                    combs.push(c);
                }
            }
        }
        cuts.append(&mut fresh);
        if n <= held_karp_max {
            return Ok(held_karp(cost, n, start));
        }
        // An integer round from the heuristic path over the usable edges.
        if t0.elapsed().as_secs_f64() >= time_limit {
            let gap = ((heuristic_cost - lp_bound) / heuristic_cost.max(1e-12)).max(0.0);
            return Ok(PathSolution {
                order: heuristic,
                cost: heuristic_cost,
                gap,
                method: "heuristic (time limit)",
            });
        }
        let t_round = Instant::now();
        let (mip, _) = solve(
            build(true, &cuts, &combs, &usable)
                .0
                .optimise(Sense::Minimise),
            t0,
            Some(&heuristic_x),
        )?;
        tracing::debug!(
            n,
            cuts = cuts.len(),
            usable = usable.iter().filter(|&&u| u).count(),
            lp_bound,
            heuristic_cost,
            ms = t_round.elapsed().as_secs_f64() * 1e3,
            "path: integer round"
        );
        match mip.status {
            HighsModelStatus::Optimal => {}
            HighsModelStatus::ReachedTimeLimit => {
                let gap = ((heuristic_cost - mip.bound.max(lp_bound)) / heuristic_cost.max(1e-12))
                    .max(0.0);
                return Ok(PathSolution {
                    order: heuristic,
                    cost: heuristic_cost,
                    gap,
                    method: "heuristic (time limit)",
                });
            }
            other => return Err(PathError::Solver(format!("unexpected status {other:?}"))),
        }
        let adj = support(&mip.x);
        let comps = components(&adj, m, 0.5);
        if comps.len() > 1 {
            // The subtours go to the LP too, which may then find more violated cuts.
            fresh = comps;
            continue;
        }
        // One tour through the dummy: read the path from start, leaving the dummy last.
        let mut order = vec![start];
        let mut prev = n;
        let mut cur = start;
        while order.len() < n {
            let next = (0..m).find(|&v| {
                v != prev && v != cur && adj[cur * m + v] > 0.5 && v != n && !order.contains(&v)
            });
            let Some(next) = next else { break };
            order.push(next);
            prev = cur;
            cur = next;
        }
        if order.len() != n {
            return Err(PathError::Solver("integer tour could not be read".into()));
        }
        let c = path_cost(cost, n, &order);
        let (order, c) = if heuristic_cost <= c {
            (heuristic, heuristic_cost)
        } else {
            (order, c)
        };
        return Ok(PathSolution {
            order,
            cost: c,
            gap: 0.0,
            method: "highs-tsp",
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Vector3};
    use rand::{Rng, SeedableRng};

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
                // The TSP route (integer rounds, no Held–Karp) must agree on the same instances.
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

    /// The TSP route fixes edges by reduced cost and starts from the heuristic: on instances
    /// small enough for Held–Karp both must find the same length.
    #[test]
    fn the_tsp_route_agrees_with_held_karp_up_to_thirteen_views() {
        for n in 10..=13 {
            for seed in 0..5 {
                let cost = sphere_instance(n, 1000 + seed * 13 + n as u64);
                let start = (seed as usize * 3) % n;
                let dp = held_karp(&cost, n, start);
                // From the searched heuristic (usually the optimum already) and from the plain
                // nearest-neighbour path, which leaves the integer rounds work to do and loosens
                // the reduced-cost fixing.
                for from in [
                    heuristic_path(&cost, n, start),
                    nearest_neighbour(&cost, n, start),
                ] {
                    // Integer rounds throughout (no Held–Karp below 13 views).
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
                }
            }
        }
    }
}
