//! Tests of the covering stage (instances shared with its submodules' tests).

use super::*;
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::visibility::Visibility;

/// Random instance: `n` views on a ring, `m` points each seen by a random arc of views.
pub(super) fn instance(n: usize, m: usize, seed: u64) -> (Visibility, Vec<u32>, Vec<Point3<f64>>) {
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
    let problem =
        CoveringProblem::new(&vis, &reqs, &positions, &vec![true; n], &fixed, 0).expect("valid");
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
        ProbeMethod::CliqueBound,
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

#[test]
fn a_proof_finds_a_selection_of_exactly_its_cap_and_nothing_below_the_optimum() {
    // The proofs hand HiGHS a cutoff: one too tight would prune the selections of exactly
    // `cap` views, one too loose would accept more.
    let grid = beta_grid();
    for seed in 0..16u64 {
        let (problem, _) = seeded_problem(seed, 1);
        let (beta, count) = brute_force(&problem, &grid);
        let forced = problem.propagate(beta).expect("feasible β");
        match problem
            .solve_highs(beta, &forced, Some(count), 10.0)
            .expect("solves")
        {
            HighsOutcome::Solved(sel) => {
                assert_eq!(sel.len(), count, "seed {seed}: the optimum at its cap");
                assert!(problem.is_feasible(&sel, beta), "seed {seed}");
            }
            _ => panic!("seed {seed}: no selection of {count} views at cap {count}"),
        }
        assert!(
            matches!(
                problem
                    .solve_highs(beta, &forced, Some(count - 1), 10.0)
                    .expect("solves"),
                HighsOutcome::Infeasible
            ),
            "seed {seed}: a selection below the brute-force optimum"
        );
    }
}

#[test]
fn the_clique_bound_proves_a_row_short_of_spaced_views_and_never_a_feasible_beta() {
    // Views 0, 1 and 2 a tenth apart, 3 and 4 far away; point 0 needs two of 0–2.
    let positions: Vec<Point3<f64>> = [0.0, 0.1, 0.2, 10.0, 20.0]
        .iter()
        .map(|&x| Point3::new(x, 0.0, 0.0))
        .collect();
    let mut vis = Visibility::new(2, 5);
    for v in 0..3 {
        vis.set(0, v);
    }
    vis.set(1, 3);
    vis.set(1, 4);
    let problem =
        CoveringProblem::new(&vis, &[2, 1], &positions, &[true; 5], &[], 0).expect("valid");
    // At β = 2 the three views pairwise conflict (a clique): at most one of them is selected,
    // which propagation alone does not see (three views are open for a need of two).
    let forced = problem
        .propagate(2.0)
        .expect("propagation leaves β = 2 open");
    assert!(problem.clique_bound_infeasible(2.0, &forced));
    // At β = 1 views 0 and 2 do not conflict: two of them can be selected.
    let forced = problem.propagate(1.0).expect("feasible");
    assert!(!problem.clique_bound_infeasible(1.0, &forced));
    assert!(problem.is_feasible(&[0, 2, 4], 1.0));

    // On random instances the bound never rules out a β that has a feasible selection. Every
    // point is seen by more views than it needs, so rows alone force nothing; a fixed view (every
    // other seed) and an unreachable one (every third) give the bound forced views to count.
    let grid = beta_grid();
    let mut proved = 0;
    for seed in 0..20u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = 10;
        let positions: Vec<Point3<f64>> = (0..n)
            .map(|_| {
                let a = rng.random::<f64>() * std::f64::consts::TAU;
                Point3::new(a.cos(), a.sin(), 0.3 * rng.random::<f64>())
            })
            .collect();
        let mut vis = Visibility::new(12, n);
        let mut reqs = Vec::new();
        for p in 0..12 {
            let seen = rng.random_range(5..=8);
            let mut views: Vec<usize> = (0..n).collect();
            for k in 0..seen {
                let j = rng.random_range(k..n);
                views.swap(k, j);
                vis.set(p, views[k]);
            }
            reqs.push(rng.random_range(2..=3));
        }
        let fixed: Vec<usize> = if seed % 2 == 0 {
            vec![seed as usize % n]
        } else {
            vec![]
        };
        let allowed: Vec<bool> = (0..n)
            .map(|v| seed % 3 != 0 || v != (seed as usize + 3) % n)
            .collect();
        let problem =
            CoveringProblem::new(&vis, &reqs, &positions, &allowed, &fixed, 0).expect("valid");
        let (beta_max, _) = brute_force(&problem, &grid);
        for &beta in &grid {
            let Some(forced) = problem.propagate(beta) else {
                continue;
            };
            if problem.clique_bound_infeasible(beta, &forced) {
                assert!(beta > beta_max, "seed {seed}: β {beta} is feasible");
                proved += 1;
            }
        }
    }
    assert!(proved > 0, "the bound proved no β of the random instances");
}
