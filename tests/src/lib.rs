//! Cross-crate end-to-end tests of osvp live in `tests/`; this library holds what they share:
//! loopback endpoints, the bounded test configurations, child processes (the `osvp_node`
//! binary, killed on drop), monitoring queries and the dataset pose check.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use nalgebra::{Matrix4, Vector4};
use planner_server::server::ServerConfig;
use protocol::monitoring::JobRecord;
use zenoh::Wait;

pub mod ros2_standin;

/// A `tcp/127.0.0.1:PORT` endpoint on a port that was free a moment ago (bound to port 0 and
/// released), so parallel tests never share a router.
pub fn free_loopback_endpoint() -> String {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port");
    format!("tcp/127.0.0.1:{port}")
}

/// The server id of [`test_server_config`].
pub const SERVER: &str = "s1";

/// A server configuration bounded for tests: id [`SERVER`], 64 candidates, a 40³ surface
/// grid, 10⁵ samples; a robot's job is cancelled 0.3 s after its token disappears.
pub fn test_server_config(endpoint: &str, state_dir: &Path) -> ServerConfig {
    let mut config = ServerConfig {
        server_id: Some(SERVER.into()),
        listen: vec![endpoint.to_string()],
        state_dir: state_dir.to_path_buf(),
        robot_loss_ms: 300,
        ..ServerConfig::default()
    };
    config.plan.views = 64;
    config.plan.samples = 100_000;
    config.plan.grid = 40;
    config.plan.min_views = 8;
    config
}

/// A fleet configuration bounded for tests: 200×150 images, 8 test views, 120 s replies.
pub fn test_fleet_config(
    endpoint: &str,
    robots: usize,
    out: &Path,
) -> sim_agent::fleet::FleetConfig {
    let mut config = sim_agent::fleet::FleetConfig::new(
        vec![endpoint.to_string()],
        robots,
        vec!["generated".into()],
        out.to_path_buf(),
    );
    config.seed = 3;
    config.image_size = (200, 150);
    config.test_views = 8;
    config.reply_timeout = Duration::from_secs(120);
    config
}

/// Runs one simulated robot on the generated object against `endpoints` (comma-separated: the
/// routers of a multi-server site), with the tests' bounded fleet settings and a fixed placement.
pub fn run_generated_robot(
    endpoints: &str,
    robot: &str,
    out: &Path,
) -> sim_agent::fleet::RobotSummary {
    let mut config = test_fleet_config(endpoints, 1, out);
    config.connect = endpoints.split(',').map(str::to_string).collect();
    let placement = sim_agent::scene::Placement {
        xy: [0.5, 0.0],
        rpy: [0.0, 0.0, 0.3],
        radius: 0.08,
    };
    sim_agent::fleet::run_robot(&config, robot, "generated", placement)
}

/// A child process (`osvp_node`, or a product binary of [`workspace_binary`]), SIGKILLed when
/// dropped; its stderr goes to a log file.
pub struct Node {
    child: Child,
    log: PathBuf,
}

impl Node {
    /// Starts `exe ARGS` (`env!("CARGO_BIN_EXE_osvp_node")` in a test), logging to `log`.
    pub fn spawn(exe: &str, args: &[&str], log: &Path) -> Node {
        let file = std::fs::File::create(log).expect("log file");
        let child = Command::new(exe)
            .args(args)
            .stdout(Stdio::null())
            .stderr(file)
            .spawn()
            .expect("the process starts");
        Node {
            child,
            log: log.to_path_buf(),
        }
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The exit status once the process has ended (`None` while it runs).
    pub fn try_wait(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// SIGKILL, and wait for the process to be gone.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// The end of the node's log (for assertion messages).
    pub fn log_tail(&self) -> String {
        let bytes = std::fs::read(&self.log).unwrap_or_default();
        let start = bytes.len().saturating_sub(4000);
        String::from_utf8_lossy(&bytes[start..]).into_owned()
    }
}

impl Drop for Node {
    fn drop(&mut self) {
        self.kill();
    }
}

/// A new robot's encoded hello (a UR5 at the origin, default camera).
pub fn hello_bytes(robot: &str) -> Vec<u8> {
    protocol::messages::encode(&hello(robot)).expect("a hello encodes")
}

/// A new robot's hello (a UR5 at the origin, default camera).
pub fn hello(robot: &str) -> protocol::messages::Message {
    protocol::messages::Message::Hello {
        robot: robot.into(),
        protocol_version: protocol::messages::PROTOCOL_VERSION,
        description: protocol::messages::RobotDescription {
            arm: "ur5".into(),
            dof: 6,
            world_from_base: protocol::messages::WirePose::from(&nalgebra::Isometry3::identity()),
            intrinsics: protocol::Intrinsics::default(),
        },
        resume_job: None,
    }
}

impl Node {
    /// A simulated robot process (`osvp_node robot`) running one job.
    pub fn robot(exe: &str, endpoint: &str, robot: &str, out: &Path, log: &Path) -> Node {
        Node::spawn(
            exe,
            &[
                "robot",
                "--connect",
                endpoint,
                "--robot",
                robot,
                "--out",
                out.to_str().expect("utf-8 path"),
            ],
            log,
        )
    }
}

/// A client session on `endpoint` (multicast off), waiting up to 30 s for the router.
pub fn client(endpoint: &str) -> zenoh::Session {
    robot_agent::agent::open_client(&[endpoint.to_string()], Duration::from_secs(30))
        .expect("client session")
}

/// Every reply to a monitoring query on `key` that decodes as JSON `T` (empty while no server
/// answers).
fn query_json<T: serde::de::DeserializeOwned>(session: &zenoh::Session, key: String) -> Vec<T> {
    let Ok(replies) = session.get(key).timeout(Duration::from_secs(2)).wait() else {
        return Vec::new();
    };
    std::iter::from_fn(|| replies.recv().ok())
        .filter_map(|r| r.into_result().ok())
        .filter_map(|s| serde_json::from_slice(&s.payload().to_bytes()).ok())
        .collect()
}

/// Every server's status (`osvp/server/*/status`) as JSON, one per answering server (empty
/// while none is up).
pub fn server_statuses(session: &zenoh::Session) -> Vec<serde_json::Value> {
    query_json(session, protocol::keys::all_server_status())
}

/// Every job record the servers answer on `osvp/server/*/jobs/*` (empty while they are down).
pub fn query_jobs(session: &zenoh::Session) -> Vec<JobRecord> {
    let mut jobs: Vec<JobRecord> = query_json(session, protocol::keys::all_server_jobs());
    jobs.sort_by(|a, b| a.job.cmp(&b.job));
    jobs
}

/// Checks that a done job holds exactly its robot's captures: the server's count and its
/// archive's frames equal what the robot took (none lost, none twice), image for image;
/// returns the archive.
pub fn check_done_job(
    job: &JobRecord,
    results: &[sim_agent::fleet::RobotSummary],
) -> protocol::dataset::Transforms {
    assert_eq!(job.stage, protocol::messages::JobStage::Done, "{job:?}");
    let r = results
        .iter()
        .find(|r| r.job.as_deref() == Some(job.job.as_str()))
        .expect("the job's robot");
    assert_eq!(job.captured, r.views_captured, "{job:?}");
    assert_eq!(job.references, r.views_referenced, "{job:?}");
    let archive = job.dataset.as_ref().expect("archived");
    let t = protocol::dataset::read_transforms(archive).expect("archive");
    assert_eq!(t.frames.len(), r.dataset_frames(), "nothing lost or twice");
    // The archive holds exactly what the robot captured, pixel for pixel, in its order.
    let report = r.report.as_ref().expect("the robot's report");
    assert_eq!(report.captures.len(), t.frames.len());
    for (frame, capture) in t.frames.iter().zip(&report.captures) {
        let archived = protocol::mesh_io::load_texture(
            &archive.join(&frame.file_path),
            &protocol::mesh_io::LoadLimits::default(),
        )
        .expect("archived image");
        assert!(
            archived.rgb == capture.image.data,
            "{}: {} is not the uploaded capture",
            job.job,
            frame.file_path
        );
    }
    t
}

/// The head of a test `robot.toml`: the id, the driver, `[server]` (one endpoint), a UR5
/// `[arm]` at the world origin with the camera 5 cm along the flange, and a 200×150 `[camera]`
/// — the last table, so a caller may add camera keys right after it.
pub fn robot_toml_head(robot: &str, driver: &str, server: &str) -> String {
    format!(
        r#"
robot = "{robot}"
driver = "{driver}"

[server]
connect = ["{server}"]
reply_timeout_s = 120.0

[arm]
model = {{ kind = "ur", model = "ur5" }}
world_from_base = {{ xyz = [0.0, 0.0, 0.0], rpy = [0.0, 0.0, 0.0] }}
flange_from_camera = {{ xyz = [0.0, 0.0, 0.05], rpy = [0.0, 0.0, 0.0] }}
camera_radius = 0.04
home = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]

[camera]
width = 200
height = 150
fx = 190.75
fy = 190.28
cx = 101.49
cy = 77.61
"#
    )
}

/// Waits (up to 240 s) until a job of the server `server_id` is executing with at least one
/// capture stored, and returns its id; `None` when `running` (the robot's thread) finished
/// first, so the caller can say how the robot ended.
pub fn wait_executing_on<T>(
    session: &zenoh::Session,
    server_id: &str,
    running: &std::thread::JoinHandle<T>,
) -> Option<String> {
    let suffix = format!(".{server_id}");
    wait_until(
        Duration::from_secs(240),
        "the robot's job executing with a capture (or the robot ending)",
        || {
            let executing = query_jobs(session).into_iter().find(|j| {
                j.job.ends_with(&suffix)
                    && j.stage == protocol::messages::JobStage::Executing
                    && j.captured >= 1
            });
            match executing {
                Some(j) => Some(Some(j.job)),
                None => running.is_finished().then_some(None),
            }
        },
    )
}

/// Starts a run with `start(attempt)` until the job it places executes on `server_id`, at most
/// `attempts` times, and returns that run, its job and its attempt number. A robot that has heard of one server only
/// places its job there, so a run may leave the server under test out; `describe` says how such
/// a run ended (for the log, and the panic after the last attempt).
pub fn run_until_executing_on<T>(
    session: &zenoh::Session,
    server_id: &str,
    attempts: usize,
    mut start: impl FnMut(usize) -> std::thread::JoinHandle<T>,
    describe: impl Fn(&T) -> String,
) -> (std::thread::JoinHandle<T>, String, usize) {
    for attempt in 1..=attempts {
        let run = start(attempt);
        if let Some(job) = wait_executing_on(session, server_id, &run) {
            return (run, job, attempt);
        }
        let ended = describe(&run.join().expect("run thread"));
        assert!(
            attempt < attempts,
            "no job of {server_id} executed in {attempts} runs; the last: {ended}"
        );
        eprintln!("run {attempt} placed no job on {server_id} ({ended}); running it again");
    }
    panic!("no attempts to run");
}

/// Polls `probe` every 100 ms until it returns `Some`, or panics after `limit` naming `what`.
pub fn wait_until<T>(limit: Duration, what: &str, mut probe: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(t) = probe() {
            return t;
        }
        assert!(
            Instant::now() < deadline,
            "timed out after {limit:?} waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The pose check of a dataset file: its training split (nerfstudio's `train_filenames`, or
/// every frame of a file without split lists) has `frames` frames and every (7th) vertex of the
/// folder's `object.obj` that projects into any frame of the file, training or held out, lands
/// in that frame's mask (within one pixel). Also checks that no two frames share a pose
/// (nothing duplicated).
pub fn check_dataset(dir: &Path, json_name: &str, frames: usize) {
    let t = protocol::dataset::read_split(dir, json_name).expect("transforms");
    assert_eq!(
        t.split_frames(protocol::dataset::Split::Train).len(),
        frames,
        "{}: frames",
        dir.display()
    );
    for (a, fa) in t.frames.iter().enumerate() {
        for fb in &t.frames[a + 1..] {
            assert_ne!(fa.transform_matrix, fb.transform_matrix, "duplicated frame");
        }
    }
    let mesh = protocol::mesh_io::load_mesh(&dir.join("object.obj")).expect("object.obj");
    let (mut inside, mut total) = (0usize, 0usize);
    for frame in &t.frames {
        let m = frame.transform_matrix;
        let w2c = Matrix4::from_fn(|r, c| m[r][c])
            .try_inverse()
            .expect("invertible");
        let mask = image_mask(dir, frame.mask_path.as_deref().expect("mask"));
        for p in mesh.positions.iter().step_by(7) {
            let q = w2c * Vector4::new(p.x, p.y, p.z, 1.0);
            let (x, y, z) = (q.x, -q.y, -q.z);
            if z <= 0.0 {
                continue;
            }
            let (u, v) = (t.fl_x * x / z + t.cx, t.fl_y * y / z + t.cy);
            if u < 0.0 || v < 0.0 || u >= f64::from(t.w) || v >= f64::from(t.h) {
                continue;
            }
            total += 1;
            let (i, j) = (u as i64, v as i64);
            let hit = (-1..=1).any(|dy| {
                (-1..=1).any(|dx| {
                    let (a, b) = (i + dx, j + dy);
                    a >= 0
                        && b >= 0
                        && (a as u32) < t.w
                        && (b as u32) < t.h
                        && mask[(b as usize) * t.w as usize + a as usize]
                })
            });
            inside += usize::from(hit);
        }
    }
    assert!(
        total > 0 || frames == 0,
        "no vertex projects into any frame"
    );
    assert_eq!(
        inside, total,
        "every object vertex projects into its frame's mask"
    );
}

fn image_mask(dir: &Path, rel: &str) -> Vec<bool> {
    let img =
        protocol::mesh_io::load_texture(&dir.join(rel), &protocol::mesh_io::LoadLimits::default())
            .expect("mask png");
    img.rgb.chunks_exact(3).map(|c| c[0] > 0).collect()
}

/// `mesh` as an image-to-3D model returns it: centred on its bounding sphere at the origin,
/// unit radius, turned by a random yaw and (for half the seeds) to y up; seeded by `seed`.
pub fn canonical_pose(mesh: &protocol::Mesh, seed: &str) -> protocol::Mesh {
    use nalgebra::{Similarity3, Translation3, UnitQuaternion, Vector3};
    let h = seed.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    });
    let yaw = (h % 3600) as f64 / 3600.0 * std::f64::consts::TAU;
    let up = if (h >> 20) % 2 == 0 {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -std::f64::consts::FRAC_PI_2)
    } else {
        UnitQuaternion::identity()
    };
    let (c, r) = planner_server::localization::min_enclosing_sphere(&mesh.positions);
    let r = if r > 0.0 { r } else { 1.0 };
    let normalise = Similarity3::from_parts(
        Translation3::from(-c.coords / r),
        UnitQuaternion::identity(),
        1.0 / r,
    );
    let turn = Similarity3::from_parts(
        Translation3::identity(),
        up * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        1.0,
    );
    mesh.transformed(&(turn * normalise))
}

/// A binary of this workspace's build (`planner_server`, `robot_agent`): cargo puts them beside
/// the `deps/` folder of the test executables (`cargo test --workspace` builds them, as the test
/// command does).
pub fn workspace_binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test's own path");
    let bin = exe
        .parent()
        .and_then(Path::parent)
        .map(|dir| dir.join(name))
        .expect("the test runs from a cargo target folder");
    assert!(
        bin.is_file(),
        "{} is not built: run the tests with `cargo test --workspace` (scripts/test.sh)",
        bin.display()
    );
    bin
}
