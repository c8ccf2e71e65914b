//! Localization and proxy evaluation on the simulator (the paper's carving-view and
//! reference-view tables), plus the pieces they share: the fixed overview (carving) poses, the
//! table-top carving region, and capturing silhouettes and reference images.

use nalgebra::{Point3, Vector3};
use planner_server::localization::{
    localize, overview_poses, CarvingConfig, CarvingRegion, Localization, Silhouette,
};
use planner_server::plan::{plan_in_world, PlanConfig};
use planner_server::proxy::{HullProxy, PosedImage, ProxyBackend, ProxyInput};
use planner_server::view_space::ViewSpace;
use protocol::{Camera, Intrinsics, Mesh};
use rand::SeedableRng;

use crate::render::Renderer;
use crate::scene::{load_object, Placement, Scene};

/// The table-top box carved for localization: `half_xy` around `center_xy`, up to `height`.
pub fn table_region(center_xy: [f64; 2], half_xy: f64, height: f64) -> CarvingRegion {
    CarvingRegion {
        min: Point3::new(center_xy[0] - half_xy, center_xy[1] - half_xy, 0.0),
        max: Point3::new(center_xy[0] + half_xy, center_xy[1] + half_xy, height),
    }
}

/// Cameras at the fixed overview poses ([`overview_poses`]) of a base facing the world's x.
pub fn overview_cameras(
    region: &CarvingRegion,
    distance: f64,
    count: usize,
    intrinsics: Intrinsics,
) -> Vec<Camera> {
    overview_poses(region, 0.0, distance, count)
        .into_iter()
        .map(|world_from_camera| Camera {
            intrinsics,
            world_from_camera,
        })
        .collect()
}

/// Renders silhouettes (the simulator's masks) from the cameras.
pub fn capture_silhouettes(renderer: &Renderer, cameras: &[Camera]) -> Vec<Silhouette> {
    cameras
        .iter()
        .map(|camera| Silhouette {
            camera: *camera,
            mask: renderer.render(camera).mask,
        })
        .collect()
}

/// Ground truth of a placed object: area-weighted surface centroid and minimum enclosing
/// sphere radius (the quantities localization estimates).
pub fn true_center_and_size(mesh: &Mesh) -> (Point3<f64>, f64) {
    let samples = mesh.sample_surface(20_000, 1);
    let n = samples.len().max(1) as f64;
    let center = Point3::from(
        samples
            .iter()
            .fold(Vector3::zeros(), |s, p| s + p.position.coords)
            / n,
    );
    let (_, size) = planner_server::localization::min_enclosing_sphere(&mesh.positions);
    (center, size)
}

/// Renders posed images (RGB + mask) of a scene at `poses`.
pub fn posed_images(
    renderer: &Renderer,
    poses: &[nalgebra::Isometry3<f64>],
    intrinsics: Intrinsics,
) -> Vec<PosedImage> {
    poses
        .iter()
        .map(|&world_from_camera| {
            let camera = Camera {
                intrinsics,
                world_from_camera,
            };
            let frame = renderer.render(&camera);
            PosedImage {
                camera,
                image: frame.image,
                mask: Some(frame.mask),
            }
        })
        .collect()
}

/// The evaluation scene: `object` upright on the table at (0.5, 0), yaw 0.4 rad, radius
/// 0.1 m (inside the region [`carve_table_scene`] carves).
pub fn table_scene(object: &str) -> Result<Scene, String> {
    let (model, up) = load_object(object).map_err(|e| e.to_string())?;
    let placement = Placement {
        xy: [0.5, 0.0],
        rpy: [0.0, 0.0, 0.4],
        radius: 0.1,
    };
    Scene::on_table(&model, up, &placement).map_err(|e| e.to_string())
}

/// What the server knows of a table scene before the proxy: two carving silhouettes, the
/// localization and the view space around it.
pub struct TableSetup {
    /// Carving silhouettes.
    pub carving: Vec<Silhouette>,
    /// Localization.
    pub loc: Localization,
    /// Candidate views.
    pub view_space: ViewSpace,
}

/// Carves a table scene (object near (0.5, 0)) from two overview views, localizes it and lays
/// out the view space of `base`.
pub fn carve_table_scene(renderer: &Renderer, base: &PlanConfig) -> Result<TableSetup, String> {
    let region = table_region([0.5, 0.0], 0.25, 0.35);
    let carving = capture_silhouettes(
        renderer,
        &overview_cameras(&region, 0.55, 2, Intrinsics::default()),
    );
    let loc = localize(&carving, &region, &CarvingConfig::default()).map_err(|e| e.to_string())?;
    let view_space = ViewSpace::hemisphere(loc.center, base.radius_factor * loc.size, base.views)
        .map_err(|e| e.to_string())?;
    Ok(TableSetup {
        carving,
        loc,
        view_space,
    })
}

/// The hull proxy from `k` reference renders (256², the generative model's input size) at the
/// reference views chosen as an agent would (every candidate reachable).
pub fn hull_from_references(
    setup: &TableSetup,
    renderer: &Renderer,
    k: usize,
) -> Result<Mesh, String> {
    let directions: Vec<Vector3<f64>> = setup
        .view_space
        .views
        .iter()
        .map(|v| v.position - setup.loc.center)
        .collect();
    let axes = robot_agent::reference_views::object_axes(&setup.loc.carved_mesh.positions);
    let all = vec![true; directions.len()];
    let chosen = robot_agent::reference_views::reference_views(&directions, &all, &axes, k);
    let poses: Vec<_> = chosen
        .iter()
        .map(|&i| setup.view_space.views[i].world_from_camera)
        .collect();
    let reference = posed_images(renderer, &poses, Intrinsics::default().scaled_to(256, 256));
    HullProxy::default()
        .build(&ProxyInput {
            carving: &setup.carving,
            reference: &reference,
            localization: &setup.loc,
        })
        .map_err(|e| e.to_string())
}

/// One localization trial.
#[derive(Clone, Debug)]
pub struct LocalizationTrial {
    /// Object name.
    pub object: String,
    /// True size.
    pub true_size: f64,
    /// Per number of carving views (1..=4): centre error / size and size / true size.
    pub center_error: Vec<f64>,
    /// Estimated size per number of views.
    pub size: Vec<f64>,
    /// Estimated centre per number of views.
    pub center: Vec<Point3<f64>>,
}

/// Runs localization with 1–4 carving views on `trials` random placements of each object.
pub fn evaluate_localization(
    objects: &[String],
    trials: usize,
    seed: u64,
) -> Result<Vec<LocalizationTrial>, String> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let region = table_region([0.5, 0.0], 0.25, 0.35);
    let intrinsics = Intrinsics::default();
    let cameras = overview_cameras(&region, 0.55, 4, intrinsics);
    let mut out = Vec::new();
    for name in objects {
        let (model, up) = load_object(name).map_err(|e| e.to_string())?;
        for _ in 0..trials {
            let placement = Placement::random(&mut rng, [0.5, 0.0], 0.06, (0.06, 0.11));
            let scene = Scene::on_table(&model, up, &placement).map_err(|e| e.to_string())?;
            let renderer = scene.renderer();
            let silhouettes = capture_silhouettes(&renderer, &cameras);
            let (true_center, true_size) = true_center_and_size(&scene.object);
            let mut trial = LocalizationTrial {
                object: name.clone(),
                true_size,
                center_error: Vec::new(),
                size: Vec::new(),
                center: Vec::new(),
            };
            for k in 1..=4 {
                let loc = localize(&silhouettes[..k], &region, &CarvingConfig::default())
                    .map_err(|e| format!("{name}, {k} views: {e}"))?;
                trial
                    .center_error
                    .push((loc.center - true_center).norm() / true_size);
                trial.size.push(loc.size);
                trial.center.push(loc.center);
            }
            out.push(trial);
        }
    }
    Ok(out)
}

/// The carving table as Markdown: per number of views, the mean change from the previous
/// count (as the paper reports) and the mean error against the ground truth.
pub fn localization_table(trials: &[LocalizationTrial]) -> String {
    let n = trials.len().max(1) as f64;
    let mut rows = vec![
        "| | 1 view | 2 views | 3 views | 4 views |".to_string(),
        "|---|---|---|---|---|".to_string(),
    ];
    let cell = |f: &dyn Fn(&LocalizationTrial, usize) -> f64, k: usize| {
        format!("{:.2}", trials.iter().map(|t| f(t, k)).sum::<f64>() / n)
    };
    let change_center = |t: &LocalizationTrial, k: usize| {
        if k == 0 {
            f64::NAN
        } else {
            (t.center[k] - t.center[k - 1]).norm() * 100.0
        }
    };
    let change_size = |t: &LocalizationTrial, k: usize| {
        if k == 0 {
            f64::NAN
        } else {
            (t.size[k] - t.size[k - 1]).abs() * 100.0
        }
    };
    let err_center = |t: &LocalizationTrial, k: usize| t.center_error[k] * 100.0;
    let err_size = |t: &LocalizationTrial, k: usize| (t.size[k] / t.true_size - 1.0) * 100.0;
    let row = |label: &str, f: &dyn Fn(&LocalizationTrial, usize) -> f64| {
        let cells: Vec<String> = (0..4).map(|k| cell(f, k)).collect();
        format!("| {label} | {} |", cells.join(" | "))
    };
    rows.push(row(
        "centre displacement from previous (cm)",
        &change_center,
    ));
    rows.push(row("size change from previous (cm)", &change_size));
    rows.push(row("centre error (% of true size)", &err_center));
    rows.push(row("size error (% of true size)", &err_size));
    let worst = |f: &dyn Fn(&LocalizationTrial, usize) -> f64, label: &str| {
        let cells: Vec<String> = (0..4)
            .map(|k| {
                format!(
                    "{:.2}",
                    trials.iter().map(|t| f(t, k).abs()).fold(0.0, f64::max)
                )
            })
            .collect();
        format!("| {label} | {} |", cells.join(" | "))
    };
    rows.push(worst(&err_center, "worst centre error (%)"));
    rows.push(worst(&err_size, "worst size error (%)"));
    rows.join("\n").replace("NaN", "–")
}

/// Result of one object's proxy evaluation.
#[derive(Clone, Debug)]
pub struct ProxyTrial {
    /// Object name.
    pub object: String,
    /// α values.
    pub alphas: Vec<f64>,
    /// Views planned on the true mesh per α.
    pub true_views: Vec<usize>,
    /// Views planned on the hull proxy per (reference-view count, α).
    pub proxy_views: Vec<(usize, Vec<usize>)>,
}

/// Plans on the true mesh and on hull proxies from `reference_counts` reference views, for each
/// α, with the view space from 2-view localization (the system's pipeline, simulated).
pub fn evaluate_proxy(
    object: &str,
    alphas: &[f64],
    reference_counts: &[usize],
    base: &PlanConfig,
) -> Result<ProxyTrial, String> {
    let scene = table_scene(object)?;
    let renderer = scene.renderer();
    let setup = carve_table_scene(&renderer, base)?;
    let identity = nalgebra::Similarity3::identity();
    let plan_views = |mesh: &Mesh, alpha: f64| -> Result<usize, String> {
        let cfg = PlanConfig {
            alpha,
            ..base.clone()
        };
        plan_in_world(mesh, setup.loc.center, setup.loc.size, &identity, &cfg)
            .map(|p| p.selected.len())
            .map_err(|e| e.to_string())
    };
    let true_views = alphas
        .iter()
        .map(|&a| plan_views(&scene.object, a))
        .collect::<Result<Vec<_>, _>>()?;
    let mut proxy_views = Vec::new();
    for &k in reference_counts {
        let proxy = hull_from_references(&setup, &renderer, k)?;
        let views = alphas
            .iter()
            .map(|&a| plan_views(&proxy, a))
            .collect::<Result<Vec<_>, _>>()?;
        proxy_views.push((k, views));
    }
    Ok(ProxyTrial {
        object: object.into(),
        alphas: alphas.to_vec(),
        true_views,
        proxy_views,
    })
}

/// The reference-view table as Markdown: mean |views on proxy − views on true mesh| per α and
/// reference-view count (with the mean signed relative difference in brackets), plus the mean
/// over α.
pub fn proxy_table(trials: &[ProxyTrial]) -> String {
    let Some(first) = trials.first() else {
        return String::new();
    };
    let counts: Vec<usize> = first.proxy_views.iter().map(|(k, _)| *k).collect();
    let mut header = "| α | true mesh |".to_string();
    let mut rule = "|---|---|".to_string();
    for k in &counts {
        header.push_str(&format!(" {k} ref. |"));
        rule.push_str("---|");
    }
    let mut rows = vec![header, rule];
    let n = trials.len() as f64;
    let mut mean_over_alpha = vec![0.0; counts.len()];
    for (ai, alpha) in first.alphas.iter().enumerate() {
        let true_mean = trials.iter().map(|t| t.true_views[ai] as f64).sum::<f64>() / n;
        let mut row = format!("| {alpha} | {true_mean:.1} |");
        for (ci, _) in counts.iter().enumerate() {
            let d = trials
                .iter()
                .map(|t| (t.proxy_views[ci].1[ai] as f64 - t.true_views[ai] as f64).abs())
                .sum::<f64>()
                / n;
            mean_over_alpha[ci] += d / first.alphas.len() as f64;
            let rel = trials
                .iter()
                .map(|t| {
                    (t.proxy_views[ci].1[ai] as f64 - t.true_views[ai] as f64)
                        / (t.true_views[ai] as f64).max(1.0)
                })
                .sum::<f64>()
                / n;
            row.push_str(&format!(" {d:.2} ({:+.0} %) |", rel * 100.0));
        }
        rows.push(row);
    }
    let mut row = "| mean | |".to_string();
    for d in mean_over_alpha {
        row.push_str(&format!(" {d:.2} |"));
    }
    rows.push(row);
    rows.join("\n")
}
