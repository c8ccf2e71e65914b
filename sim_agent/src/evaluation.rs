//! The planner evaluation (README, "Evaluation") on the simulator: for each object (on the table,
//! radius 0.1 m), each α and each planner, plan on a prior mesh (the true mesh — `oracle` — or
//! the `hull` proxy built from two carving views and three reference renders) and score the
//! selected views on the true mesh with [`crate::coverage_metrics`]. `uniform` and `random` get
//! the number of views `setraw-uni-com` chose at the same α. Reports: the α table, the planner
//! ablation, the uniform-vs-ours (PRV-style) comparison, the paper side by side, and a CSV.
//! With datasets, each run's folder holds the plan's views, held-out views and seed points from
//! the prior's surface; with a reconstruction command ([`crate::reconstruct`]) each dataset is
//! trained, rendered and scored (PSNR / SSIM on the held-out views).
//!
//! Movement cost is reported in object radii (path length / object size), the unit of the
//! paper's normalised objects, so the two can be compared.

use nalgebra::Similarity3;
use planner_server::plan::{plan_in_world, PlanConfig, Timings};
use planner_server::planners::PlannerKind;
use planner_server::scene_export::PlanScene;
use planner_server::view_space::ViewSpace;
use protocol::{Camera, Intrinsics, Mesh};
use serde::Serialize;

use crate::coverage_metrics::{coverage, CoverageMetrics, CoverageOptions};
use crate::free_camera::render_frames;
use crate::localization_eval::{
    carve_table_scene, hull_from_references, table_scene, true_center_and_size,
};
use crate::reconstruct::{reconstruct_and_score, ReconstructionScores};
use crate::scene::Scene;

/// Which mesh the planner sees.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
pub enum Prior {
    /// The true mesh.
    Oracle,
    /// The visual-hull proxy from the carving and reference images.
    Hull,
}

impl std::str::FromStr for Prior {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "oracle" => Ok(Self::Oracle),
            "hull" => Ok(Self::Hull),
            other => Err(format!("unknown prior '{other}' (oracle, hull)")),
        }
    }
}

/// What to evaluate.
#[derive(Clone, Debug)]
pub struct EvalConfig {
    /// Objects (catalogue names or files).
    pub objects: Vec<String>,
    /// α values.
    pub alphas: Vec<f64>,
    /// Planners.
    pub planners: Vec<PlannerKind>,
    /// Prior mesh.
    pub prior: Prior,
    /// Base planning configuration (views, grid, ...).
    pub base: PlanConfig,
    /// Metric options.
    pub metrics: CoverageOptions,
    /// Where scene exports and datasets go (`{out}/scenes`, `{out}/datasets`).
    pub out: std::path::PathBuf,
    /// Write a GLB + PNG scene of every setraw-uni-com plan.
    pub scenes: bool,
    /// Write every run's dataset (plan views + held-out test views); `None`: no datasets.
    pub datasets: Option<DatasetOptions>,
    /// A train-and-render command run on every dataset (`sh -c`, see
    /// [`crate::reconstruct`]); its renders go to `{out}/renders/{object}/{run}`.
    pub reconstruct: Option<String>,
}

/// The datasets written per run, for NeRF / 3DGS training and novel-view metrics.
#[derive(Clone, Copy, Debug)]
pub struct DatasetOptions {
    /// Held-out test views (evenly spread on the view hemisphere).
    pub test_views: usize,
    /// Image size.
    pub image_size: (u32, u32),
}

/// One plan's result (a CSV row).
#[derive(Clone, Debug, Serialize)]
pub struct EvalRow {
    /// Object.
    pub object: String,
    /// Planner.
    pub planner: String,
    /// α.
    pub alpha: f64,
    /// Views selected.
    pub views: usize,
    /// Path length / object size.
    pub movement_radii: f64,
    /// Ground-truth metrics.
    pub metrics: CoverageMetrics,
    /// Planning time per stage (ms).
    pub timings_ms: Timings,
    /// Scores of the reconstruction on the held-out views, when a command ran.
    pub reconstruction: Option<ReconstructionScores>,
}

/// Evaluates one object; `on_plan` is called after each plan (progress).
pub fn evaluate_object(
    object: &str,
    config: &EvalConfig,
    on_plan: &dyn Fn(),
) -> Result<Vec<EvalRow>, String> {
    let scene = table_scene(object)?;
    let (prior, center, size) = match config.prior {
        Prior::Oracle => {
            let (c, s) = true_center_and_size(&scene.object);
            (scene.object.clone(), c, s)
        }
        Prior::Hull => hull_prior(&scene, &config.base)?,
    };
    let identity = Similarity3::identity();
    let renderer = scene.renderer();
    let test_frames = match &config.datasets {
        Some(d) => Some(test_frames(&scene, &renderer, d)?),
        None => None,
    };
    let mut rows = Vec::new();
    for &alpha in &config.alphas {
        let mut ours_views = None;
        let ordered: Vec<PlannerKind> = config
            .planners
            .iter()
            .copied()
            .filter(|p| !matches!(p, PlannerKind::Uniform | PlannerKind::Random))
            .chain(
                config
                    .planners
                    .iter()
                    .copied()
                    .filter(|p| matches!(p, PlannerKind::Uniform | PlannerKind::Random)),
            )
            .collect();
        for planner in ordered {
            let mut cfg = PlanConfig {
                alpha,
                planner,
                ..config.base.clone()
            };
            if matches!(planner, PlannerKind::Uniform | PlannerKind::Random) {
                cfg.num_views = Some(ours_views.ok_or_else(|| {
                    "uniform/random are matched to setraw-uni-com: include it".to_string()
                })?);
            }
            let plan = plan_in_world(&prior, center, size, &identity, &cfg)
                .map_err(|e| format!("{object}, {}, α {alpha}: {e}", planner.name()))?;
            if planner == PlannerKind::SetRawUniCom {
                ours_views = Some(plan.selected.len());
            }
            let cameras: Vec<Camera> = plan
                .candidates
                .iter()
                .filter_map(|c| protocol::geometry::isometry_from_row_major(&c.world_from_camera))
                .map(|world_from_camera| Camera {
                    intrinsics: plan.intrinsics,
                    world_from_camera,
                })
                .collect();
            let metrics = coverage(&scene.object, &cameras, &plan.selected, &config.metrics)
                .map_err(|e| e.to_string())?;
            let run = format!("{}_a{alpha}", planner.name());
            if config.scenes && planner == PlannerKind::SetRawUniCom {
                write_scene(
                    &scene,
                    &plan,
                    &prior,
                    &config.out.join("scenes"),
                    object,
                    &run,
                )?;
            }
            let mut reconstruction = None;
            if let (Some(d), Some(test)) = (&config.datasets, &test_frames) {
                let dir = config.out.join("datasets").join(object).join(&run);
                write_run_dataset(&scene, &renderer, &plan, &prior, d, test, &dir)?;
                if let Some(command) = &config.reconstruct {
                    let renders = config.out.join("renders").join(object).join(&run);
                    let labels = [
                        ("OBJECT", object.to_string()),
                        ("PLANNER", planner.name().to_string()),
                        ("ALPHA", alpha.to_string()),
                    ];
                    let report = reconstruct_and_score(command, &dir, &renders, &labels)
                        .map_err(|e| e.to_string())?;
                    reconstruction = Some(ReconstructionScores::from(&report));
                }
            }
            rows.push(EvalRow {
                object: object.into(),
                planner: planner.name().into(),
                alpha,
                views: plan.selected.len(),
                movement_radii: plan.movement_cost / size,
                metrics,
                timings_ms: plan.timings_ms.clone(),
                reconstruction,
            });
            on_plan();
        }
    }
    Ok(rows)
}

/// The held-out test frames of an object: evenly spread views on the hemisphere at 3 × its
/// true radius.
fn test_frames(
    scene: &Scene,
    renderer: &crate::render::Renderer,
    d: &DatasetOptions,
) -> Result<Vec<protocol::dataset::DatasetFrame>, String> {
    let (center, radius) = true_center_and_size(&scene.object);
    let views =
        ViewSpace::hemisphere(center, 3.0 * radius, d.test_views).map_err(|e| e.to_string())?;
    let poses: Vec<_> = views.views.iter().map(|v| v.world_from_camera).collect();
    let intrinsics = Intrinsics::default().scaled_to(d.image_size.0, d.image_size.1);
    Ok(render_frames(renderer, &poses, &intrinsics, &|| {}))
}

/// One run's dataset: the plan's views in visiting order (the training split), the held-out
/// test views, seed points on the prior's surface (what the planner knew) and the true object
/// (`object.obj`).
fn write_run_dataset(
    scene: &Scene,
    renderer: &crate::render::Renderer,
    plan: &planner_server::plan::Plan,
    prior: &Mesh,
    d: &DatasetOptions,
    test: &[protocol::dataset::DatasetFrame],
    dir: &std::path::Path,
) -> Result<(), String> {
    let intrinsics = Intrinsics::default().scaled_to(d.image_size.0, d.image_size.1);
    let poses: Vec<_> = plan
        .path
        .iter()
        .filter_map(|&v| plan.candidates.get(v))
        .filter_map(|c| protocol::geometry::isometry_from_row_major(&c.world_from_camera))
        .collect();
    let frames = render_frames(renderer, &poses, &intrinsics, &|| {});
    let info = protocol::dataset::DatasetInfo {
        units: "m".into(),
        camera_convention: "transform_matrix = camera-to-world, OpenGL camera axes; not re-centred"
            .into(),
        object_center: Some(plan.object_center),
        object_radius: Some(plan.object_size),
        source: format!(
            "osvp sim_agent eval: plan views of planner {}, α {}; {} held-out views",
            plan.planner,
            plan.alpha,
            test.len()
        ),
    };
    let seeds = crate::seed_points::from_mesh(prior, crate::seed_points::SEED_POINT_COUNT);
    let parts = protocol::dataset::DatasetParts {
        intrinsics: &intrinsics,
        train: &frames,
        held_out: test,
        seed_points: (!seeds.is_empty()).then_some(protocol::dataset::SeedPoints {
            points: &seeds,
            source: "the surface of the prior mesh the planner saw",
        }),
        info,
    };
    let object = scene.object.clone();
    let extra = |tmp: &std::path::Path| -> Result<(), String> {
        protocol::mesh_io::write_obj(&object, &tmp.join("object.obj")).map_err(|e| e.to_string())
    };
    protocol::dataset::write_dataset_parts(dir, &parts, &extra)
        .map(drop)
        .map_err(|e| e.to_string())
}

/// `{dir}/{object}_{run}.glb` (proxy, candidates, frusta, path) and a PNG overview render of
/// the same scene on the table.
fn write_scene(
    scene: &Scene,
    plan: &planner_server::plan::Plan,
    prior: &Mesh,
    dir: &std::path::Path,
    object: &str,
    run: &str,
) -> Result<(), String> {
    let export = PlanScene::new(plan, prior).map_err(|e| e.to_string())?;
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let stem = format!("{}_{run}", object.replace(['/', '.'], "_"));
    let glb = export.to_glb().map_err(|e| e.to_string())?;
    let path = dir.join(format!("{stem}.glb"));
    std::fs::write(&path, glb).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut meshes = vec![(export.triangles(), true)];
    if let Some(t) = &scene.table {
        meshes.push((t.clone(), false));
    }
    let renderer = crate::render::Renderer::new(meshes, crate::scene::BACKGROUND, scene.lighting);
    let center = nalgebra::Point3::from(plan.object_center);
    let reach = plan.view_radius.max(plan.object_size);
    let eye = center + nalgebra::Vector3::new(1.6, -2.2, 1.7) * reach;
    let camera = Camera {
        intrinsics: Intrinsics::from_fov(960, 720, 50f64.to_radians()),
        world_from_camera: protocol::look_at(&eye, &center, None),
    };
    let png = protocol::dataset::encode_png(&renderer.render(&camera).image)
        .map_err(|e| e.to_string())?;
    let path = dir.join(format!("{stem}.png"));
    std::fs::write(&path, png).map_err(|e| format!("{}: {e}", path.display()))
}

/// The hull proxy of a table scene from two carving views and three reference renders.
fn hull_prior(
    scene: &Scene,
    base: &PlanConfig,
) -> Result<(Mesh, nalgebra::Point3<f64>, f64), String> {
    let renderer = scene.renderer();
    let setup = carve_table_scene(&renderer, base)?;
    let proxy = hull_from_references(&setup, &renderer, 3)?;
    Ok((proxy, setup.loc.center, setup.loc.size))
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 {
        f64::NAN
    } else {
        s / n as f64
    }
}

fn rows_of<'r>(rows: &'r [EvalRow], planner: &str, alpha: f64) -> Vec<&'r EvalRow> {
    rows.iter()
        .filter(|r| r.planner == planner && r.alpha == alpha)
        .collect()
}

fn alphas(rows: &[EvalRow]) -> Vec<f64> {
    let mut a: Vec<f64> = rows.iter().map(|r| r.alpha).collect();
    a.sort_by(f64::total_cmp);
    a.dedup();
    a
}

/// The α table of `setraw-uni-com`: per object and the mean, views, movement, metrics.
pub fn alpha_table(rows: &[EvalRow]) -> String {
    let mut out = vec![
        "| object | α | views | movement (radii) | coverage@1 | coverage@3 | ≥ 30° spread | views/point | planning (ms) |".to_string(),
        "|---|---|---|---|---|---|---|---|---|".to_string(),
    ];
    let mut objects: Vec<&str> = rows.iter().map(|r| r.object.as_str()).collect();
    objects.dedup();
    for alpha in alphas(rows) {
        let ours = rows_of(rows, "setraw-uni-com", alpha);
        for r in &ours {
            out.push(format!(
                "| {} | {alpha} | {} | {:.2} | {:.3} | {:.3} | {:.3} | {:.2} | {:.0} |",
                r.object,
                r.views,
                r.movement_radii,
                r.metrics.coverage_at_1,
                r.metrics.coverage_at_3,
                r.metrics.triangulated,
                r.metrics.mean_views_per_point,
                r.timings_ms.total
            ));
        }
        if !ours.is_empty() {
            out.push(format!(
                "| **mean** | {alpha} | {:.1} | {:.2} | {:.3} | {:.3} | {:.3} | {:.2} | {:.0} |",
                mean(ours.iter().map(|r| r.views as f64)),
                mean(ours.iter().map(|r| r.movement_radii)),
                mean(ours.iter().map(|r| r.metrics.coverage_at_1)),
                mean(ours.iter().map(|r| r.metrics.coverage_at_3)),
                mean(ours.iter().map(|r| r.metrics.triangulated)),
                mean(ours.iter().map(|r| r.metrics.mean_views_per_point)),
                mean(ours.iter().map(|r| r.timings_ms.total)),
            ));
        }
    }
    out.join("\n")
}

/// The planner ablation: mean over objects per planner and α.
pub fn ablation_table(rows: &[EvalRow]) -> String {
    let mut out = vec![
        "| α | planner | views | movement (radii) | coverage@1 | coverage@3 | ≥ 30° spread | views/point |".to_string(),
        "|---|---|---|---|---|---|---|---|".to_string(),
    ];
    let mut planners: Vec<&str> = Vec::new();
    for r in rows {
        if !planners.contains(&r.planner.as_str()) {
            planners.push(&r.planner);
        }
    }
    for alpha in alphas(rows) {
        for p in &planners {
            let rs = rows_of(rows, p, alpha);
            if rs.is_empty() {
                continue;
            }
            out.push(format!(
                "| {alpha} | {p} | {:.1} | {:.2} | {:.3} | {:.3} | {:.3} | {:.2} |",
                mean(rs.iter().map(|r| r.views as f64)),
                mean(rs.iter().map(|r| r.movement_radii)),
                mean(rs.iter().map(|r| r.metrics.coverage_at_1)),
                mean(rs.iter().map(|r| r.metrics.coverage_at_3)),
                mean(rs.iter().map(|r| r.metrics.triangulated)),
                mean(rs.iter().map(|r| r.metrics.mean_views_per_point)),
            ));
        }
    }
    out.join("\n")
}

/// Our α = 1, 6, 10, 15 view counts and movement costs (mean over objects) beside the paper's
/// (the paper's simulation: 10 HomebrewedDB objects, normalised to radius 1, 144 views at radius 3).
pub fn paper_table(rows: &[EvalRow]) -> String {
    const PAPER: [(f64, f64, f64); 4] = [
        (1.0, 6.2, 19.09),
        (6.0, 20.9, 36.18),
        (10.0, 32.0, 42.04),
        (15.0, 45.8, 47.47),
    ];
    let mut out = vec![
        "| α | views (ours) | views (paper) | movement, radii (ours) | movement (paper) |"
            .to_string(),
        "|---|---|---|---|---|".to_string(),
    ];
    for (alpha, views, movement) in PAPER {
        let ours = rows_of(rows, "setraw-uni-com", alpha);
        let (v, m) = if ours.is_empty() {
            ("not run".to_string(), "not run".to_string())
        } else {
            (
                format!("{:.1}", mean(ours.iter().map(|r| r.views as f64))),
                format!("{:.2}", mean(ours.iter().map(|r| r.movement_radii))),
            )
        };
        out.push(format!("| {alpha} | {v} | {views} | {m} | {movement} |"));
    }
    out.join("\n")
}

/// One CSV record (flat: the `csv` crate writes no nested structs).
#[derive(Serialize)]
struct CsvRecord<'r> {
    object: &'r str,
    planner: &'r str,
    alpha: f64,
    views: usize,
    movement_radii: f64,
    observable: usize,
    coverage_at_1: f64,
    coverage_at_3: f64,
    triangulated: f64,
    mean_views_per_point: f64,
    surface_ms: f64,
    visibility_ms: f64,
    complexity_ms: f64,
    covering_ms: f64,
    path_ms: f64,
    total_ms: f64,
    /// Empty without a reconstruction, `inf` for identical renders.
    psnr: Option<f64>,
    masked_psnr: Option<f64>,
    ssim: Option<f64>,
}

/// All rows as CSV (a header, one record per row; reconstruction columns empty when none ran).
pub fn csv(rows: &[EvalRow]) -> Result<String, csv::Error> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in rows {
        let t = &r.timings_ms;
        let rec = r.reconstruction.as_ref();
        w.serialize(CsvRecord {
            object: &r.object,
            planner: &r.planner,
            alpha: r.alpha,
            views: r.views,
            movement_radii: r.movement_radii,
            observable: r.metrics.observable,
            coverage_at_1: r.metrics.coverage_at_1,
            coverage_at_3: r.metrics.coverage_at_3,
            triangulated: r.metrics.triangulated,
            mean_views_per_point: r.metrics.mean_views_per_point,
            surface_ms: t.surface,
            visibility_ms: t.visibility,
            complexity_ms: t.complexity,
            covering_ms: t.covering,
            path_ms: t.path,
            total_ms: t.total,
            psnr: rec.map(|s| s.psnr),
            masked_psnr: rec.and_then(|s| s.masked_psnr),
            ssim: rec.map(|s| s.ssim),
        })?;
    }
    let bytes = w.into_inner().map_err(|e| e.into_error())?;
    String::from_utf8(bytes).map_err(|e| csv::Error::from(std::io::Error::other(e)))
}

/// The paper's qualitative findings checked on these rows, one line each with the numbers.
pub fn findings(rows: &[EvalRow]) -> String {
    let a = alphas(rows);
    let mut out = Vec::new();
    let views_at =
        |p: &str, alpha: f64| mean(rows_of(rows, p, alpha).iter().map(|r| r.views as f64));
    let series: Vec<f64> = a.iter().map(|&x| views_at("setraw-uni-com", x)).collect();
    if series.len() >= 2 {
        let grows = series.windows(2).all(|w| w[1] >= w[0]);
        out.push(format!(
            "- Views grow with α: {} (setraw-uni-com, mean views {}).",
            if grows { "yes" } else { "no" },
            a.iter()
                .zip(&series)
                .map(|(x, v)| format!("α {x}: {v:.1}"))
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    for &alpha in &a {
        let metric = |p: &str| {
            let rs = rows_of(rows, p, alpha);
            (
                mean(rs.iter().map(|r| r.metrics.coverage_at_3)),
                mean(rs.iter().map(|r| r.metrics.triangulated)),
            )
        };
        let ours = metric("setraw-uni-com");
        for other in ["uniform", "random", "uni-com"] {
            if rows_of(rows, other, alpha).is_empty() || ours.0.is_nan() {
                continue;
            }
            let theirs = metric(other);
            let note = if other == "uni-com" {
                format!(
                    " (uni-com chose {:.1} views vs {:.1})",
                    views_at(other, alpha),
                    views_at("setraw-uni-com", alpha)
                )
            } else {
                " at the same number of views".to_string()
            };
            out.push(format!(
                "- α {alpha}: setraw-uni-com vs {other}{note}: coverage@3 {:.3} vs {:.3}, ≥ 30° spread {:.3} vs {:.3} — {}.",
                ours.0,
                theirs.0,
                ours.1,
                theirs.1,
                if ours.0 >= theirs.0 {
                    "ours higher or equal on coverage@3"
                } else {
                    "ours lower on coverage@3"
                }
            ));
        }
    }
    out.join("\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(object: &str, planner: &str, alpha: f64, views: usize, cov3: f64) -> EvalRow {
        EvalRow {
            object: object.into(),
            planner: planner.into(),
            alpha,
            views,
            movement_radii: views as f64,
            metrics: CoverageMetrics {
                observable: 100,
                coverage_at_1: 1.0,
                coverage_at_3: cov3,
                triangulated: 0.5,
                mean_views_per_point: 2.0,
            },
            timings_ms: Timings::default(),
            reconstruction: None,
        }
    }

    #[test]
    fn tables_average_over_objects_and_findings_follow_the_numbers() {
        let rows = vec![
            row("a", "setraw-uni-com", 1.0, 6, 0.3),
            row("b", "setraw-uni-com", 1.0, 8, 0.5),
            row("a", "uniform", 1.0, 6, 0.2),
            row("b", "uniform", 1.0, 8, 0.2),
            row("a", "setraw-uni-com", 6.0, 20, 0.9),
            row("b", "setraw-uni-com", 6.0, 30, 0.9),
            row("a", "uniform", 6.0, 20, 0.95),
            row("b", "uniform", 6.0, 30, 0.95),
        ];
        let paper = paper_table(&rows);
        assert!(
            paper.contains("| 1 | 7.0 | 6.2 | 7.00 | 19.09 |"),
            "{paper}"
        );
        assert!(paper.contains("| 10 | not run |"), "{paper}");
        let f = findings(&rows);
        assert!(f.contains("Views grow with α: yes"), "{f}");
        assert!(f.contains("α 1: setraw-uni-com vs uniform"), "{f}");
        let lines: Vec<&str> = f.lines().collect();
        assert!(
            lines[1].ends_with("ours higher or equal on coverage@3."),
            "{f}"
        );
        assert!(lines[2].ends_with("ours lower on coverage@3."), "{f}");
        let text = csv(&rows).expect("csv");
        assert_eq!(text.lines().count(), 1 + rows.len());
        let mut reader = csv::Reader::from_reader(text.as_bytes());
        let header = reader.headers().expect("header").clone();
        assert_eq!(&header[0], "object");
        assert_eq!(&header[16], "psnr");
        let first = reader.records().next().expect("a record").expect("parses");
        assert_eq!(&first[1], "setraw-uni-com");
        assert_eq!(first[3].parse::<usize>().expect("views"), 6);
        assert_eq!(&first[16], "", "no reconstruction ran");
        assert!(ablation_table(&rows).contains("| 6 | uniform | 25.0 |"));
    }
}
