//! Masks without the robot's help, end to end with the product's binary: a simulated camera
//! that gives no masks (`[sim] masks = false`) and `[masks] source = "backgrounds"`.
//!
//! 1. `robot_agent run` without a calibration refuses to start, naming the subcommand.
//! 2. `robot_agent calibrate-background` takes the empty cell at the server's carving poses;
//!    `robot_agent run` then completes a job whose carving silhouettes are segmented (the
//!    server localizes from them). Its reference and plan views lie around the localized
//!    object, where no background was taken: the dataset's frames come without masks.
//! 3. `calibrate-background --view-space` around the object that job localized (the object
//!    has not moved) adds those views; the next job's dataset frames all carry segmented masks
//!    that cover the object and little else.

use std::path::Path;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Matrix4, Vector4};
use planner_server::localization::{overview_poses, CarvingRegion};
use planner_server::server::start;
use protocol::messages::JobStage;
use robot_agent::config::RobotConfig;
use robot_agent::segmentation::Backgrounds;

fn robot_toml(server: &str, dataset: &str) -> String {
    let head = osvp_tests::robot_toml_head("cell-seg", "sim", server);
    format!(
        r#"{head}
[agent]
dataset_dir = "{dataset}"
jobs = 1

[masks]
source = "backgrounds"

[sim]
masks = false
world_dir = "world"
"#
    )
}

fn robot_agent(args: &[&str]) -> Output {
    let output = Command::new(osvp_tests::workspace_binary("robot_agent"))
        .args(args)
        .env("RUST_LOG", "info")
        .output()
        .expect("robot_agent starts");
    eprintln!(
        "robot_agent {}:\n{}",
        args.join(" "),
        String::from_utf8_lossy(&output.stdout)
    );
    output
}

/// `robot_agent run` for one job, with its log shown when it fails or hangs.
fn run_one_job(config: &Path, log: &Path) -> f64 {
    let started = Instant::now();
    let mut agent = Command::new(osvp_tests::workspace_binary("robot_agent"))
        .args(["run", "--config", config.to_str().expect("utf-8")])
        .env("RUST_LOG", "info")
        .stderr(std::fs::File::create(log).expect("log"))
        .spawn()
        .expect("robot_agent starts");
    let status = loop {
        if let Some(status) = agent.try_wait().expect("wait") {
            break status;
        }
        if started.elapsed() > Duration::from_secs(400) {
            let _ = agent.kill();
            panic!(
                "robot_agent did not finish: {}",
                std::fs::read_to_string(log).unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let text = std::fs::read_to_string(log).unwrap_or_default();
    assert!(status.success(), "robot_agent failed:\n{text}");
    assert!(text.contains("segmented against"), "{text}");
    started.elapsed().as_secs_f64()
}

/// Every frame of the dataset has a mask that is neither empty nor the whole image, holds
/// (within a pixel) the object's vertices that project into the frame, and overlaps the
/// simulator's own mask of that view (`truth`) by an IoU above 0.9.
fn check_segmented_dataset(
    dir: &Path,
    mesh: &protocol::Mesh,
    truth: &dyn Fn(&Isometry3<f64>) -> protocol::Mask,
) {
    let t = protocol::dataset::read_transforms(dir).expect("transforms.json");
    assert!(!t.frames.is_empty());
    let (w, h) = (t.w as usize, t.h as usize);
    for frame in &t.frames {
        let rel = frame.mask_path.as_deref().expect("every frame has a mask");
        let path = dir.join(rel);
        assert!(path.is_file(), "{}", path.display());
        let img = protocol::mesh_io::load_texture(&path, &protocol::mesh_io::LoadLimits::default())
            .expect("mask png");
        assert_eq!((img.width as usize, img.height as usize), (w, h));
        let mask: Vec<bool> = img.rgb.chunks_exact(3).map(|c| c[0] > 0).collect();
        let fraction = mask.iter().filter(|&&m| m).count() as f64 / (w * h) as f64;
        assert!(
            fraction > 0.005 && fraction < 0.6,
            "{rel}: {:.1} % of the image is object",
            fraction * 100.0
        );
        let m = frame.transform_matrix;
        let w2c = Matrix4::from_fn(|r, c| m[r][c])
            .try_inverse()
            .expect("invertible");
        let (mut inside, mut total) = (0usize, 0usize);
        for p in mesh.positions.iter().step_by(7) {
            let q = w2c * Vector4::new(p.x, p.y, p.z, 1.0);
            let (x, y, z) = (q.x, -q.y, -q.z);
            if z <= 0.0 {
                continue;
            }
            let (u, v) = (t.fl_x * x / z + t.cx, t.fl_y * y / z + t.cy);
            if u < 0.0 || v < 0.0 || u >= w as f64 || v >= h as f64 {
                continue;
            }
            total += 1;
            let (i, j) = (u as i64, v as i64);
            inside += usize::from((-1..=1).any(|dy| {
                (-1..=1).any(|dx| {
                    let (a, b) = (i + dx, j + dy);
                    a >= 0
                        && b >= 0
                        && (a as usize) < w
                        && (b as usize) < h
                        && mask[b as usize * w + a as usize]
                })
            }));
        }
        assert!(total > 0, "{rel}: the object is not in view");
        let covered = inside as f64 / total as f64;
        assert!(
            covered >= 0.98,
            "{rel}: {inside} of {total} vertices in the mask"
        );
        // transform_matrix is camera-to-world in OpenGL axes; the flip is its own inverse.
        let cv = Matrix4::from_fn(|r, c| m[r][c]) * protocol::geometry::opengl_from_opencv();
        let world_from_camera =
            protocol::geometry::isometry_from_row_major(&protocol::geometry::to_row_major(&cv))
                .expect("a rigid pose");
        let truth = truth(&world_from_camera);
        let (mut i, mut u) = (0usize, 0usize);
        for (a, b) in mask.iter().zip(&truth.data) {
            let b = *b != 0;
            i += usize::from(*a && b);
            u += usize::from(*a || b);
        }
        let iou = i as f64 / u.max(1) as f64;
        eprintln!(
            "{rel}: {:.1} % of the image, {:.1} % of the object's vertices inside, IoU {iou:.3} with the simulator's mask",
            fraction * 100.0,
            covered * 100.0
        );
        assert!(iou > 0.9, "{rel}: IoU {iou:.3}");
    }
}

#[test]
fn calibrated_backgrounds_give_the_masks_a_plain_camera_lacks() {
    let state = tempfile::tempdir().expect("tempdir");
    let out = tempfile::tempdir().expect("tempdir");
    let endpoint = osvp_tests::free_loopback_endpoint();
    let server_config = osvp_tests::test_server_config(&endpoint, state.path());
    let server = start(server_config.clone()).expect("server starts");
    let config = out.path().join("robot.toml");
    let config_arg = config.to_str().expect("utf-8");
    std::fs::write(&config, robot_toml(&endpoint, "dataset1")).expect("toml");

    // 1. Required, not there yet: refused at start.
    let refused = robot_agent(&["run", "--config", config_arg]);
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(err.contains("calibrate-background"), "{err}");

    // 2. The carving poses: exactly the server's.
    let t0 = Instant::now();
    let calibrated = robot_agent(&["calibrate-background", "--config", config_arg]);
    assert!(
        calibrated.status.success(),
        "{}",
        String::from_utf8_lossy(&calibrated.stderr)
    );
    eprintln!(
        "calibrate-background (carving poses) took {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    let stdout = String::from_utf8_lossy(&calibrated.stdout);
    assert!(stdout.contains("wrote 2 empty-cell views"), "{stdout}");
    let folder = out.path().join("backgrounds");
    let backgrounds = Backgrounds::load(&folder).expect("the folder beside the config");
    let region = CarvingRegion::in_front_of(
        &Isometry3::identity(),
        server_config.region_center_in_base,
        server_config.region_half,
        server_config.region_height,
    );
    let expected = overview_poses(
        &region,
        0.0,
        server_config.carving_distance,
        server_config.carving_views,
    );
    assert_eq!(backgrounds.views.len(), expected.len());
    for (view, pose) in backgrounds.views.iter().zip(&expected) {
        let d = pose.inverse() * view.world_from_camera;
        assert!(d.translation.vector.norm() < 1e-6 && d.rotation.angle() < 1e-6);
    }

    let first_s = run_one_job(&config, &out.path().join("run1.log"));
    let jobs = server.jobs();
    assert_eq!(jobs.len(), 1);
    assert_eq!(jobs[0].stage, JobStage::Done, "{:?}", jobs[0]);
    let dataset1 = out.path().join("dataset1");
    let t1 = protocol::dataset::read_transforms(&dataset1).expect("transforms.json");
    let masked = t1.frames.iter().filter(|f| f.mask_path.is_some()).count();
    eprintln!(
        "job 1 done in {first_s:.1} s: {masked} of {} dataset frames with masks (the views around the localized object were not calibrated)",
        t1.frames.len()
    );

    // 3. The view space around what job 1 localized.
    let info = t1.osvp.as_ref().expect("osvp facts");
    let center = info.object_center.expect("centre");
    let radius = info.object_radius.expect("radius");
    // `{}` writes the shortest text that reads back as the same f64: the very view space.
    let object = format!("{},{},{}", center[0], center[1], center[2]);
    let size = format!("{radius}");
    let views = server_config.plan.views.to_string();
    let factor = server_config.plan.radius_factor.to_string();
    let t0 = Instant::now();
    let calibrated = robot_agent(&[
        "calibrate-background",
        "--config",
        config_arg,
        "--view-space",
        "--object",
        &object,
        "--size",
        &size,
        "--views",
        &views,
        "--radius-factor",
        &factor,
    ]);
    assert!(
        calibrated.status.success(),
        "{}",
        String::from_utf8_lossy(&calibrated.stderr)
    );
    eprintln!(
        "calibrate-background --view-space took {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    let all = Backgrounds::load(&folder).expect("reads");
    assert!(all.views.len() > 2 + 8, "{} views", all.views.len());

    std::fs::write(&config, robot_toml(&endpoint, "dataset2")).expect("toml");
    // The server refuses a robot's second job within `min_job_interval_ms`.
    std::thread::sleep(Duration::from_millis(server_config.min_job_interval_ms));
    let second_s = run_one_job(&config, &out.path().join("run2.log"));
    let jobs = server.jobs();
    assert_eq!(jobs.len(), 2);
    assert!(jobs.iter().all(|j| j.stage == JobStage::Done), "{jobs:?}");
    let dataset2 = out.path().join("dataset2");
    let t2 = protocol::dataset::read_transforms(&dataset2).expect("transforms.json");
    let info2 = t2.osvp.as_ref().expect("osvp facts");
    assert_eq!(
        (info2.object_center, info2.object_radius),
        (Some(center), Some(radius)),
        "the unmoved object localizes the same from the same segmented carving views"
    );
    eprintln!(
        "job 2 done in {second_s:.1} s: {} dataset frames",
        t2.frames.len()
    );
    let mesh = protocol::mesh_io::load_mesh(&out.path().join("world/object.obj")).expect("object");
    // The simulator's exact masks of the same world, for comparison.
    let loaded = RobotConfig::load(&config).expect("the config loads");
    let cell = sim_agent::sim_driver::sim_workcell(&loaded).expect("the sim world");
    let truth = |world_from_camera: &Isometry3<f64>| {
        cell.renderer
            .render(&protocol::Camera {
                intrinsics: loaded.intrinsics,
                world_from_camera: *world_from_camera,
            })
            .mask
    };
    check_segmented_dataset(&dataset2, &mesh, &truth);
    // And the pose check every dataset passes (every object vertex in its frame's mask).
    std::fs::copy(
        out.path().join("world/object.obj"),
        dataset2.join("object.obj"),
    )
    .expect("object.obj");
    // Job ids end in a zero-padded counter: the later job sorts last.
    let job2 = jobs.iter().max_by_key(|j| j.job.clone()).expect("two jobs");
    osvp_tests::check_dataset(
        &dataset2,
        "transforms.json",
        job2.references + job2.captured,
    );
    server.stop();
}
