//! Localization and proxies on the simulator: carving accuracy on placed objects, the error
//! cases (object out of view, object cut by the image border, degenerate placements), and the
//! hull proxy as a planning input.

use nalgebra::Point3;
use planner_server::localization::{localize, CarvingConfig, LocalizationError};
use planner_server::proxy::{HullProxy, ProxyBackend, ProxyInput};
use protocol::{Camera, Intrinsics};
use sim_agent::localization_eval::{
    capture_silhouettes, evaluate_localization, overview_cameras, table_region,
    true_center_and_size,
};
use sim_agent::scene::{load_object, Placement, Scene, GENERATED_OBJECT};

fn objects() -> Vec<String> {
    let mut v = vec![GENERATED_OBJECT.to_string()];
    for name in ["duck", "mug", "jenga"] {
        if protocol::assets::resolve(name).is_ok() {
            v.push(name.into());
        }
    }
    v
}

#[test]
fn two_carving_views_localize_placed_objects_and_more_views_change_little() {
    let trials = evaluate_localization(&objects(), 2, 7).expect("localizes");
    let n = trials.len() as f64;
    let mean = |f: &dyn Fn(&sim_agent::localization_eval::LocalizationTrial) -> f64| {
        trials.iter().map(f).sum::<f64>() / n
    };
    let centre2 = mean(&|t| t.center_error[1]);
    let size2 = mean(&|t| (t.size[1] / t.true_size - 1.0).abs());
    assert!(
        centre2 < 0.10,
        "2-view centre error {centre2:.3} of the size"
    );
    assert!(size2 < 0.25, "2-view size error {size2:.3}");
    // The paper's observation: the 1→2 change is large, 3→4 small.
    let change12 = mean(&|t| (t.center[1] - t.center[0]).norm());
    let change34 = mean(&|t| (t.center[3] - t.center[2]).norm());
    assert!(change34 < 0.25 * change12, "{change34} vs {change12}");
    // More views never loosen the hull.
    for t in &trials {
        assert!(t.size[3] <= t.size[1] + 1e-9, "{:?}", t.size);
    }
}

fn scene_with(placement: Placement) -> Scene {
    let (model, up) = load_object(GENERATED_OBJECT).expect("generated");
    Scene::on_table(&model, up, &placement).expect("scene")
}

#[test]
fn an_object_out_of_view_is_a_clear_error() {
    let region = table_region([0.5, 0.0], 0.25, 0.35);
    // Far outside the overview cameras' field of view.
    let scene = scene_with(Placement {
        xy: [3.0, 3.0],
        rpy: [0.0; 3],
        radius: 0.08,
    });
    let cameras = overview_cameras(&region, 0.55, 2, Intrinsics::default());
    let silhouettes = capture_silhouettes(&scene.renderer(), &cameras);
    let err = localize(&silhouettes, &region, &CarvingConfig::default()).expect_err("no object");
    assert_eq!(err, LocalizationError::ObjectNotInView(0));
    assert!(err.to_string().contains("not in view"));
}

#[test]
fn an_object_cut_by_the_image_border_is_kept_and_flagged() {
    let region = table_region([0.5, 0.0], 0.25, 0.35);
    let scene = scene_with(Placement {
        xy: [0.5, 0.0],
        rpy: [0.0; 3],
        radius: 0.1,
    });
    // A close side camera sees only part of the object.
    let close = Camera {
        intrinsics: Intrinsics::default(),
        world_from_camera: protocol::geometry::look_at(
            &Point3::new(0.5, -0.2, 0.12),
            &Point3::new(0.5, 0.0, 0.08),
            None,
        ),
    };
    let mut cameras = overview_cameras(&region, 0.55, 1, Intrinsics::default());
    cameras.push(close);
    let silhouettes = capture_silhouettes(&scene.renderer(), &cameras);
    let loc = localize(&silhouettes, &region, &CarvingConfig::default()).expect("localizes");
    assert!(loc.truncated);
    let (true_center, true_size) = true_center_and_size(&scene.object);
    assert!(loc.hull.contains(&true_center));
    // Conservative: the hull still encloses the object.
    assert!(loc.size >= 0.95 * true_size, "{} vs {true_size}", loc.size);
}

#[test]
fn degenerate_placements() {
    let (model, up) = load_object(GENERATED_OBJECT).expect("generated");
    let bad = Placement {
        xy: [f64::NAN, 0.0],
        rpy: [0.0; 3],
        radius: 0.1,
    };
    assert!(Scene::on_table(&model, up, &bad).is_err());
    // A thin plate lying flat and a tipped-over object still localize sensibly.
    let plate = protocol::shapes::cuboid([0.2, 0.15, 0.006]);
    let region = table_region([0.5, 0.0], 0.25, 0.35);
    let cameras = overview_cameras(&region, 0.55, 3, Intrinsics::default());
    for (mesh, rpy) in [
        (plate, [0.0, 0.0, 0.3]),
        (model.clone(), [std::f64::consts::FRAC_PI_2, 0.0, 0.0]),
    ] {
        let placement = Placement {
            xy: [0.5, 0.02],
            rpy,
            radius: 0.1,
        };
        let scene = Scene::on_table(&mesh, protocol::assets::UpAxis::Z, &placement).expect("scene");
        let silhouettes = capture_silhouettes(&scene.renderer(), &cameras);
        let loc = localize(&silhouettes, &region, &CarvingConfig::default()).expect("localizes");
        let (c, s) = true_center_and_size(&scene.object);
        assert!((loc.center - c).norm() < 0.25 * s, "{} vs {c}", loc.center);
        assert!(
            loc.size > 0.9 * s && loc.size < 1.6 * s,
            "{} vs {s}",
            loc.size
        );
    }
}

#[test]
fn hull_proxy_encloses_the_object_and_is_coloured_from_the_references() {
    let region = table_region([0.5, 0.0], 0.25, 0.35);
    let scene = scene_with(Placement {
        xy: [0.5, 0.0],
        rpy: [0.0, 0.0, 0.5],
        radius: 0.1,
    });
    let renderer = scene.renderer();
    let carving = capture_silhouettes(
        &renderer,
        &overview_cameras(&region, 0.55, 2, Intrinsics::default()),
    );
    let loc = localize(&carving, &region, &CarvingConfig::default()).expect("localizes");
    let eyes = [
        loc.center + nalgebra::Vector3::new(0.0, -0.02, 0.3),
        loc.center + nalgebra::Vector3::new(0.0, -0.28, 0.1),
        loc.center + nalgebra::Vector3::new(-0.28, 0.0, 0.1),
    ];
    let poses: Vec<_> = eyes
        .iter()
        .map(|eye| protocol::geometry::look_at(eye, &loc.center, None))
        .collect();
    let reference = sim_agent::localization_eval::posed_images(
        &renderer,
        &poses,
        Intrinsics::default().scaled_to(256, 256),
    );
    let input = ProxyInput {
        carving: &carving,
        reference: &reference,
        localization: &loc,
    };
    let proxy = HullProxy::default().build(&input).expect("hull");
    assert!(proxy.validate().is_ok());
    assert_eq!(proxy.vertex_colors.len(), proxy.positions.len());
    // Coloured from the images: the textured blob gives many distinct colours.
    let distinct: std::collections::BTreeSet<[u8; 3]> = proxy
        .vertex_colors
        .iter()
        .map(|c| c.map(|v| (v * 255.0) as u8))
        .collect();
    assert!(distinct.len() > 50, "{} colours", distinct.len());
    // Tighter than the 2-view localization hull, and still around the object.
    let (_, r_proxy) = planner_server::localization::min_enclosing_sphere(&proxy.positions);
    let (true_center, true_size) = true_center_and_size(&scene.object);
    assert!(
        r_proxy <= loc.size + 1e-9 && r_proxy >= 0.95 * true_size,
        "{r_proxy}"
    );
    let pc = proxy.vertex_centroid();
    assert!((pc - true_center).norm() < 0.15 * true_size);
    // Without reference images the hull comes from the carving views alone, in the default
    // colour.
    let bare = HullProxy::default()
        .build(&ProxyInput {
            carving: &carving,
            reference: &[],
            localization: &loc,
        })
        .expect("carving-only hull");
    assert!(bare
        .vertex_colors
        .iter()
        .all(|c| *c == protocol::mesh::DEFAULT_COLOR));
}
