//! `driver = "ros2"` end to end over real Zenoh on loopback: the product's `robot_agent run`
//! binary, configured by a robot.toml, completes a job against a planning server, driving a
//! stand-in ROS 2 arm that answers on exactly the keys of zenoh-bridge-ros2dds (the
//! FollowJointTrajectory action's queryables and publications, joint states, image, camera
//! info, a mask topic; CDR payloads). The dataset passes the pose check and carries the
//! configured lens distortion.

use std::path::Path;
use std::time::{Duration, Instant};

use osvp_tests::ros2_standin::Ros2StandIn;
use planner_server::server::start;
use protocol::messages::JobStage;
use robot_agent::config::RobotConfig;

fn robot_toml(server: &str, bridge: &str, dataset: &Path) -> String {
    let head = osvp_tests::robot_toml_head("ur5-ros", "ros2", server);
    format!(
        r#"{head}distortion = {{ k1 = -0.05, k2 = 0.01, p1 = 0.0, p2 = 0.0, k3 = 0.0 }}

[agent]
dataset_dir = "{dataset}"
jobs = 1

[ros2]
distribution = "humble"
bridge_connect = ["{bridge}"]
image_topic = "/camera/color/image_raw"
camera_info_topic = "/camera/color/camera_info"
mask_topic = "/camera/color/object_mask"
"#,
        dataset = dataset.display()
    )
}

#[test]
fn robot_agent_run_completes_a_job_on_a_ros2_arm_through_the_bridge_keys() {
    let state = tempfile::tempdir().expect("tempdir");
    let out = tempfile::tempdir().expect("tempdir");
    let endpoint = osvp_tests::free_loopback_endpoint();
    let bridge = osvp_tests::free_loopback_endpoint();
    let server =
        start(osvp_tests::test_server_config(&endpoint, state.path())).expect("server starts");
    let dataset = out.path().join("dataset");
    let config_path = out.path().join("robot.toml");
    std::fs::write(&config_path, robot_toml(&endpoint, &bridge, &dataset)).expect("toml");
    let loaded = RobotConfig::load(&config_path).expect("the config loads");
    let ros2 = loaded.config.ros2.clone().expect("[ros2]");

    // The stand-in's world: the simulated arm of the same config in a cell with one object.
    let mut sim = loaded.clone();
    sim.config.sim = Some(robot_agent::config::SimDriverConfig::default());
    let cell = sim_agent::sim_driver::sim_workcell(&sim).expect("the stand-in's cell");
    let standin = Ros2StandIn::start(&bridge, &ros2, sim_agent::sim_driver::sim_arm(&cell, &sim));

    let started = Instant::now();
    let log = out.path().join("robot_agent.log");
    let mut agent = std::process::Command::new(osvp_tests::workspace_binary("robot_agent"))
        .args(["run", "--config", config_path.to_str().expect("utf-8")])
        .env("RUST_LOG", "info")
        .stderr(std::fs::File::create(&log).expect("log"))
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
                std::fs::read_to_string(&log).unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    assert!(status.success(), "robot_agent failed:\n{text}");
    eprintln!(
        "robot_agent run (ros2 driver) finished its job in {:.1} s",
        started.elapsed().as_secs_f64()
    );

    let jobs = server.jobs();
    assert_eq!(jobs.len(), 1);
    let job = &jobs[0];
    assert_eq!(job.stage, JobStage::Done, "{job:?}");
    assert!(job.captured >= 3, "{} views captured", job.captured);
    let moves = standin.log();
    assert!(moves.goals >= job.captured, "{moves:?}");
    assert_eq!(moves.refused, 0, "{moves:?}");

    // The agent's dataset: the captured views with masks from the mask topic, posed by the
    // joints the arm reported; every object vertex lands in the masks.
    protocol::mesh_io::write_obj(&cell.scene.object, &dataset.join("object.obj"))
        .expect("object.obj");
    osvp_tests::check_dataset(&dataset, "transforms.json", job.references + job.captured);
    let t = protocol::dataset::read_transforms(&dataset).expect("transforms.json");
    assert_eq!(t.k1, Some(-0.05));
    assert_eq!(t.k2, Some(0.01));
    assert_eq!((t.w, t.h), (200, 150));
    drop(standin);
    server.stop();
}
