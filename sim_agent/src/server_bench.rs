//! A benchmark of the planning server alone: protocol-level robots that answer instantly (the
//! carving, reference and plan-view images are rendered once and reused), a simulated
//! generative worker at a fixed cost, and N robots running several jobs each. Reports
//! throughput, job latency percentiles (hello → the server's `Done`) and the server process's
//! memory growth per job.
//!
//! Everything runs in one process (each party its own Zenoh session on loopback), so the
//! robots' own cost is kept near zero: what is measured is the server's localization, proxy
//! queue, covering, path, storage and messaging. With several servers, they are joined into one
//! Zenoh network (server k connects to server 0) and each robot uses the server that
//! rendezvous hashing picks for it, as agents do; each server's planning pool has
//! `planning_threads` threads, so the comparison says what a second machine of that size adds.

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
    /// Numbers of servers to run each fleet size with.
    pub servers: Vec<usize>,
    /// Threads of each server's planning pool (0: one per core).
    pub planning_threads: usize,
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
    /// Numbers of finished jobs at which the server's store size, the process's memory and
    /// the time of a status query are recorded (a long-running server should stay flat).
    pub checkpoints: Vec<usize>,
    /// How long finished jobs stay in the server's memory and store (ms; none: the server's
    /// default).
    pub finished_grace_ms: Option<u64>,
}

/// The server's footprint after some number of finished jobs.
#[derive(Clone, Debug, Serialize)]
pub struct Checkpoint {
    /// Finished jobs (across the run, warm-up excluded).
    pub jobs: usize,
    /// The store file (MiB).
    pub store_mib: f64,
    /// Job records in the store.
    pub store_records: u64,
    /// Captures in the store.
    pub store_captures: u64,
    /// Jobs in the server's memory.
    pub jobs_in_memory: usize,
    /// Resident memory of the process (MiB).
    pub rss_mib: f64,
    /// Median time of a status query over Zenoh (ms).
    pub status_query_ms: f64,
}

/// One fleet size's result.
#[derive(Clone, Debug, Serialize)]
pub struct ServerBenchRow {
    /// Planning servers.
    pub servers: usize,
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
    /// The footprint at each checkpoint reached.
    pub checkpoints: Vec<Checkpoint>,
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
    let mut run = 0;
    for &servers in &config.servers {
        for &robots in &config.fleets {
            let dir = config.dir.join(format!("run{run}-{servers}-{robots}"));
            run += 1;
            let world = dir.join("world");
            for name in (0..robots)
                .map(|r| format!("bench{r}"))
                .chain((0..servers).map(|k| format!("warmup{k}")))
            {
                let d = world.join(name);
                std::fs::create_dir_all(&d).map_err(|e| e.to_string())?;
                protocol::mesh_io::write_obj(&scene.object, &d.join("object.obj"))
                    .map_err(|e| e.to_string())?;
            }
            rows.push(run_fleet_size(
                config, servers, robots, &dir, &world, &studio,
            )?);
        }
    }
    Ok(rows)
}

fn free_endpoint() -> Result<String, String> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_err(|e| e.to_string())?
        .port();
    Ok(format!("tcp/127.0.0.1:{port}"))
}

fn run_fleet_size(
    config: &ServerBenchConfig,
    servers: usize,
    robots: usize,
    dir: &Path,
    world: &Path,
    studio: &Arc<Studio>,
) -> Result<ServerBenchRow, String> {
    let servers = servers.max(1);
    let endpoints: Vec<String> = (0..servers)
        .map(|_| free_endpoint())
        .collect::<Result<_, _>>()?;
    let ids: Vec<String> = (0..servers).map(|k| format!("bench-s{k}")).collect();
    let mut handles = Vec::new();
    for k in 0..servers {
        let mut server_config = ServerConfig {
            server_id: Some(ids[k].clone()),
            listen: vec![endpoints[k].clone()],
            connect: if k == 0 {
                Vec::new()
            } else {
                vec![endpoints[0].clone()]
            },
            state_dir: dir.join(format!("server{k}")),
            gpu_slots: config.gpu_slots,
            planning_threads: config.planning_threads,
            max_active_jobs: robots.max(1) * 2,
            ..ServerConfig::default()
        };
        server_config.plan.views = config.views;
        if let Some(ms) = config.finished_grace_ms {
            server_config.retention.finished_grace_ms = ms;
        }
        handles.push(start(server_config).map_err(|e| e.to_string())?);
    }
    let mut worker = WorkerConfig::new(
        vec![endpoints[0].clone()],
        "bench-worker",
        world.to_path_buf(),
    );
    worker.delay = config.proxy_cost;
    let worker = start_worker(worker).map_err(|e| e.to_string())?;
    // Let the worker's token reach the servers before the first job.
    std::thread::sleep(Duration::from_millis(500));
    // One warm-up job per server first, so that per-process caches (view space, pools, the
    // renders the robots reuse) are not counted as memory per job.
    for k in 0..servers {
        instant_robot(&endpoints[k], &ids[k], &format!("warmup{k}"), 1, studio)?;
    }
    let rss_before = rss_mib().unwrap_or(0.0);
    let t = Instant::now();
    let running = std::sync::atomic::AtomicBool::new(true);
    let mut checkpoints = Vec::new();
    let latencies: Vec<Result<Vec<f64>, String>> = std::thread::scope(|scope| {
        let monitor = (!config.checkpoints.is_empty()).then(|| {
            let (endpoint, id, running) = (&endpoints[0], &ids[0], &running);
            scope.spawn(move || watch_checkpoints(endpoint, id, &config.checkpoints, running))
        });
        let handles: Vec<_> = (0..robots)
            .map(|r| {
                let robot = format!("bench{r}");
                // The server an agent would pick, reached through its own router.
                let k = protocol::placement::server_for(&robot, ids.iter().map(String::as_str))
                    .and_then(|id| ids.iter().position(|i| i == id))
                    .unwrap_or(0);
                let (endpoint, server) = (endpoints[k].clone(), ids[k].clone());
                let studio = studio.clone();
                scope.spawn(move || {
                    instant_robot(&endpoint, &server, &robot, config.jobs_per_robot, &studio)
                })
            })
            .collect();
        let results = handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err("robot thread panicked".into()))
            })
            .collect();
        running.store(false, std::sync::atomic::Ordering::SeqCst);
        if let Some(m) = monitor {
            checkpoints = m.join().unwrap_or_default();
        }
        results
    });
    let wall_s = t.elapsed().as_secs_f64();
    let statuses: Vec<_> = handles.iter().map(|h| h.status()).collect();
    let rss_after = rss_mib().unwrap_or(0.0);
    worker.stop();
    for h in handles {
        h.stop();
    }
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
    let completed: usize = statuses.iter().map(|s| s.completed).sum();
    let done = completed.saturating_sub(servers);
    Ok(ServerBenchRow {
        servers,
        robots,
        jobs_done: done,
        jobs_failed: statuses.iter().map(|s| s.failed + s.cancelled).sum(),
        wall_s,
        jobs_per_min: done as f64 / wall_s * 60.0,
        p50_s: protocol::numeric::percentile_of_sorted(&all, 0.5),
        p99_s: protocol::numeric::percentile_of_sorted(&all, 0.99),
        rss_mib_per_job: (rss_after - rss_before) / done.max(1) as f64,
        checkpoints,
    })
}

/// Polls the first server's status; at each checkpoint of finished jobs records its store,
/// the process's memory and how long a status query takes.
fn watch_checkpoints(
    endpoint: &str,
    server: &str,
    checkpoints: &[usize],
    running: &std::sync::atomic::AtomicBool,
) -> Vec<Checkpoint> {
    let mut reached = Vec::new();
    let Ok(session) =
        robot_agent::agent::open_client(&[endpoint.to_string()], Duration::from_secs(30))
    else {
        return reached;
    };
    let Ok(key) = keys::server_status(server) else {
        return reached;
    };
    let query = |session: &zenoh::Session| -> Option<(serde_json::Value, f64)> {
        let t = Instant::now();
        let replies = session
            .get(&key)
            .timeout(Duration::from_secs(5))
            .wait()
            .ok()?;
        let reply = replies.recv().ok()?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let sample = reply.result().ok()?;
        Some((
            serde_json::from_slice(&sample.payload().to_bytes()).ok()?,
            ms,
        ))
    };
    let mut next = checkpoints.iter().copied().peekable();
    while running.load(std::sync::atomic::Ordering::SeqCst) && next.peek().is_some() {
        std::thread::sleep(Duration::from_millis(200));
        let Some((status, _)) = query(&session) else {
            continue;
        };
        // The warm-up job is not counted.
        let finished = ["completed", "failed", "cancelled"]
            .iter()
            .filter_map(|k| status[k].as_u64())
            .sum::<u64>()
            .saturating_sub(1) as usize;
        while let Some(&at) = next.peek() {
            if finished < at {
                break;
            }
            next.next();
            let mut times: Vec<f64> = (0..7)
                .filter_map(|_| query(&session).map(|q| q.1))
                .collect();
            times.sort_by(f64::total_cmp);
            let store = &status["store"];
            reached.push(Checkpoint {
                jobs: at,
                store_mib: store["file_bytes"].as_f64().unwrap_or(0.0) / (1024.0 * 1024.0),
                store_records: store["records"].as_u64().unwrap_or(0),
                store_captures: store["captures"].as_u64().unwrap_or(0),
                jobs_in_memory: status["jobs_in_memory"].as_u64().unwrap_or(0) as usize,
                rss_mib: rss_mib().unwrap_or(0.0),
                status_query_ms: protocol::numeric::percentile_of_sorted(&times, 0.5),
            });
        }
    }
    let _ = session.close().wait();
    reached
}

/// The footprint table of the rows that reached checkpoints.
pub fn checkpoint_table(rows: &[ServerBenchRow]) -> Option<String> {
    let mut out = vec![
        "| servers | robots | jobs finished | store (MiB) | records | captures | jobs in memory | RSS (MiB) | status query (ms) |".to_string(),
        "|---|---|---|---|---|---|---|---|---|".to_string(),
    ];
    for r in rows {
        for c in &r.checkpoints {
            out.push(format!(
                "| {} | {} | {} | {:.1} | {} | {} | {} | {:.0} | {:.2} |",
                r.servers,
                r.robots,
                c.jobs,
                c.store_mib,
                c.store_records,
                c.store_captures,
                c.jobs_in_memory,
                c.rss_mib,
                c.status_query_ms
            ));
        }
    }
    (out.len() > 2).then(|| out.join("\n"))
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
    server: &str,
    robot: &str,
    jobs: usize,
    studio: &Studio,
) -> Result<Vec<f64>, String> {
    let session = robot_agent::agent::open_client(&[endpoint.to_string()], Duration::from_secs(30))
        .map_err(|e| e.to_string())?;
    let up = keys::robot_uplink(robot, server).map_err(|e| e.to_string())?;
    let down = session
        .declare_subscriber(keys::robot_downlink(robot, server).map_err(|e| e.to_string())?)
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
        "| servers | robots | jobs done | failed | wall (s) | jobs/min | latency p50 (s) | p99 (s) | RSS growth per job (MiB) |".to_string(),
        "|---|---|---|---|---|---|---|---|---|".to_string(),
    ];
    for r in rows {
        out.push(format!(
            "| {} | {} | {} | {} | {:.1} | {:.1} | {:.2} | {:.2} | {:.2} |",
            r.servers,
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
