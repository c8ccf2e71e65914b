//! End-to-end checks of `plan` outputs: coverage recomputed from the output, growth with α.

use nalgebra::{Point3, UnitQuaternion};
use planner_server::complexity::{complexity, requirement, ComplexityParams};
use planner_server::covering::CoverageRule;
use planner_server::plan::{plan_mesh, Plan, PlanConfig};
use planner_server::planners::PlannerKind;
use planner_server::surface_set::{SurfaceParams, SurfaceSet};
use planner_server::view_space::ViewSpace;
use planner_server::visibility::{compute, Visibility, VisibilityParams};
use protocol::assets;
use protocol::mesh_io::load_mesh;
use protocol::Mesh;

/// The duck when the assets are installed, else a generated textured object.
fn test_object() -> (Mesh, UnitQuaternion<f64>, &'static str) {
    if let Ok((path, up)) = assets::resolve("duck") {
        if let Ok(mesh) = load_mesh(&path) {
            return (mesh, up.z_up_from_model(), "duck");
        }
    }
    let mut mesh = protocol::shapes::textured_blob(1.0);
    mesh.append(&protocol::shapes::uv_sphere(
        Point3::new(0.8, 0.0, 0.3),
        0.4,
        24,
        12,
        [0.2, 0.9, 0.2],
    ));
    (mesh, UnitQuaternion::identity(), "generated")
}

fn cfg(alpha: f64, planner: PlannerKind) -> PlanConfig {
    PlanConfig {
        alpha,
        planner,
        samples: 200_000,
        ..PlanConfig::default()
    }
}

/// Recomputes visibility and complexity from the plan's own numbers and checks every constrained
/// point is seen by ≥ ⌈α C(p)⌉ selected views.
fn check_coverage(mesh: &Mesh, up: UnitQuaternion<f64>, plan: &Plan) {
    let world_from_mesh = planner_server::plan::normalization(mesh, up).expect("normalises");
    check_coverage_in_world(&mesh.transformed(&world_from_mesh), plan);
}

/// [`check_coverage`] for a mesh already in the plan's world frame; returns the surface set and
/// the visibility it recomputed.
fn check_coverage_in_world(mesh_world: &Mesh, plan: &Plan) -> (SurfaceSet, Visibility) {
    let center = Point3::from(nalgebra::Vector3::from(plan.object_center));
    let c = &plan.config;
    let surface = SurfaceSet::from_mesh(
        mesh_world,
        center,
        plan.surface_half_extent,
        &SurfaceParams {
            grid: c.grid,
            samples: c.samples,
            seed: c.seed,
        },
    )
    .expect("surface");
    assert_eq!(surface.len(), plan.surface_points);
    let views =
        ViewSpace::hemisphere(center, plan.view_radius, plan.candidates.len()).expect("views");
    for (ours, theirs) in views.views.iter().zip(&plan.candidates) {
        assert!((ours.position.coords - nalgebra::Vector3::from(theirs.position)).norm() < 1e-9);
    }
    let vis = compute(
        &surface,
        &views,
        &VisibilityParams {
            intrinsics: plan.intrinsics,
            max_incidence: c.max_incidence_deg.map(f64::to_radians),
        },
    );
    let cx = complexity(
        &surface,
        &center,
        &ComplexityParams {
            radius_voxels: c.complexity_radius_voxels,
        },
    );
    let mut constrained = 0;
    for p in 0..surface.len() {
        let need = if c.planner.uses_complexity() {
            requirement(plan.alpha, cx.normalized[p])
        } else {
            requirement(plan.alpha, 1.0)
        };
        let seen_by = vis.count(p);
        if seen_by <= c.min_views || seen_by < need as usize {
            continue;
        }
        constrained += 1;
        let have = plan.selected.iter().filter(|&&v| vis.sees(p, v)).count();
        assert!(
            have >= need as usize,
            "point {p} seen by {have} selected views, needs {need}"
        );
    }
    assert_eq!(constrained, plan.constrained_points);
    // No holes: every point some candidate sees is seen by the plan (the covering planners).
    if c.coverage != CoverageRule::Off && plan.covering.is_some() {
        let unseen = (0..surface.len())
            .filter(|&p| vis.count(p) > 0 && !plan.selected.iter().any(|&v| vis.sees(p, v)))
            .count();
        assert_eq!(unseen, 0, "points seen by a candidate but not by the plan");
    }
    // Distance constraints hold at β, except for the views added for coverage only.
    let main: Vec<usize> = plan
        .selected
        .iter()
        .copied()
        .filter(|v| !plan.coverage_views.contains(v))
        .collect();
    for (i, &a) in main.iter().enumerate() {
        for &b in &main[i + 1..] {
            if plan.fixed_views.contains(&a) && plan.fixed_views.contains(&b) {
                continue;
            }
            let d = views.distance(a, b);
            let bound = plan.beta * views.nearest_distance[a].max(views.nearest_distance[b]);
            assert!(
                plan.beta == 0.0 || d > bound * (1.0 + 1e-9),
                "views {a},{b} closer than β·d_min"
            );
        }
    }
    // The path visits every selected view once, from the start view.
    assert_eq!(plan.path[0], plan.start_view);
    let mut visited = plan.path.clone();
    visited.sort_unstable();
    assert_eq!(visited, plan.selected);
    (surface, vis)
}

#[test]
fn every_constrained_point_is_covered_and_views_grow_with_alpha() {
    let (mesh, up, name) = test_object();
    let mut counts = Vec::new();
    for alpha in [1.0, 6.0, 10.0] {
        let plan =
            plan_mesh(&mesh, up, true, &cfg(alpha, PlannerKind::SetRawUniCom)).expect("plans");
        check_coverage(&mesh, up, &plan);
        assert_eq!(plan.optimality.covering_gap, 0.0);
        assert_eq!(plan.optimality.path_gap, 0.0);
        assert!(plan.view_min_separation_deg >= 12.63);
        counts.push(plan.selected.len());
    }
    assert!(
        counts[0] < counts[1] && counts[1] < counts[2],
        "{name}: views per α 1, 6, 10 = {counts:?}"
    );
}

#[test]
fn baseline_planners_produce_valid_plans() {
    let (mesh, up, _) = test_object();
    let raw = plan_mesh(&mesh, up, true, &cfg(3.0, PlannerKind::SetRaw)).expect("plans");
    check_coverage(&mesh, up, &raw);
    assert_eq!(raw.beta, 0.0);
    let uni = plan_mesh(&mesh, up, true, &cfg(3.0, PlannerKind::SetRawUni)).expect("plans");
    check_coverage(&mesh, up, &uni);
    assert!(
        uni.beta >= 1.0,
        "distance constraints should act with the 20-view filter"
    );
    for planner in [PlannerKind::Uniform, PlannerKind::Random] {
        let p = plan_mesh(
            &mesh,
            up,
            true,
            &PlanConfig {
                num_views: Some(12),
                ..cfg(6.0, planner)
            },
        )
        .expect("plans");
        assert_eq!(p.selected.len(), 12, "{planner}");
        assert!(p.selected.contains(&p.start_view));
        assert_eq!(p.path.len(), 12);
    }
    let u = plan_mesh(&mesh, up, true, &cfg(6.0, PlannerKind::UniCom)).expect("plans");
    assert!(u.selected.len() >= 2 && u.selected.contains(&u.start_view));
}

#[test]
fn bad_configurations_are_clear_errors() {
    let (mesh, up, _) = test_object();
    for bad in [
        PlanConfig {
            alpha: 0.0,
            ..PlanConfig::default()
        },
        PlanConfig {
            radius_factor: 0.5,
            ..PlanConfig::default()
        },
        PlanConfig {
            start_view: Some(500),
            ..PlanConfig::default()
        },
        PlanConfig {
            views: 1,
            ..PlanConfig::default()
        },
        PlanConfig {
            planner: PlannerKind::Uniform,
            num_views: None,
            ..PlanConfig::default()
        },
        PlanConfig {
            grid: 1,
            ..PlanConfig::default()
        },
    ] {
        assert!(plan_mesh(&mesh, up, true, &bad).is_err());
    }
}

#[test]
fn the_same_input_gives_the_same_plan_idle_and_with_every_core_busy() {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    let (mesh, up, name) = test_object();
    for alpha in [6.0, 10.0] {
        let config = cfg(alpha, PlannerKind::SetRawUniCom);
        let idle = plan_mesh(&mesh, up, true, &config).expect("plans");
        let stop = Arc::new(AtomicBool::new(false));
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        let busy: Vec<_> = (0..cores)
            .map(|_| {
                let stop = Arc::clone(&stop);
                std::thread::spawn(move || {
                    let mut x = 1u64;
                    while !stop.load(Ordering::Relaxed) {
                        x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
                        std::hint::black_box(x);
                    }
                })
            })
            .collect();
        let loaded = plan_mesh(&mesh, up, true, &config);
        stop.store(true, Ordering::Relaxed);
        for b in busy {
            b.join().expect("busy thread");
        }
        let loaded = loaded.expect("plans under load");
        assert_eq!(
            idle.selected, loaded.selected,
            "{name} α={alpha}: selection"
        );
        assert_eq!(idle.beta, loaded.beta, "{name} α={alpha}: β");
        assert_eq!(idle.path, loaded.path, "{name} α={alpha}: path");
        assert_eq!(idle.movement_cost, loaded.movement_cost);
        assert_eq!(idle.coverage_views, loaded.coverage_views);
        // Every β probe was decided the same way, in the same order (the search never
        // looks at the clock), and HiGHS was called as often.
        let decisions = |p: &Plan| {
            let c = p.covering.as_ref().expect("covering stats");
            let probes: Vec<(f64, bool, String)> = c
                .probes
                .iter()
                .map(|q| (q.beta, q.feasible, q.method.clone()))
                .collect();
            (probes, c.solver_calls, c.reduced_rows)
        };
        assert_eq!(
            decisions(&idle),
            decisions(&loaded),
            "{name} α={alpha}: probes"
        );
        assert!(idle.optimality.beta_certified && loaded.optimality.beta_certified);
        for p in [&idle, &loaded] {
            assert_eq!(p.optimality.covering_gap, 0.0, "{name} α={alpha}");
            assert_eq!(p.optimality.path_gap, 0.0, "{name} α={alpha}");
        }
    }
}

#[test]
fn the_surface_grid_and_the_safety_sphere_hold_an_object_off_its_centroid() {
    use planner_server::localization::min_enclosing_sphere;
    use planner_server::plan::plan_in_world;
    // A ball with a smaller ball beside it (a mug and its handle): the vertex centroid, which
    // the fleet uses as the centre, is far from the centre of the bounding sphere, whose
    // radius it uses as the size.
    let mut mesh = protocol::shapes::uv_sphere(Point3::origin(), 1.0, 24, 12, [0.8, 0.3, 0.2]);
    mesh.append(&protocol::shapes::uv_sphere(
        Point3::new(1.4, 0.0, 0.0),
        0.3,
        24,
        12,
        [0.2, 0.3, 0.9],
    ));
    let center = mesh.vertex_centroid();
    let (sphere_center, size) = min_enclosing_sphere(&mesh.positions);
    assert!((sphere_center - center).norm() > 0.2 * size);
    let farthest = mesh
        .positions
        .iter()
        .map(|p| (p - center).norm())
        .fold(0.0, f64::max);
    // `center ± size` cuts the object: what the planner saw before.
    let cut = SurfaceSet::from_mesh(
        &mesh,
        center,
        size,
        &SurfaceParams {
            grid: 50,
            samples: 200_000,
            seed: 0,
        },
    )
    .expect("surface");
    assert!(cut.clipped_samples > 0);
    let plan = plan_in_world(
        &mesh,
        center,
        size,
        &nalgebra::Similarity3::identity(),
        &cfg(1.0, PlannerKind::SetRawUniCom),
    )
    .expect("plans");
    assert_eq!(plan.surface_clipped_samples, 0);
    let chebyshev = mesh
        .positions
        .iter()
        .map(|p| (p - center).abs().max())
        .fold(0.0, f64::max);
    assert!(plan.surface_half_extent >= chebyshev);
    // The plan's surface set (same grid) reaches the part that `center ± size` cut off.
    let whole = SurfaceSet::from_mesh(
        &mesh,
        center,
        plan.surface_half_extent,
        &SurfaceParams {
            grid: 50,
            samples: 200_000,
            seed: 0,
        },
    )
    .expect("surface");
    assert_eq!(whole.len(), plan.surface_points);
    let outermost = mesh
        .positions
        .iter()
        .max_by(|a, b| {
            (*a - center)
                .abs()
                .max()
                .total_cmp(&(*b - center).abs().max())
        })
        .expect("vertices");
    assert!(cut.grid.key_of(outermost).is_none());
    // The outermost vertex lies on the grid's face: the voxel inside it.
    let voxel = whole.grid.key_clamped(outermost);
    let near = whole
        .points
        .iter()
        .any(|p| (0..3).all(|a| p.key[a].abs_diff(voxel[a]) <= 1));
    assert!(near, "no surface point at the outermost vertex");
    assert!(plan.safety_radius >= farthest * plan.config.safety_margin - 1e-12);
    assert!(plan.safety_radius < plan.view_radius);
}

#[test]
fn a_long_thin_appendage_beyond_centre_plus_size_is_sampled_and_covered() {
    use nalgebra::{Similarity3, Translation3, Vector3};
    use planner_server::localization::min_enclosing_sphere;
    use planner_server::plan::plan_in_world;
    // A box with a long thin rod along +x (a handle, a spout): as the fleet computes them, the
    // vertex centroid is the centre and the radius of the minimum sphere (about another point)
    // the size, so `centre ± size` ends before the rod's tip.
    let mut mesh = protocol::shapes::cuboid([1.0, 1.0, 1.0]);
    let rod_from = 0.5;
    let rod_to = 3.0;
    mesh.append(
        &protocol::shapes::cuboid([rod_to - rod_from, 0.1, 0.1]).transformed(
            &Similarity3::from_parts(
                Translation3::new(0.5 * (rod_from + rod_to), 0.0, 0.0),
                UnitQuaternion::identity(),
                1.0,
            ),
        ),
    );
    let center = mesh.vertex_centroid();
    let (sphere_center, size) = min_enclosing_sphere(&mesh.positions);
    assert!((sphere_center - center).norm() > 0.1 * size);
    assert!(center.x + size < rod_to, "centre ± size holds the rod");
    for alpha in [1.0, 6.0] {
        let plan = plan_in_world(
            &mesh,
            center,
            size,
            &Similarity3::identity(),
            &cfg(alpha, PlannerKind::SetRawUniCom),
        )
        .expect("plans");
        // No sample dropped: the grid holds the whole object.
        assert_eq!(plan.surface_clipped_samples, 0, "α={alpha}");
        assert!(plan.surface_half_extent >= rod_to - center.x);
        // Every constrained point meets its need, every point a candidate sees is seen.
        let (surface, vis) = check_coverage_in_world(&mesh, &plan);
        // The rod beyond `centre ± size` is in the surface set, candidates see it and so
        // does the plan, along its whole length.
        let beyond: Vec<usize> = (0..surface.len())
            .filter(|&p| surface.points[p].position.x > center.x + size)
            .collect();
        assert!(
            !beyond.is_empty(),
            "α={alpha}: no surface point beyond centre ± size"
        );
        let tip = surface
            .points
            .iter()
            .map(|p| p.position.x)
            .fold(f64::NEG_INFINITY, f64::max);
        let voxel = 2.0 * plan.surface_half_extent / plan.config.grid as f64;
        assert!(
            tip > rod_to - voxel,
            "α={alpha}: the rod's tip is not sampled"
        );
        let seen_by_plan = |p: usize| plan.selected.iter().any(|&v| vis.sees(p, v));
        let candidates_see: Vec<usize> = beyond
            .iter()
            .copied()
            .filter(|&p| vis.count(p) > 0)
            .collect();
        assert!(
            candidates_see.len() * 2 > beyond.len(),
            "α={alpha}: candidates see {} of the {} points beyond centre ± size",
            candidates_see.len(),
            beyond.len()
        );
        assert!(
            candidates_see.iter().all(|&p| seen_by_plan(p)),
            "α={alpha}: the plan leaves part of the rod unseen"
        );
        // The safety sphere holds the rod's tip, and the views stay outside it.
        let farthest = mesh
            .positions
            .iter()
            .map(|p| (p - center).norm())
            .fold(0.0, f64::max);
        assert!(
            farthest > size && plan.safety_radius >= farthest * plan.config.safety_margin - 1e-12
        );
        assert!(plan.safety_radius < plan.view_radius);
        let tip_point = Point3::from(Vector3::new(rod_to, 0.0, 0.0));
        assert!(
            (tip_point - center).norm() * plan.config.safety_margin <= plan.safety_radius + 1e-9
        );
    }
}

#[test]
fn a_spent_planning_budget_fails_with_the_stage_it_stopped_before() {
    let (mesh, up, _) = test_object();
    let spent = PlanConfig {
        deadline_s: Some(1e-9),
        ..cfg(6.0, PlannerKind::SetRawUniCom)
    };
    match plan_mesh(&mesh, up, true, &spent) {
        Err(planner_server::plan::PlanError::Deadline { stage, deadline_s }) => {
            assert_eq!(stage, "visibility");
            assert_eq!(deadline_s, 1e-9);
        }
        other => panic!(
            "expected a deadline error, got {:?}",
            other.map(|p| p.selected)
        ),
    }
    let negative = PlanConfig {
        deadline_s: Some(-1.0),
        ..cfg(6.0, PlannerKind::SetRawUniCom)
    };
    assert!(matches!(
        plan_mesh(&mesh, up, true, &negative),
        Err(planner_server::plan::PlanError::Config(_))
    ));
}
