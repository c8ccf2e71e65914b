//! Tests of the coverage rows and the joint rule.

use super::*;
use crate::covering::local_search::LocalSearch;
use crate::covering::tests::{brute_force, instance};
use crate::covering::{beta_grid, CoveringParams};
use crate::visibility::Visibility;
use nalgebra::Point3;

/// The smallest `S = X ∪ Y` with `X` conflict-free at `beta` meeting the covering rows and
/// `S` meeting the coverage rows, by enumeration (`n` ≤ 13).
fn brute_force_joint(problem: &CoveringProblem, beta: f64) -> usize {
    brute_force_joint_selection(problem, beta).map_or(usize::MAX, |s| s.len())
}

/// The smallest selection meeting every coverage row with a covering-feasible subset.
fn brute_force_joint_selection(problem: &CoveringProblem, beta: f64) -> Option<Vec<usize>> {
    let n = problem.n_views;
    let mut masks: Vec<u32> = (0..1u32 << n).collect();
    masks.sort_by_key(|m| m.count_ones());
    for s in masks {
        let sel: Vec<usize> = (0..n).filter(|&v| s & (1 << v) != 0).collect();
        if sel.iter().any(|&v| !problem.allowed[v]) || !problem.holes(&sel).is_empty() {
            continue;
        }
        // Some X ⊆ S feasible for the covering model?
        let mut sub = s;
        loop {
            let x: Vec<usize> = (0..n).filter(|&v| sub & (1 << v) != 0).collect();
            if problem.is_feasible(&x, beta) {
                return Some(sel);
            }
            if sub == 0 {
                break;
            }
            sub = (sub - 1) & s;
        }
    }
    None
}

/// A joint start: `selection` in all, `extra` of them for coverage only.
fn undecided(selection: Vec<usize>, extra: Vec<usize>) -> CoverageOutcome {
    CoverageOutcome {
        selection,
        extra,
        optimal: false,
        bound: 0.0,
        solver_calls: 0,
    }
}

/// `out` is proven, has `expected` views, meets every coverage row, and its covering views
/// meet the covering model.
fn assert_proven_joint(
    problem: &CoveringProblem,
    beta: f64,
    out: &CoverageOutcome,
    expected: usize,
    seed: u64,
) {
    assert!(out.optimal, "seed {seed}");
    assert_eq!(out.selection.len(), expected, "seed {seed}");
    assert!(problem.holes(&out.selection).is_empty(), "seed {seed}");
    let main: Vec<usize> = out
        .selection
        .iter()
        .copied()
        .filter(|v| !out.extra.contains(v))
        .collect();
    assert!(problem.is_feasible(&main, beta), "seed {seed}");
}

/// Seeded instances with coverage rows, their β (the covering stage's) and the covering
/// optimum there.
fn joint_instances(seeds: std::ops::Range<u64>) -> Vec<(u64, CoveringProblem, f64, usize)> {
    seeds
        .filter_map(|seed| {
            let n = 10 + (seed as usize % 4);
            let (vis, reqs, positions) = instance(n, 30, seed);
            let problem = CoveringProblem::new(&vis, &reqs, &positions, &vec![true; n], &[], 4)
                .expect("valid");
            let beta = problem
                .solve(&CoveringParams {
                    min_views: 4,
                    ..Default::default()
                })
                .expect("solves")
                .beta;
            let (_, x_opt) = brute_force(&problem, &[beta]);
            (!problem.cover_rows.is_empty()).then_some((seed, problem, beta, x_opt))
        })
        .collect()
}

#[test]
fn the_joint_search_meets_every_row_by_itself() {
    let mut found = 0;
    let mut exist = 0;
    for (seed, problem, beta, x_opt) in joint_instances(0..60) {
        let n = problem.n_views;
        // Whether any covering selection meets every coverage row by itself.
        let exists = (0..1u32 << n).any(|m| {
            let sel: Vec<usize> = (0..n).filter(|&v| m & (1 << v) != 0).collect();
            problem.is_feasible(&sel, beta) && problem.holes(&sel).is_empty()
        });
        exist += usize::from(exists);
        let forced = problem.propagate(beta).expect("feasible β");
        let start = LocalSearch::new(&problem, beta, &forced.0, &forced.1, seed).minimise(
            &(0..problem.n_views)
                .filter(|&v| !bit(&forced.1, v))
                .collect::<Vec<_>>(),
            x_opt,
            2_000,
        );
        let size = problem.n_views;
        if let Some(s) = problem.joint_search(beta, &forced, &start, size, x_opt, seed) {
            assert!(problem.is_feasible(&s, beta), "seed {seed}: covering rows");
            assert!(problem.holes(&s).is_empty(), "seed {seed}: coverage rows");
            assert!(s.len() <= size && s.len() >= x_opt, "seed {seed}");
            found += 1;
        }
    }
    assert!(exist >= 3, "only {exist} instances have a joint selection");
    assert_eq!(found, exist, "the search missed a joint selection");
}

#[test]
fn a_joint_start_one_above_the_covering_optimum_is_decided_exactly() {
    let mut decided = 0;
    for (seed, problem, beta, x_opt) in joint_instances(0..12) {
        let forced = problem.propagate(beta).expect("feasible β");
        let optimum = brute_force_joint_selection(&problem, beta).expect("joint optimum");
        // Starts of x_opt + 1 views in all, the covering optimum as the floor: the
        // reduction to the covering model with the coverage rows applies.
        let mut starts = Vec::new();
        if optimum.len() == x_opt + 1 {
            // The optimum itself (nothing smaller exists), split into covering views and
            // the extra one, if any.
            let extra: Vec<usize> = optimum
                .iter()
                .copied()
                .find(|&e| {
                    let rest: Vec<usize> = optimum.iter().copied().filter(|&v| v != e).collect();
                    problem.is_feasible(&rest, beta)
                })
                .into_iter()
                .collect();
            starts.push((optimum.clone(), extra, optimum.len()));
        }
        if optimum.len() == x_opt {
            // One view too many: the optimum's count is found.
            let spare = (0..problem.n_views)
                .find(|v| !optimum.contains(v))
                .expect("a spare view");
            let mut start = optimum.clone();
            start.push(spare);
            starts.push((start, vec![spare], optimum.len()));
        }
        for (start, extra, expected) in starts {
            let out = problem
                .solve_joint(beta, &forced, undecided(start, extra), x_opt, 60.0, 0)
                .expect("solves");
            assert_proven_joint(&problem, beta, &out, expected, seed);
            decided += 1;
        }
    }
    assert!(decided >= 2, "only {decided} starts were decided this way");
}

#[test]
fn every_seen_point_is_covered_and_the_joint_rule_is_minimal() {
    let grid = beta_grid();
    let mut extra_seen = 0;
    for seed in 0..10u64 {
        let n = 10 + (seed as usize % 4);
        let (vis, reqs, positions) = instance(n, 30, seed);
        // A filter of 4 views leaves the points seen by few views to the coverage rows.
        let problem =
            CoveringProblem::new(&vis, &reqs, &positions, &vec![true; n], &[], 4).expect("valid");
        let off = problem
            .solve(&CoveringParams {
                min_views: 4,
                coverage: CoverageRule::Off,
                ..Default::default()
            })
            .expect("solves");
        for rule in [CoverageRule::Sequential, CoverageRule::Joint] {
            let sol = problem
                .solve(&CoveringParams {
                    min_views: 4,
                    coverage: rule,
                    ..Default::default()
                })
                .expect("solves");
            // β and the covering rows are those of the paper's model.
            assert_eq!(sol.beta, off.beta, "seed {seed} {rule}");
            let main: Vec<usize> = sol
                .selected
                .iter()
                .copied()
                .filter(|v| !sol.coverage_views.contains(v))
                .collect();
            assert!(problem.is_feasible(&main, sol.beta), "seed {seed} {rule}");
            for p in 0..vis.n_points() {
                if vis.count(p) > 0 {
                    assert!(
                        sol.selected.iter().any(|&v| vis.sees(p, v)),
                        "seed {seed} {rule}: point {p} unseen"
                    );
                }
            }
            assert!(sol.optimal, "seed {seed} {rule}");
            if rule == CoverageRule::Joint {
                let best = brute_force_joint(&problem, sol.beta);
                assert_eq!(sol.selected.len(), best, "seed {seed}: joint optimum");
            }
            extra_seen += sol.coverage_views.len();
        }
        assert!(grid.contains(&off.beta));
    }
    assert!(extra_seen > 0, "the instances never needed a coverage view");
}

#[test]
fn coverage_rows_implied_by_covering_rows_are_dropped() {
    // Point 0 (views 0, 1) is constrained; point 1 (views 0, 1, 2) has no covering row
    // under the filter but any view meeting point 0 sees it; point 2 (view 3) is a hole.
    let mut vis = crate::visibility::Visibility::new(3, 4);
    for v in 0..2 {
        vis.set(0, v);
    }
    for v in 0..3 {
        vis.set(1, v);
    }
    vis.set(2, 3);
    let positions: Vec<Point3<f64>> = (0..4)
        .map(|i| Point3::new(f64::from(i), 0.0, 0.0))
        .collect();
    let p = CoveringProblem::new(&vis, &[1, 4, 1], &positions, &[true; 4], &[], 1).expect("valid");
    assert_eq!(p.constrained_points, vec![0]);
    assert_eq!(p.coverage_points, vec![1, 2]);
    assert_eq!(p.cover_rows.len(), 1);
    assert_eq!(p.holes(&[0]).len(), 1);
    assert!(p.holes(&[0, 3]).is_empty());
}

/// Two odd cycles of views (points seen by neighbouring views, need 1: vertex covers, whose
/// relaxation is half a view below the optimum per cycle), random chords, and coverage-only
/// points seen by one view each: the first local search stops above the LP floor with holes,
/// so the stage takes its joint route (joint search, then the reduced or the full joint model).
fn odd_cycle_instance(seed: u64) -> (Visibility, CoveringProblem) {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (a, b) = (
        [5usize, 7][seed as usize % 2],
        [5usize, 7][(seed as usize / 2) % 2],
    );
    let n = a + b;
    let mut edges: Vec<(usize, usize)> = (0..a).map(|i| (i, (i + 1) % a)).collect();
    edges.extend((0..b).map(|i| (a + i, a + (i + 1) % b)));
    for _ in 0..rng.random_range(0..3) {
        let (u, v) = (rng.random_range(0..n), rng.random_range(0..n));
        if u != v {
            edges.push((u, v));
        }
    }
    let lonely: Vec<usize> = (0..rng.random_range(1..=3))
        .map(|_| rng.random_range(0..n))
        .collect();
    let mut vis = Visibility::new(edges.len() + lonely.len(), n);
    for (p, &(u, v)) in edges.iter().enumerate() {
        vis.set(p, u);
        vis.set(p, v);
    }
    for (k, &v) in lonely.iter().enumerate() {
        vis.set(edges.len() + k, v);
    }
    let reqs = vec![1; vis.n_points()];
    let positions: Vec<Point3<f64>> = (0..n)
        .map(|i| {
            let t = i as f64 / n as f64 * std::f64::consts::TAU;
            Point3::new(3.0 * t.cos(), 3.0 * t.sin(), 0.0)
        })
        .collect();
    // A filter of one view leaves the points seen by one view to the coverage rows.
    let problem =
        CoveringProblem::new(&vis, &reqs, &positions, &vec![true; n], &[], 1).expect("valid");
    (vis, problem)
}

#[test]
fn the_stage_meets_the_joint_optimum_where_its_first_search_stops_above_the_floor() {
    let params = CoveringParams {
        min_views: 1,
        distance_constraints: false,
        coverage: CoverageRule::Joint,
        ..Default::default()
    };
    let mut loose = 0;
    for seed in 0..24u64 {
        let (vis, problem) = odd_cycle_instance(seed);
        let forced = problem.propagate(0.0).expect("feasible");
        let lp: f64 = problem
            .solve_lp(0.0, &forced)
            .expect("solves")
            .expect("feasible relaxation")
            .iter()
            .sum();
        let (_, covering_optimum) = brute_force(&problem, &[0.0]);
        // The covering optimum above the relaxation's ceiling: no bound proves the first
        // search's answer, and the coverage rows decide the rest.
        if covering_optimum > (lp - 1e-6).ceil() as usize {
            loose += 1;
        }
        let sol = problem.solve(&params).expect("solves");
        assert!(sol.optimal && sol.gap == 0.0, "seed {seed}");
        assert_eq!(
            sol.selected.len(),
            brute_force_joint(&problem, 0.0),
            "seed {seed}: joint optimum"
        );
        for p in 0..vis.n_points() {
            assert!(
                sol.selected.iter().any(|&v| vis.sees(p, v)),
                "seed {seed}: point {p} unseen"
            );
        }
    }
    assert!(loose >= 12, "only {loose} instances had a loose relaxation");
}

#[test]
fn the_joint_minimisation_meets_the_joint_optimum_with_its_reduced_extra_columns() {
    // The joint model keeps extra-view columns only for views no other candidate dominates and
    // that conflict with some selectable view, under `y_v ≤ Σ conflicting x_u`: on instances
    // whose optimum needs extra views (some of them next to covering views), with and without
    // a fixed view, and at β = 0 (no conflicts: no extra column at all), it must still find the
    // brute-force joint optimum.
    let (mut needs_extra, mut checked) = (0, 0);
    for seed in 0..40u64 {
        let n = 10 + (seed as usize % 4);
        let (vis, reqs, positions) = instance(n, 30, seed);
        for fixed in [&[][..], &[0][..]] {
            let Ok(problem) =
                CoveringProblem::new(&vis, &reqs, &positions, &vec![true; n], fixed, 4)
            else {
                continue;
            };
            if problem.cover_rows.is_empty() {
                continue;
            }
            let Ok(sol) = problem.solve(&CoveringParams {
                min_views: 4,
                ..Default::default()
            }) else {
                continue;
            };
            for beta in [0.0, sol.beta] {
                let Some(forced) = problem.propagate(beta) else {
                    continue;
                };
                let Some(optimum) = brute_force_joint_selection(&problem, beta) else {
                    continue;
                };
                let covering_alone = problem.is_feasible(&optimum, beta);
                needs_extra += usize::from(!covering_alone && beta > 0.0);
                let all: Vec<usize> = (0..n).filter(|&v| problem.allowed[v]).collect();
                // Covering views feasible at β: every view without conflicts, else the
                // stage's own.
                let covering: Vec<usize> = if beta > 0.0 {
                    sol.selected
                        .iter()
                        .copied()
                        .filter(|v| !sol.coverage_views.contains(v))
                        .collect()
                } else {
                    all.clone()
                };
                assert!(problem.is_feasible(&covering, beta), "seed {seed}");
                let extra: Vec<usize> = all
                    .iter()
                    .copied()
                    .filter(|v| !covering.contains(v))
                    .collect();
                let out = problem
                    .solve_joint(beta, &forced, undecided(all, extra), 0, 60.0, 0)
                    .expect("solves");
                assert_proven_joint(&problem, beta, &out, optimum.len(), seed);
                checked += 1;
            }
        }
    }
    assert!(checked >= 40, "only {checked} instances checked");
    assert!(
        needs_extra >= 5,
        "only {needs_extra} optima needed extra views"
    );
}
