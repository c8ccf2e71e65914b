//! The UR5 at a realistic table layout: reachability of the 144 candidate views, collision-free
//! motions between them executed by the simulated arm, and posed captures that see the object.

use robot_agent::chain::pose_error;
use robot_agent::motion::{MotionConfig, MotionPlanner};
use robot_agent::Robot;
use sim_agent::workcell::{Workcell, WorkcellConfig};

#[test]
fn ur5_reaches_views_and_moves_between_them_collision_free() {
    let cell = Workcell::new(WorkcellConfig::ur5_default("generated")).expect("cell");
    let reach = cell.reachability();
    assert_eq!(reach.views.len(), 144);
    let count = reach.count();
    // Views behind/below the object on the far side and those too close to the base fail;
    // most of the hemisphere in front of the arm is reachable.
    assert!(count > 60 && count < 144, "{count} reachable");
    for (view, r) in cell.view_space.views.iter().zip(&reach.views) {
        if let Some(q) = &r.joints {
            let e = pose_error(&cell.arm.world_from_camera(q), &view.world_from_camera);
            assert!(e.norm() < 1e-6, "the configuration reaches its view");
            assert!(cell.checker.is_free(q, cell.config.clearance));
        }
    }

    // Visit a handful of reachable views in order through the Robot trait.
    let mut robot = cell.sim_arm(protocol::Intrinsics::default().scaled_to(160, 120));
    let planner = MotionPlanner::new(
        &cell.checker,
        MotionConfig::default(),
        Some((cell.view_space.center, cell.safety_radius)),
    );
    let targets: Vec<(usize, Vec<f64>)> = reach
        .views
        .iter()
        .enumerate()
        .filter_map(|(i, v)| v.joints.clone().map(|q| (i, q)))
        .step_by(9)
        .collect();
    assert!(targets.len() >= 6);
    let mut failures = 0;
    for (index, q) in &targets {
        let current = robot.joints().expect("joints");
        let motion = match planner.plan(&current, q) {
            Ok(m) => m,
            Err(e) => {
                eprintln!("view {index}: {e}");
                failures += 1;
                continue;
            }
        };
        // Fine validation of the whole timed path with zero margin.
        let samples = 1000;
        for k in 0..=samples {
            let t = motion.duration * k as f64 / samples as f64;
            assert!(cell.checker.is_free(&motion.trajectory.sample(t), 0.0));
        }
        robot
            .execute(&motion.trajectory)
            .expect("the sim arm accepts a free path");
        let capture = robot.capture().expect("capture");
        let view = &cell.view_space.views[*index];
        let e = pose_error(&capture.camera.world_from_camera, &view.world_from_camera);
        assert!(e.norm() < 1e-6, "captured at the planned view");
        let mask = capture.mask.expect("sim mask");
        let seen = mask.data.iter().filter(|&&m| m != 0).count();
        assert!(seen > 100, "the object is in view ({seen} px)");
        // The object centre projects near the image centre (views look at it).
        let c = capture
            .camera
            .project_world(&cell.view_space.center)
            .expect("in front");
        assert!(
            (c.x - 80.0).abs() < 20.0 && (c.y - 60.0).abs() < 20.0,
            "{c}"
        );
    }
    assert!(failures <= 1, "{failures} motions failed");
    // A trajectory that does not start at the current joints is refused.
    let current = robot.joints().expect("joints");
    let mut elsewhere = current.clone();
    elsewhere[0] += 0.5;
    let traj = robot_agent::motion::Trajectory::rest_to_rest(
        vec![elsewhere, current],
        &[1.0; 6],
        &[1.0; 6],
    );
    assert!(robot.execute(&traj).is_err());
}

#[test]
fn xarm6_from_urdf_reaches_views_in_the_same_cell() {
    let path = protocol::assets::assets_dir().join(protocol::assets::XARM6_URDF);
    if !path.is_file() {
        eprintln!("skipping: {} not installed", path.display());
        return;
    }
    let mut config = WorkcellConfig::ur5_default("generated");
    config.arm = robot_agent::ArmConfig {
        model: robot_agent::arm::ArmModelConfig::Urdf {
            path,
            base_link: Some("link_base".into()),
            tip_link: Some("link6".into()),
        },
        home: vec![0.0, -0.5, -0.8, 0.0, 1.3, 0.0],
        ..config.arm
    };
    config.placement.xy = [0.4, 0.0];
    let cell = Workcell::new(config).expect("cell");
    let reach = cell.reachability();
    let count = reach.count();
    assert!(count > 20, "{count} of 144 reachable");
    for (view, r) in cell.view_space.views.iter().zip(&reach.views) {
        if let Some(q) = &r.joints {
            assert!(cell.arm.chain.within_limits(q));
            assert!(cell.checker.is_free(q, cell.config.clearance));
            let e = pose_error(&cell.arm.world_from_camera(q), &view.world_from_camera);
            assert!(e.norm() < 1e-6);
        }
    }
    eprintln!(
        "xArm6: {count} of 144 views reachable in {:?}",
        reach.elapsed
    );
}
