//! A fleet of two arms whose cameras differ, end to end over real Zenoh on loopback with every
//! party a product binary in its own process: `planner_server serve` (configured by a
//! server.toml, the `hull` proxy, no worker) and two `robot_agent run` with `driver = "sim"`,
//! one with a 640×480 camera, one with a 1280×720 camera of another focal length, each arm in
//! its own cell (another base pose, another object). Both jobs finish Done and the server
//! refuses nothing; each robot's datasets, the agent's and the server's archive, carry that
//! robot's own intrinsics and pass the pose check, and the archive holds exactly the agent's
//! frames.

use std::path::Path;
use std::time::{Duration, Instant};

use osvp_tests::{check_dataset, client, query_jobs, wait_until, Node};
use protocol::dataset::Transforms;
use protocol::messages::JobStage;
use protocol::monitoring::JobRecord;
use protocol::Intrinsics;

/// One arm of the fleet: its id, where its base stands, its cell and its camera.
struct Arm {
    robot: &'static str,
    base_xyz: [f64; 3],
    base_yaw: f64,
    /// The server carves in front of the base (`region_center_in_base`), so the object stands
    /// there, and the table under both.
    object_xy: [f64; 2],
    table_center_xy: [f64; 2],
    table_size_xy: [f64; 2],
    camera: Intrinsics,
}

fn camera(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Intrinsics {
    Intrinsics {
        width,
        height,
        fx,
        fy,
        cx,
        cy,
        distortion: Default::default(),
    }
}

fn arms() -> [Arm; 2] {
    [
        Arm {
            robot: "vga",
            base_xyz: [0.0, 0.0, 0.0],
            base_yaw: 0.0,
            object_xy: [0.5, 0.0],
            table_center_xy: [0.3, 0.0],
            table_size_xy: [1.4, 1.0],
            // Principal points off centre and fx ≠ fy, so a swapped or defaulted field shows.
            camera: camera(640, 480, 525.3, 524.1, 318.7, 243.2),
        },
        // Another cell two metres away, the arm turned a quarter turn: its object is 0.5 m
        // along the base's x axis, which is the world's y.
        Arm {
            robot: "hd",
            base_xyz: [2.0, 1.0, 0.0],
            base_yaw: std::f64::consts::FRAC_PI_2,
            object_xy: [2.0, 1.5],
            table_center_xy: [2.0, 1.3],
            table_size_xy: [1.0, 1.4],
            camera: camera(1280, 720, 910.6, 908.9, 644.3, 357.1),
        },
    ]
}

fn server_toml(endpoint: &str, state: &Path) -> String {
    // The values of `osvp_tests::test_server_config`; no worker joins, so every proxy is the
    // server's own `hull`.
    format!(
        r#"
server_id = "{server}"
listen = ["{endpoint}"]
state_dir = "{state}"
robot_loss_ms = 300

[plan]
views = 64
samples = 100000
grid = 40
min_views = 8
"#,
        server = osvp_tests::SERVER,
        state = state.display()
    )
}

fn robot_toml(arm: &Arm, endpoint: &str, dataset: &Path, world: &Path) -> String {
    let c = &arm.camera;
    format!(
        r#"
robot = "{robot}"
driver = "sim"

[server]
connect = ["{endpoint}"]
reply_timeout_s = 120.0

[arm]
model = {{ kind = "ur", model = "ur5" }}
world_from_base = {{ xyz = {base:?}, rpy = [0.0, 0.0, {yaw:?}] }}
flange_from_camera = {{ xyz = [0.0, 0.0, 0.05], rpy = [0.0, 0.0, 0.0] }}
camera_radius = 0.04
home = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]

[camera]
width = {w}
height = {h}
fx = {fx:?}
fy = {fy:?}
cx = {cx:?}
cy = {cy:?}

[cell]
table = {{ top_z = 0.0, center_xy = {table:?}, size_xy = {size:?} }}

[agent]
dataset_dir = "{dataset}"
jobs = 1

[sim]
object = "generated"
object_xy = {object:?}
object_radius = 0.1
world_dir = "{world}"
"#,
        robot = arm.robot,
        base = arm.base_xyz,
        yaw = arm.base_yaw,
        w = c.width,
        h = c.height,
        fx = c.fx,
        fy = c.fy,
        cx = c.cx,
        cy = c.cy,
        table = arm.table_center_xy,
        size = arm.table_size_xy,
        object = arm.object_xy,
        dataset = dataset.display(),
        world = world.display()
    )
}

/// The dataset's camera is the robot's: sizes exact, focal lengths and principal point as
/// configured, and its first image and mask are that size.
fn assert_camera(dir: &Path, t: &Transforms, c: &Intrinsics) {
    let what = dir.display();
    assert_eq!((t.w, t.h), (c.width, c.height), "{what}: image size");
    for (name, got, want) in [
        ("fl_x", t.fl_x, c.fx),
        ("fl_y", t.fl_y, c.fy),
        ("cx", t.cx, c.cx),
        ("cy", t.cy, c.cy),
    ] {
        assert!(
            (got - want).abs() < 1e-9,
            "{what}: {name} {got}, want {want}"
        );
    }
    let frame = t.frames.first().expect("a frame");
    let limits = protocol::mesh_io::LoadLimits::default();
    for file in [Some(&frame.file_path), frame.mask_path.as_ref()]
        .into_iter()
        .flatten()
    {
        let image =
            protocol::mesh_io::load_texture(&dir.join(file), &limits).expect("a dataset image");
        assert_eq!(
            (image.width, image.height),
            (c.width, c.height),
            "{what}/{file}"
        );
    }
}

/// The archive holds exactly the agent's frames: the same count, in the same order, the same
/// poses and the same pixels (none lost, none twice, none from the other robot).
fn assert_same_frames(
    local_dir: &Path,
    local: &Transforms,
    archive_dir: &Path,
    archive: &Transforms,
) {
    assert_eq!(
        archive.frames.len(),
        local.frames.len(),
        "{}",
        archive_dir.display()
    );
    let limits = protocol::mesh_io::LoadLimits::default();
    for (a, l) in archive.frames.iter().zip(&local.frames) {
        for (ra, rl) in a.transform_matrix.iter().zip(&l.transform_matrix) {
            for (x, y) in ra.iter().zip(rl) {
                assert!((x - y).abs() < 1e-9, "{}: pose differs", a.file_path);
            }
        }
        let archived = protocol::mesh_io::load_texture(&archive_dir.join(&a.file_path), &limits)
            .expect("archived image");
        let captured = protocol::mesh_io::load_texture(&local_dir.join(&l.file_path), &limits)
            .expect("local image");
        assert!(
            archived.rgb == captured.rgb,
            "{} is not {}",
            archive_dir.join(&a.file_path).display(),
            local_dir.join(&l.file_path).display()
        );
    }
}

#[test]
fn two_robot_agents_with_different_cameras_complete_their_jobs_on_a_served_planner() {
    let state = tempfile::tempdir().expect("tempdir");
    let out = tempfile::tempdir().expect("tempdir");
    let endpoint = osvp_tests::free_loopback_endpoint();
    let server_config = out.path().join("server.toml");
    std::fs::write(&server_config, server_toml(&endpoint, state.path())).expect("server.toml");
    let started = Instant::now();
    let server_exe = osvp_tests::workspace_binary("planner_server");
    let server = Node::spawn(
        server_exe.to_str().expect("utf-8 path"),
        &[
            "serve",
            "--config",
            server_config.to_str().expect("utf-8 path"),
        ],
        &out.path().join("server.log"),
    );
    let watch = client(&endpoint);
    wait_until(Duration::from_secs(30), "the server's status", || {
        osvp_tests::server_statuses(&watch).pop()
    });

    let agent_exe = osvp_tests::workspace_binary("robot_agent");
    let arms = arms();
    let mut agents: Vec<Node> = arms
        .iter()
        .map(|arm| {
            let dir = out.path().join(arm.robot);
            std::fs::create_dir_all(&dir).expect("robot folder");
            let config = dir.join("robot.toml");
            let toml = robot_toml(arm, &endpoint, &dir.join("dataset"), &dir.join("world"));
            std::fs::write(&config, toml).expect("robot.toml");
            Node::spawn(
                agent_exe.to_str().expect("utf-8 path"),
                &["run", "--config", config.to_str().expect("utf-8 path")],
                &dir.join("robot_agent.log"),
            )
        })
        .collect();

    // Both agents run at once; each exits after its one job.
    let deadline = Instant::now() + Duration::from_secs(300);
    let mut statuses = vec![None; agents.len()];
    while statuses.iter().any(Option::is_none) {
        for (status, agent) in statuses.iter_mut().zip(agents.iter_mut()) {
            if status.is_none() {
                *status = agent.try_wait();
            }
        }
        if Instant::now() > deadline {
            let logs: Vec<String> = arms
                .iter()
                .zip(&agents)
                .map(|(arm, a)| format!("{}:\n{}", arm.robot, a.log_tail()))
                .collect();
            panic!(
                "the agents did not finish:\n{}\nserver:\n{}",
                logs.join("\n"),
                server.log_tail()
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    for ((arm, agent), status) in arms.iter().zip(&agents).zip(&statuses) {
        let status = status.expect("exited");
        assert!(
            status.success(),
            "{}'s robot_agent failed ({status}):\n{}\nserver:\n{}",
            arm.robot,
            agent.log_tail(),
            server.log_tail()
        );
    }
    eprintln!(
        "both robot_agent processes finished their jobs {:.1} s after the server started",
        started.elapsed().as_secs_f64()
    );

    // The server refused nothing: two jobs, both done, no error, nothing failed, cancelled or
    // answered "busy".
    let jobs = query_jobs(&watch);
    assert_eq!(jobs.len(), 2, "{jobs:?}");
    let status = osvp_tests::server_statuses(&watch)
        .pop()
        .expect("the server's status");
    let counts = [
        ("completed", 2),
        ("failed", 0),
        ("cancelled", 0),
        ("busy_replies", 0),
        ("rate_limited", 0),
    ];
    for (field, want) in counts {
        assert_eq!(status[field], want, "{field}: {status}");
    }
    assert_eq!(
        status["recent_errors"].as_array().map(Vec::len),
        Some(0),
        "{status}"
    );
    for arm in &arms {
        let job: &JobRecord = jobs
            .iter()
            .find(|j| j.robot == arm.robot)
            .unwrap_or_else(|| panic!("{}'s job in {jobs:?}", arm.robot));
        assert_eq!(job.stage, JobStage::Done, "{job:?}");
        assert_eq!(job.error, None, "{job:?}");
        assert!(
            job.captured >= 3,
            "{}: {} views captured",
            arm.robot,
            job.captured
        );
        assert_eq!(job.proxy_backend.as_deref(), Some("hull"), "{job:?}");
        let frames = job.references + job.captured;

        // The agent's own dataset, posed in the world of its own cell.
        let dir = out.path().join(arm.robot);
        let local_dir = dir.join("dataset");
        let object = dir.join("world/object.obj");
        std::fs::copy(&object, local_dir.join("object.obj")).expect("object.obj");
        let local = protocol::dataset::read_transforms(&local_dir).expect("transforms.json");
        assert_camera(&local_dir, &local, &arm.camera);
        check_dataset(&local_dir, "transforms.json", frames);

        // The server's archive of the job: the same camera, the same frames.
        let archive_dir = job.dataset.as_ref().expect("archived");
        let archive = protocol::dataset::read_transforms(archive_dir).expect("archive");
        assert_camera(archive_dir, &archive, &arm.camera);
        assert_same_frames(&local_dir, &local, archive_dir, &archive);
        std::fs::copy(&object, archive_dir.join("object.obj")).expect("object.obj");
        check_dataset(archive_dir, "transforms.json", frames);
        eprintln!(
            "{}: {}×{} camera, {} references + {} captured, {} unreachable",
            arm.robot,
            arm.camera.width,
            arm.camera.height,
            job.references,
            job.captured,
            job.unreachable.len()
        );
    }
    drop(agents);
    drop(server);
}
