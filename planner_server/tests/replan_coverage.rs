//! Re-planning after views fail during execution keeps the covering's promise: with several
//! views failing along the way (each failure re-plans the rest as the fleet server does —
//! failed views excluded, the captured ones and the references fixed, the path from the last
//! captured view), the views finally captured meet ⌈αC(p)⌉ on every point that remains
//! coverable, computed here from the stages (surface, visibility, complexity, rows) apart from
//! the plans. Executing the first plan without re-planning does not.

use std::collections::BTreeSet;

use nalgebra::{Point3, Similarity3};
use planner_server::complexity::{complexity, ComplexityParams};
use planner_server::covering::CoveringProblem;
use planner_server::plan::{plan_in_world, Plan, PlanConfig};
use planner_server::planners::requirements;
use planner_server::surface_set::{SurfaceParams, SurfaceSet};
use planner_server::view_space::ViewSpace;
use planner_server::visibility::{compute, VisibilityParams};
use protocol::Mesh;

const REFERENCES: [usize; 3] = [0, 9, 18];

fn config() -> PlanConfig {
    PlanConfig {
        views: 48,
        grid: 30,
        samples: 100_000,
        alpha: 6.0,
        ..PlanConfig::default()
    }
}

fn plan(mesh: &Mesh, cfg: &PlanConfig) -> Plan {
    plan_in_world(mesh, Point3::origin(), 1.0, &Similarity3::identity(), cfg).expect("plans")
}

/// Whether `views` meet every covering row of the points the views not `failed` can still
/// cover (the rows of the problem with the failed views unreachable).
fn meets_coverage(mesh: &Mesh, first: &Plan, failed: &BTreeSet<usize>, views: &[usize]) -> bool {
    let cfg = config();
    let center = Point3::origin();
    let surface = SurfaceSet::from_mesh(
        mesh,
        center,
        first.surface_half_extent,
        &SurfaceParams {
            grid: cfg.grid,
            samples: cfg.samples,
            seed: cfg.seed,
        },
    )
    .expect("surface");
    let view_space = ViewSpace::hemisphere(center, cfg.radius_factor, cfg.views).expect("views");
    let visibility = compute(
        &surface,
        &view_space,
        &VisibilityParams {
            intrinsics: cfg.intrinsics,
            max_incidence: cfg.max_incidence_deg.map(f64::to_radians),
        },
    );
    let c = complexity(
        &surface,
        &center,
        &ComplexityParams {
            radius_voxels: cfg.complexity_radius_voxels,
        },
    );
    let needs = requirements(
        cfg.planner,
        cfg.alpha,
        Some(&c.normalized),
        visibility.n_points(),
    )
    .expect("requirements");
    let positions: Vec<Point3<f64>> = view_space.views.iter().map(|v| v.position).collect();
    let allowed: Vec<bool> = (0..cfg.views).map(|v| !failed.contains(&v)).collect();
    let problem = CoveringProblem::new(
        &visibility,
        &needs,
        &positions,
        &allowed,
        &[],
        cfg.min_views,
    )
    .expect("problem");
    assert!(!problem.rows.is_empty(), "no point is constrained");
    problem.is_feasible(views, 0.0)
}

#[test]
fn views_failing_during_execution_are_replanned_and_the_coverage_still_holds() {
    let mesh = protocol::shapes::textured_blob(1.0);
    let mut cfg = config();
    cfg.fixed_views = REFERENCES.to_vec();
    cfg.start_view = REFERENCES.last().copied();
    let first = plan(&mesh, &cfg);
    assert!(
        first.path.len() >= 6,
        "a plan long enough to fail in: {:?}",
        first.path
    );
    // The arm fails at the 2nd, 4th and 5th view it goes to (counted over the whole job).
    let failing_attempts: BTreeSet<usize> = [1, 3, 4].into();
    let mut captured: Vec<usize> = REFERENCES.to_vec();
    let mut failed = BTreeSet::new();
    let mut remaining: Vec<usize> = first.path[1..].to_vec();
    let mut attempts = 0;
    let mut replans = 0;
    while let Some(view) = remaining.first().copied() {
        remaining.remove(0);
        let fails = failing_attempts.contains(&attempts);
        attempts += 1;
        if !fails {
            captured.push(view);
            continue;
        }
        failed.insert(view);
        let mut cfg = config();
        cfg.allowed = Some((0..cfg.views).map(|v| !failed.contains(&v)).collect());
        cfg.fixed_views = captured.clone();
        let start = *captured.last().expect("references");
        cfg.start_view = Some(start);
        let next = plan(&mesh, &cfg);
        replans += 1;
        assert_eq!(next.path[0], start, "the path starts where the arm stands");
        remaining = next.path[1..].to_vec();
        for v in &remaining {
            assert!(!failed.contains(v), "failed view {v} planned again");
            assert!(!captured.contains(v), "captured view {v} visited again");
        }
    }
    assert_eq!(replans, 3);
    assert_eq!(failed.len(), 3);
    let mut views = captured.clone();
    views.sort_unstable();
    views.dedup();
    assert_eq!(views.len(), captured.len(), "a view captured twice");
    assert!(
        meets_coverage(&mesh, &first, &failed, &views),
        "the captured views miss the coverage of points that remain coverable"
    );
    // Without re-planning: the first plan less its failed views. A proven-minimal selection
    // misses some row when one of its views goes.
    if first.proven() {
        let naive: Vec<usize> = first
            .selected
            .iter()
            .copied()
            .filter(|v| !failed.contains(v))
            .collect();
        assert!(
            !meets_coverage(&mesh, &first, &failed, &naive),
            "the first plan less its failed views still covers: the failures prove nothing"
        );
    }
}
