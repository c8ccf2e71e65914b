//! Masks without the robot's help, and reference views along the object's own axes.
//!
//! 1. A simulated camera that gives no masks, with exposure noise and pose jitter: the empty
//!    cell is calibrated with `calibrate_background` through the arm, the object's captures are
//!    segmented against it, and localization from those masks stays within the README's
//!    2-view localization figures and close to localization from the simulator's masks.
//! 2. An elongated box turned in the world: the reference axes follow its long side.
//! 3. Calibration skips the poses no motion reaches, fails when none is, and writes nothing
//!    when stopped.

use nalgebra::{Isometry3, Vector3};
use planner_server::localization::{localize, CarvingConfig, Silhouette};
use protocol::{Camera, Intrinsics};
use robot_agent::collision::{CollisionChecker, Environment, Table};
use robot_agent::motion::{MotionConfig, MotionPlanner};
use robot_agent::segmentation::{calibrate_background, Backgrounds, SegmentationConfig};
use robot_agent::Robot;
use sim_agent::localization_eval::{overview_cameras, table_region, true_center_and_size};
use sim_agent::scene::{Placement, Scene};
use sim_agent::sim_arm::CaptureNoise;
use sim_agent::workcell::{Workcell, WorkcellConfig};

/// The README's localization table, 2 views (mean over the asset objects): centre error and
/// size error, % of the true size.
const TABLE_CENTER_ERROR_2_VIEWS: f64 = 9.67;
const TABLE_SIZE_ERROR_2_VIEWS: f64 = 19.17;

fn iou(a: &protocol::Mask, b: &protocol::Mask) -> f64 {
    let (mut i, mut u) = (0usize, 0usize);
    for (x, y) in a.data.iter().zip(&b.data) {
        let (x, y) = (*x != 0, *y != 0);
        i += usize::from(x && y);
        u += usize::from(x || y);
    }
    i as f64 / u.max(1) as f64
}

#[test]
fn segmented_masks_localize_like_the_simulators() {
    // The server's default carving region and poses (the ones a UR5 at the origin reaches).
    let region = table_region([0.5, 0.0], 0.22, 0.35);
    let intrinsics = Intrinsics::default().scaled_to(320, 240);
    let cameras = overview_cameras(&region, 0.45, 2, intrinsics);
    let poses: Vec<Isometry3<f64>> = cameras.iter().map(|c| c.world_from_camera).collect();
    let dir = tempfile::tempdir().expect("tempdir");
    for (trial, (xy, yaw)) in [([0.5, 0.0], 0.4), ([0.53, -0.03], 2.0)].iter().enumerate() {
        let mut config = WorkcellConfig::ur5_default("generated");
        config.placement = Placement {
            xy: *xy,
            rpy: [0.0, 0.0, *yaw],
            radius: 0.09,
        };
        let cell = Workcell::new(config).expect("cell");
        let mut arm = cell.sim_arm(intrinsics);
        arm.masks = false;
        arm.noise = Some(CaptureNoise {
            exposure: 0.06,
            pixel_sigma: 2.0,
            // Up to 1.5 px at this focal length, in the calibration as in the captures: the
            // background is up to 3 px off.
            jitter: 1.5 / intrinsics.fx,
            seed: 7 + trial as u64,
        });
        // Calibration: the object out of the cell.
        arm.object_present = false;
        let calib = dir.path().join(format!("trial{trial}"));
        let written = calibrate_background(
            &mut arm,
            &robot_agent::cell::Cell::default(),
            &MotionConfig::default(),
            &poses,
            &calib,
        )
        .expect("calibrates");
        assert_eq!(written.views.len(), poses.len());
        assert!(calib.join("backgrounds.json").is_file());
        assert!(calib.join("view_000.png").is_file());
        let backgrounds = Backgrounds::load(&calib).expect("loads");
        // The object back in; captures without masks, segmented.
        arm.object_present = true;
        let checker = CollisionChecker::new(
            cell.arm.clone(),
            &Environment {
                table: Some(Table::default()),
                object: None,
                fixtures: Vec::new(),
            },
        )
        .expect("checker");
        let planner = MotionPlanner::new(&checker, MotionConfig::default(), None);
        let seg_config = SegmentationConfig::default();
        let mut segmented = Vec::new();
        let mut simulated = Vec::new();
        for camera in &cameras {
            let current = arm.joints().expect("joints");
            let (_, motion) = planner
                .plan_to_camera_pose(&current, &camera.world_from_camera)
                .expect("reachable");
            arm.execute(&motion.trajectory).expect("executes");
            // The simulator's mask of the very image (rendered at the jittered pose), then the
            // image as a real camera gives it: no mask.
            arm.masks = true;
            let mut capture = arm.capture().expect("captures");
            arm.masks = false;
            let truth = capture.mask.take().expect("sim mask");
            let mask = backgrounds
                .mask_for(&capture, &seg_config)
                .expect("a background at this pose")
                .expect("segments");
            let overlap = iou(&mask, &truth);
            eprintln!("trial {trial}: IoU {overlap:.3}");
            assert!(overlap > 0.85, "trial {trial}: IoU {overlap:.3}");
            segmented.push(Silhouette {
                camera: capture.camera,
                mask,
            });
            simulated.push(Silhouette {
                camera: capture.camera,
                mask: truth,
            });
        }
        let (true_center, true_size) = true_center_and_size(&cell.scene.object);
        let carving = CarvingConfig::default();
        let seg = localize(&segmented, &region, &carving).expect("localizes from computed masks");
        let sim = localize(&simulated, &region, &carving).expect("localizes from sim masks");
        let center_error = (seg.center - true_center).norm() / true_size * 100.0;
        let size_error = (seg.size / true_size - 1.0).abs() * 100.0;
        let sim_center_error = (sim.center - true_center).norm() / true_size * 100.0;
        let sim_size_error = (sim.size / true_size - 1.0).abs() * 100.0;
        eprintln!(
            "trial {trial}: computed masks centre {center_error:.2} % size {size_error:.2} %; sim masks {sim_center_error:.2} % / {sim_size_error:.2} %"
        );
        // Within the table's 2-view figures, or, where the object is beyond them already with
        // the simulator's masks (the generated object is round: two cones bound a ball only to
        // √2 of its radius, the table's soccer-ball case), no worse than those.
        assert!(
            center_error <= TABLE_CENTER_ERROR_2_VIEWS.max(sim_center_error + 1.0),
            "{center_error}"
        );
        assert!(
            size_error <= TABLE_SIZE_ERROR_2_VIEWS.max(sim_size_error + 1.0),
            "{size_error}"
        );
        // And close to what the simulator's masks give.
        assert!((seg.center - sim.center).norm() / true_size * 100.0 <= 3.0);
        assert!((seg.size - sim.size).abs() / true_size * 100.0 <= 5.0);
    }
}

#[test]
fn reference_axes_follow_a_turned_elongated_object() {
    let model = protocol::shapes::cuboid([0.24, 0.06, 0.05]);
    let yaw: f64 = 0.7;
    let scene = Scene::on_table(
        &model,
        protocol::assets::UpAxis::Z,
        &Placement {
            xy: [0.5, 0.0],
            rpy: [0.0, 0.0, yaw],
            radius: 0.12,
        },
    )
    .expect("scene");
    let renderer = scene.renderer();
    let region = table_region([0.5, 0.0], 0.25, 0.35);
    let cameras: Vec<Camera> = overview_cameras(&region, 0.55, 2, Intrinsics::default());
    let carving: Vec<robot_agent::Capture> = cameras
        .iter()
        .map(|camera| {
            let frame = renderer.render(camera);
            robot_agent::Capture {
                image: frame.image,
                mask: Some(frame.mask),
                camera: *camera,
            }
        })
        .collect();
    let (center, size) = true_center_and_size(&scene.object);
    let axes = robot_agent::agent::reference_axes(&carving, &center, size, 0.0);
    let long = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    assert!(
        axes[0].dot(&long).abs() > 0.97,
        "x axis {:?} vs the box's long side {long:?}",
        axes[0]
    );
    assert_eq!(axes[2], Vector3::z());
    // The side views then look at the box's faces, not along the world axes: of candidates
    // around the object, the chosen "left-or-right" view is the one along ±y of the object.
    let directions: Vec<Vector3<f64>> = (0..36)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / 36.0;
            Vector3::new(a.cos(), a.sin(), 0.3)
        })
        .chain(std::iter::once(Vector3::z()))
        .collect();
    let reachable = vec![true; directions.len()];
    let chosen = robot_agent::reference_views::reference_views(&directions, &reachable, &axes, 3);
    let side = directions[chosen[1]].xy().normalize();
    let across = Vector3::new(-yaw.sin(), yaw.cos(), 0.0).xy();
    assert!(side.dot(&across).abs() > 0.98, "{side:?}");
    // Without masks no footprint: the world axes.
    let bare: Vec<robot_agent::Capture> = carving
        .into_iter()
        .map(|c| robot_agent::Capture { mask: None, ..c })
        .collect();
    let world = robot_agent::agent::reference_axes(&bare, &center, size, 0.0);
    assert_eq!(world[0], Vector3::x());
}

#[test]
fn calibration_skips_unreachable_poses_and_stops_when_asked() {
    use robot_agent::segmentation::{calibrate_background_with, CalibrationStep};
    use robot_agent::StopSignal;
    use std::cell::RefCell;
    let intrinsics = Intrinsics::default().scaled_to(80, 60);
    let cell = Workcell::new(WorkcellConfig::ur5_default("generated")).expect("cell");
    let mut arm = cell
        .empty_sim_arm(intrinsics)
        .expect("the empty cell's arm");
    let region = table_region([0.5, 0.0], 0.22, 0.35);
    let reachable = overview_cameras(&region, 0.45, 1, intrinsics)[0].world_from_camera;
    let far = Isometry3::from_parts(
        nalgebra::Translation3::new(5.0, 0.0, 1.0),
        reachable.rotation,
    );
    let dir = tempfile::tempdir().expect("tempdir");
    let steps = RefCell::new(Vec::new());
    let calib = calibrate_background_with(
        &mut arm,
        &robot_agent::cell::Cell::default(),
        &MotionConfig::default(),
        &[far, reachable],
        dir.path(),
        &StopSignal::default(),
        &mut |step| {
            steps.borrow_mut().push(match step {
                CalibrationStep::Taken { index, .. } => (index, true),
                CalibrationStep::Skipped { index, .. } => (index, false),
            })
        },
    )
    .expect("one pose is reachable");
    assert_eq!(steps.into_inner(), vec![(0, false), (1, true)]);
    assert_eq!(calib.taken, vec![1]);
    assert_eq!(calib.skipped.len(), 1);
    assert_eq!(calib.skipped[0].0, 0);
    assert_eq!(
        Backgrounds::load(dir.path()).expect("written").views.len(),
        1
    );
    // The background is the empty cell: the object, back in, is found against it.
    let mut with_object = cell.sim_arm(intrinsics);
    let current = with_object.joints().expect("joints");
    let checker = CollisionChecker::new(
        cell.arm.clone(),
        &Environment {
            table: Some(Table::default()),
            object: None,
            fixtures: Vec::new(),
        },
    )
    .expect("checker");
    let planner = MotionPlanner::new(&checker, MotionConfig::default(), None);
    let (_, motion) = planner
        .plan_to_camera_pose(&current, &reachable)
        .expect("reachable");
    with_object.execute(&motion.trajectory).expect("executes");
    let truth = with_object
        .capture()
        .expect("captures")
        .mask
        .expect("sim mask");
    with_object.masks = false;
    let capture = with_object.capture().expect("captures");
    let mask = calib
        .backgrounds
        .mask_for(&capture, &SegmentationConfig::default())
        .expect("a background at this pose")
        .expect("segments");
    assert!(iou(&mask, &truth) > 0.9, "IoU {}", iou(&mask, &truth));

    // Nothing reachable, or a stop: an error, nothing written.
    let empty = tempfile::tempdir().expect("tempdir");
    let err = calibrate_background_with(
        &mut arm,
        &robot_agent::cell::Cell::default(),
        &MotionConfig::default(),
        &[far],
        empty.path(),
        &StopSignal::default(),
        &mut |_| {},
    )
    .expect_err("unreachable");
    assert!(err.to_string().contains("none of the 1 poses"), "{err}");
    let stop = StopSignal::default();
    stop.request_stop();
    let err = calibrate_background_with(
        &mut arm,
        &robot_agent::cell::Cell::default(),
        &MotionConfig::default(),
        &[reachable, far],
        empty.path(),
        &stop,
        &mut |_| {},
    )
    .expect_err("stopped");
    assert!(err.to_string().contains("stopped after 0 of 2"), "{err}");
    assert!(!empty.path().join("backgrounds.json").exists());
}
