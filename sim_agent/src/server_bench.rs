//! A benchmark of the planning server alone: protocol-level robots that answer instantly (the
//! carving, reference and plan-view images are rendered once and reused), a simulated
//! generative worker at a fixed cost, and N robots running several jobs each. Reports
//! throughput, job latency percentiles (hello → the server's `Done`) and the server process's
//! memory growth per job.
//!
//! Everything runs in one process (each party its own Zenoh session on loopback), so the
//! robots' own cost is kept near zero: what is measured is the server's localization, proxy
//! queue, covering, path, storage and messaging.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Point3, Vector3};
use planner_server::server::{start, ServerConfig};
use protocol::keys;
use protocol::messages::{
    self, JobStage, Message, PosedCapture, RobotDescription, WireImage, WirePose,
};
use protocol::{Camera, Intrinsics};
use serde::Serialize;
use zenoh::Wait;

use crate::diffusion_worker::{start_worker, WorkerConfig};
use crate::localization_eval::table_scene;
use crate::render::Renderer;

/// Benchmark options.
#[derive(Clone, Debug)]
pub struct ServerBenchConfig {
    /// Fleet sizes to run, one after the other.
    pub fleets: Vec<usize>,
    /// Jobs per robot.
    pub jobs_per_robot: usize,
    /// Simulated generative-model time per proxy.
    pub proxy_cost: Duration,
    /// Concurrent proxy builds.
    pub gpu_slots: usize,
    /// Object every robot sees.
    pub object: String,
    /// Camera image size.
    pub image_size: (u32, u32),
    /// Candidate views.
    pub views: usize,
    /// Scratch folder (store, archive, world).
    pub dir: PathBuf,
}

/// One fleet size's result.
#[derive(Clone, Debug, Serialize)]
pub struct ServerBenchRow {
    /// Robots.
    pub robots: usize,
    /// Jobs finished (Done).
    pub jobs_done: usize,
    /// Jobs that failed.
    pub jobs_failed: usize,
    /// Wall time (s).
    pub wall_s: f64,
    /// Jobs per minute.
    pub jobs_per_min: f64,
    /// Job latency median (s).
    pub p50_s: f64,
    /// Job latency 99th percentile (s).
    pub p99_s: f64,
    /// Resident-memory growth of the process per finished job (MiB).
    pub rss_mib_per_job: f64,
}

/// The server process's resident memory (MiB), from `/proc/self/status`.
pub fn rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// What the instant robots reuse: renders of the one scene, keyed by what was asked.
struct Studio {
    renderer: Renderer,
    intrinsics: Intrinsics,
    cache: Mutex<HashMap<String, PosedCapture>>,
}

impl Studio {
    fn capture(&self, world_from_camera: &Isometry3<f64>) -> PosedCapture {
        let key = format!("{:.6?}", world_from_camera.to_homogeneous());
        if let Some(c) = self.cache.lock().ok().and_then(|c| c.get(&key).cloned()) {
            return c;
        }
        let frame = self.renderer.render(&Camera {
            intrinsics: self.intrinsics,
            world_from_camera: *world_from_camera,
        });
        let capture = PosedCapture {
            intrinsics: self.intrinsics,
            world_from_camera: WirePose::from(world_from_camera),
            image: WireImage::rgb(&frame.image),
            mask: Some(WireImage::mask(&frame.mask)),
        };
        if let Ok(mut c) = self.cache.lock() {
            c.insert(key, capture.clone());
        }
        capture
    }
}

/// Runs every fleet size; one fresh server per size.
pub fn run_server_bench(config: &ServerBenchConfig) -> Result<Vec<ServerBenchRow>, String> {
    let scene = table_scene(&config.object)?;
    let studio = Arc::new(Studio {
        renderer: scene.renderer(),
        intrinsics: Intrinsics::default().scaled_to(config.image_size.0, config.image_size.1),
        cache: Mutex::new(HashMap::new()),
    });
    let mut rows = Vec::new();
    for (run, &robots) in config.fleets.iter().enumerate() {
        let dir = config.dir.join(format!("run{run}-{robots}"));
        let world = dir.join("world");
        for name in (0..robots)
            .map(|r| format!("bench{r}"))
            .chain(["warmup".to_string()])
        {
            let d = world.join(name);
            std::fs::create_dir_all(&d).map_err(|e| e.to_string())?;
            protocol::mesh_io::write_obj(&scene.object, &d.join("object.obj"))
                .map_err(|e| e.to_string())?;
        }
        rows.push(run_fleet_size(config, robots, &dir, &world, &studio)?);
    }
    Ok(rows)
}

fn run_fleet_size(
    config: &ServerBenchConfig,
    robots: usize,
    dir: &Path,
    world: &Path,
    studio: &Arc<Studio>,
) -> Result<ServerBenchRow, String> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_err(|e| e.to_string())?
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut server_config = ServerConfig {
        listen: vec![endpoint.clone()],
        state_dir: dir.join("server"),
        gpu_slots: config.gpu_slots,
        max_active_jobs: robots.max(1) * 2,
        ..ServerConfig::default()
    };
    server_config.plan.views = config.views;
    let server = start(server_config).map_err(|e| e.to_string())?;
    let mut worker = WorkerConfig::new(vec![endpoint.clone()], "bench-worker", world.to_path_buf());
    worker.delay = config.proxy_cost;
    let worker = start_worker(worker).map_err(|e| e.to_string())?;
    // Let the worker's token reach the server before the first job.
    std::thread::sleep(Duration::from_millis(300));
    // One warm-up job first, so that per-process caches (view space, pools, the renders the
    // robots reuse) are not counted as memory per job.
    instant_robot(&endpoint, "warmup", 1, studio)?;
    let rss_before = rss_mib().unwrap_or(0.0);
    let t = Instant::now();
    let latencies: Vec<Result<Vec<f64>, String>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..robots)
            .map(|r| {
                let endpoint = endpoint.clone();
                let studio = studio.clone();
                scope.spawn(move || {
                    instant_robot(
                        &endpoint,
                        &format!("bench{r}"),
                        config.jobs_per_robot,
                        &studio,
                    )
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err("robot thread panicked".into()))
            })
            .collect()
    });
    let wall_s = t.elapsed().as_secs_f64();
    let status = server.status();
    let rss_after = rss_mib().unwrap_or(0.0);
    worker.stop();
    server.stop();
    let mut all: Vec<f64> = Vec::new();
    let mut failures = Vec::new();
    for l in latencies {
        match l {
            Ok(v) => all.extend(v),
            Err(e) => failures.push(e),
        }
    }
    if let Some(e) = failures.first() {
        tracing::warn!("{} robots failed, first: {e}", failures.len());
    }
    all.sort_by(f64::total_cmp);
    let done = status.completed.saturating_sub(1);
    Ok(ServerBenchRow {
        robots,
        jobs_done: done,
        jobs_failed: status.failed + status.cancelled,
        wall_s,
        jobs_per_min: done as f64 / wall_s * 60.0,
        p50_s: planner_server::server::stats::percentile(&all, 0.5),
        p99_s: planner_server::server::stats::percentile(&all, 0.99),
        rss_mib_per_job: (rss_after - rss_before) / done.max(1) as f64,
    })
}

type Downlink =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

fn next(down: &Downlink, deadline: Instant) -> Result<Message, String> {
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err("timed out waiting for the server".into());
        }
        if let Some(sample) = down.recv_timeout(left).map_err(|e| e.to_string())? {
            match messages::decode(&sample.payload().to_bytes()) {
                Ok(Message::Error { message, .. }) => return Err(message),
                Ok(Message::Cancel { reason, .. }) => return Err(reason),
                Ok(m) => return Ok(m),
                Err(e) => return Err(e.to_string()),
            }
        }
    }
}

/// A robot that answers every request at once; returns each job's latency (s).
fn instant_robot(
    endpoint: &str,
    robot: &str,
    jobs: usize,
    studio: &Studio,
) -> Result<Vec<f64>, String> {
    let session = robot_agent::agent::open_client(&[endpoint.to_string()], Duration::from_secs(30))
        .map_err(|e| e.to_string())?;
    let up = keys::robot_uplink(robot).map_err(|e| e.to_string())?;
    let down = session
        .declare_subscriber(keys::robot_downlink(robot).map_err(|e| e.to_string())?)
        .wait()
        .map_err(|e| e.to_string())?;
    let _token = session
        .liveliness()
        .declare_token(keys::agent_liveliness(robot).map_err(|e| e.to_string())?)
        .wait()
        .map_err(|e| e.to_string())?;
    std::thread::sleep(Duration::from_millis(200));
    let send = |m: &Message| -> Result<(), String> {
        let bytes = messages::encode(m).map_err(|e| e.to_string())?;
        session
            .put(&up, bytes)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .map_err(|e| e.to_string())
    };
    let hello = Message::Hello {
        robot: robot.into(),
        protocol_version: messages::PROTOCOL_VERSION,
        description: RobotDescription {
            arm: "bench".into(),
            dof: 6,
            world_from_base: WirePose::from(&Isometry3::identity()),
            intrinsics: studio.intrinsics,
        },
        resume_job: None,
    };
    let mut latencies = Vec::new();
    for _ in 0..jobs {
        let t = Instant::now();
        let deadline = t + Duration::from_secs(600);
        send(&hello)?;
        let (job, poses) = loop {
            match next(&down, deadline)? {
                Message::HelloAck {
                    job, carving_poses, ..
                } => break (job, carving_poses),
                Message::Busy { retry_after_ms } => {
                    std::thread::sleep(Duration::from_millis(retry_after_ms));
                    send(&hello)?;
                }
                _ => {}
            }
        };
        let carving: Vec<PosedCapture> = poses
            .iter()
            .filter_map(WirePose::isometry)
            .map(|p| studio.capture(&p))
            .collect();
        send(&Message::CarvingCapture {
            job: job.clone(),
            captures: carving,
        })?;
        let (center, candidates, count) = loop {
            if let Message::ViewSpace {
                center,
                candidates,
                reference_count,
                ..
            } = next(&down, deadline)?
            {
                break (Point3::from(center), candidates, reference_count);
            }
        };
        let poses: Vec<Isometry3<f64>> = candidates.iter().filter_map(WirePose::isometry).collect();
        let directions: Vec<Vector3<f64>> = poses
            .iter()
            .map(|p| Point3::from(p.translation.vector) - center)
            .collect();
        let reachable = vec![true; poses.len()];
        let axes = [Vector3::x(), Vector3::y(), Vector3::z()];
        let refs = robot_agent::reference_views::reference_views(
            &directions,
            &reachable,
            &axes,
            count as usize,
        );
        send(&Message::Reachability {
            job: job.clone(),
            reachable,
            reference_views: refs.iter().map(|&i| i as u32).collect(),
            captures: refs.iter().map(|&i| studio.capture(&poses[i])).collect(),
        })?;
        let (path, plan_poses) = loop {
            if let Message::Plan { path, poses, .. } = next(&down, deadline)? {
                break (path, poses);
            }
        };
        // "Execution": every view captured at once (one image reused, the right pose).
        let image = studio.capture(&poses[refs.first().copied().unwrap_or(0)]);
        for (sequence, (view, pose)) in path.iter().zip(&plan_poses).enumerate() {
            let mut capture = image.clone();
            capture.world_from_camera = *pose;
            send(&Message::CaptureUpload {
                job: job.clone(),
                sequence: sequence as u32,
                view: *view,
                capture,
            })?;
        }
        send(&Message::ExecutionDone {
            job: job.clone(),
            captured: path.len() as u32,
            unreachable: Vec::new(),
        })?;
        loop {
            if let Message::JobStatus { stage, .. } = next(&down, deadline)? {
                if stage == JobStage::Done {
                    break;
                }
                return Err(format!("{job} ended as {stage:?}"));
            }
        }
        latencies.push(t.elapsed().as_secs_f64());
    }
    drop(down);
    let _ = session.close().wait();
    Ok(latencies)
}

/// The result table as Markdown.
pub fn table(rows: &[ServerBenchRow]) -> String {
    let mut out = vec![
        "| robots | jobs done | failed | wall (s) | jobs/min | latency p50 (s) | p99 (s) | RSS growth per job (MiB) |".to_string(),
        "|---|---|---|---|---|---|---|---|".to_string(),
    ];
    for r in rows {
        out.push(format!(
            "| {} | {} | {} | {:.1} | {:.1} | {:.2} | {:.2} | {:.2} |",
            r.robots,
            r.jobs_done,
            r.jobs_failed,
            r.wall_s,
            r.jobs_per_min,
            r.p50_s,
            r.p99_s,
            r.rss_mib_per_job
        ));
    }
    out.join("\n")
}
