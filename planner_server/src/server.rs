//! The planning server over Zenoh (SPEC section 3): a router session that accepts robot agents,
//! runs one job per robot through localize → reference → proxy → covering → path → executing →
//! done, and answers monitoring queries in JSON.
//!
//! Threads: one event loop owns all job state (uplink messages, agent liveliness, results of
//! finished work); localization and planning run on rayon's pool and report back through a
//! channel, so a slow plan never blocks other robots' messages. The proxy stage is limited to
//! `gpu_slots` concurrent builds. A robot whose liveliness token disappears has its job
//! cancelled. Malformed, wrong-version or oversized messages get an `Error` reply on the
//! robot's downlink (when the key names a robot) and a log line; nothing else changes.
//!
//! Not yet here (tracked in the fleet issue): persistence across restarts, remote generative
//! workers, access control.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Point3};
use protocol::keys;
use protocol::messages::{self, ErrorKind, JobStage, Message, PosedCapture, WirePose};
use protocol::{Camera, Mesh};
use serde::Serialize;
use zenoh::Wait;

use crate::localization::{
    localize, overview_poses, CarvingConfig, CarvingRegion, Localization, Silhouette,
};
use crate::plan::{plan_in_world, PlanConfig};
use crate::proxy::{HullProxy, PosedImage, ProxyBackend, ProxyInput};
use crate::view_space::ViewSpace;

/// Server configuration.
#[derive(Clone, Debug)]
pub struct ServerConfig {
    /// Zenoh endpoints to listen on (router mode).
    pub listen: Vec<String>,
    /// Where datasets are archived (`{state_dir}/datasets/{robot}/{job}`).
    pub state_dir: PathBuf,
    /// Concurrent proxy builds.
    pub gpu_slots: usize,
    /// Reference views per job.
    pub reference_views: u32,
    /// Planning configuration (α, planner, views, ...).
    pub plan: PlanConfig,
    /// Centre of the table-top carving region in the robot's base frame (m).
    pub region_center_in_base: [f64; 3],
    /// Half extent of the carving region in x and y (m).
    pub region_half: f64,
    /// Height of the carving region (m).
    pub region_height: f64,
    /// Distance of the overview cameras from the region centre (m).
    pub carving_distance: f64,
    /// Carving views per job.
    pub carving_views: usize,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            listen: vec!["tcp/127.0.0.1:7447".into()],
            state_dir: PathBuf::from("osvp-state"),
            gpu_slots: 1,
            reference_views: 3,
            plan: PlanConfig::default(),
            region_center_in_base: [0.5, 0.0, 0.0],
            region_half: 0.22,
            region_height: 0.35,
            carving_distance: 0.45,
            carving_views: 2,
        }
    }
}

/// Why the server could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// Zenoh failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// Bad configuration.
    #[error("invalid server configuration: {0}")]
    Config(String),
}

fn zerr(e: impl std::fmt::Display) -> ServerError {
    ServerError::Zenoh(e.to_string())
}

/// Zenoh configuration of a router listening on `listen`, multicast scouting and gossip off.
pub fn router_config(listen: &[String]) -> Result<zenoh::Config, ServerError> {
    let mut config = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: &str| c.insert_json5(k, v).map_err(zerr);
    set(&mut config, "mode", "\"router\"")?;
    set(
        &mut config,
        "listen/endpoints",
        &serde_json::to_string(listen).map_err(|e| ServerError::Config(e.to_string()))?,
    )?;
    set(&mut config, "scouting/multicast/enabled", "false")?;
    set(&mut config, "scouting/gossip/enabled", "false")?;
    Ok(config)
}

/// Per-stage time of a job (ms).
#[derive(Clone, Debug, Default, Serialize)]
pub struct StageTimes {
    /// Localization.
    pub localize_ms: f64,
    /// Proxy model.
    pub proxy_ms: f64,
    /// Covering + path.
    pub plan_ms: f64,
    /// Execution (plan sent → done).
    pub execute_ms: f64,
}

/// A job as monitoring sees it.
#[derive(Clone, Debug, Serialize)]
pub struct JobRecord {
    /// Job id.
    pub job: String,
    /// Robot id.
    pub robot: String,
    /// Stage.
    pub stage: JobStage,
    /// Views in the plan.
    pub planned_views: usize,
    /// Captures received.
    pub captured: usize,
    /// Views reported unreachable.
    pub unreachable: Vec<u32>,
    /// Movement cost of the plan.
    pub movement_cost: f64,
    /// Stage times.
    pub times: StageTimes,
    /// Last error.
    pub error: Option<String>,
    /// Where the dataset was archived.
    pub dataset: Option<PathBuf>,
}

struct Job {
    record: JobRecord,
    region: CarvingRegion,
    allowed: Vec<bool>,
    reference_views: Vec<u32>,
    carving: Vec<Silhouette>,
    localization: Option<Arc<Localization>>,
    candidates: Vec<Isometry3<f64>>,
    captures: HashMap<u32, PosedCapture>,
    plan_sent: Option<Instant>,
}

/// Work results coming back to the event loop.
enum Outcome {
    Localized {
        job: String,
        result: Result<Box<(Localization, ViewSpace)>, String>,
        ms: f64,
    },
    Proxied {
        job: String,
        result: Result<Mesh, String>,
        ms: f64,
    },
    Planned {
        job: String,
        result: Result<(Vec<u32>, f64), String>,
        ms: f64,
    },
}

/// Server status (JSON on `osvp/server/status`).
#[derive(Clone, Debug, Default, Serialize)]
pub struct ServerStatus {
    /// Crate version.
    pub version: String,
    /// Protocol version.
    pub protocol_version: u16,
    /// Seconds since start.
    pub uptime_s: f64,
    /// Robots with their current job and stage.
    pub robots: Vec<(String, String, JobStage)>,
    /// Jobs waiting for or in localization/planning work.
    pub busy_jobs: usize,
    /// Completed jobs.
    pub completed: usize,
    /// Failed or cancelled jobs.
    pub failed: usize,
    /// Recent errors (newest last, at most 20).
    pub recent_errors: Vec<String>,
}

/// A running server.
pub struct ServerHandle {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    jobs: Arc<Mutex<Vec<JobRecord>>>,
}

impl ServerHandle {
    /// Snapshot of all jobs.
    pub fn jobs(&self) -> Vec<JobRecord> {
        self.jobs.lock().map(|j| j.clone()).unwrap_or_default()
    }

    /// Stops the server and closes its session.
    pub fn stop(mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for ServerHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Starts the server (returns once the router session is open and subscribed).
pub fn start(config: ServerConfig) -> Result<ServerHandle, ServerError> {
    if config.gpu_slots == 0 || config.carving_views == 0 {
        return Err(ServerError::Config(
            "gpu_slots and carving_views must be ≥ 1".into(),
        ));
    }
    let session = zenoh::open(router_config(&config.listen)?)
        .wait()
        .map_err(zerr)?;
    let uplinks = session
        .declare_subscriber(keys::all_robot_uplinks())
        .wait()
        .map_err(zerr)?;
    let alive = session
        .liveliness()
        .declare_subscriber(keys::all_agents_liveliness())
        .wait()
        .map_err(zerr)?;
    let token = session
        .liveliness()
        .declare_token(keys::server_liveliness())
        .wait()
        .map_err(zerr)?;
    let status = Arc::new(Mutex::new(ServerStatus {
        version: env!("CARGO_PKG_VERSION").into(),
        protocol_version: messages::PROTOCOL_VERSION,
        ..ServerStatus::default()
    }));
    let jobs_view = Arc::new(Mutex::new(Vec::<JobRecord>::new()));
    let status_q = status.clone();
    let status_queryable = session
        .declare_queryable(keys::server_status())
        .callback(move |query| {
            let body = status_q
                .lock()
                .ok()
                .and_then(|s| serde_json::to_string(&*s).ok())
                .unwrap_or_else(|| "{}".into());
            let _ = query.reply(query.key_expr().clone(), body).wait();
        })
        .wait()
        .map_err(zerr)?;
    let jobs_q = jobs_view.clone();
    let jobs_queryable = session
        .declare_queryable(format!("{}/server/jobs/*", keys::PREFIX))
        .callback(move |query| {
            let Ok(jobs) = jobs_q.lock() else { return };
            for j in jobs.iter() {
                let Ok(key) = keys::server_job(&j.job) else {
                    continue;
                };
                let Ok(ke) = zenoh::key_expr::KeyExpr::try_from(key.as_str()) else {
                    continue;
                };
                if query.key_expr().intersects(&ke) {
                    if let Ok(body) = serde_json::to_string(j) {
                        let _ = query.reply(ke.clone(), body).wait();
                    }
                }
            }
        })
        .wait()
        .map_err(zerr)?;
    let stop = Arc::new(AtomicBool::new(false));
    let stop_loop = stop.clone();
    let jobs_loop = jobs_view.clone();
    let thread = std::thread::Builder::new()
        .name("osvp-server".into())
        .spawn(move || {
            let mut state = State {
                config,
                session: session.clone(),
                jobs: HashMap::new(),
                robot_job: HashMap::new(),
                next_job: 1,
                started: Instant::now(),
                status,
                jobs_view: jobs_loop,
                proxy_in_flight: 0,
                proxy_queue: std::collections::VecDeque::new(),
                errors: Vec::new(),
            };
            let (tx, rx) = mpsc::channel::<Outcome>();
            while !stop_loop.load(Ordering::SeqCst) {
                match uplinks.recv_timeout(Duration::from_millis(20)) {
                    Ok(Some(sample)) => {
                        let key = sample.key_expr().as_str().to_string();
                        let bytes = sample.payload().to_bytes().to_vec();
                        state.on_uplink(&key, &bytes, &tx);
                    }
                    Ok(None) => {}
                    Err(_) => break,
                }
                while let Ok(Some(sample)) = alive.try_recv() {
                    if sample.kind() == zenoh::sample::SampleKind::Delete {
                        if let Some(robot) = keys::id_after(sample.key_expr().as_str(), "agent") {
                            state.on_robot_lost(robot);
                        }
                    }
                }
                while let Ok(outcome) = rx.try_recv() {
                    state.on_outcome(outcome, &tx);
                }
                state.publish_status();
            }
            drop(status_queryable);
            drop(jobs_queryable);
            drop(token);
            let _ = session.close().wait();
        })
        .map_err(|e| ServerError::Config(e.to_string()))?;
    Ok(ServerHandle {
        stop,
        thread: Some(thread),
        jobs: jobs_view,
    })
}

struct State {
    config: ServerConfig,
    session: zenoh::Session,
    jobs: HashMap<String, Job>,
    robot_job: HashMap<String, String>,
    next_job: u64,
    started: Instant,
    status: Arc<Mutex<ServerStatus>>,
    jobs_view: Arc<Mutex<Vec<JobRecord>>>,
    proxy_in_flight: usize,
    /// Jobs waiting for a proxy slot, first come first served (one job per robot, so no
    /// robot's burst can starve another).
    proxy_queue: std::collections::VecDeque<(String, Vec<PosedImage>)>,
    errors: Vec<String>,
}

fn capture_to_posed(c: &PosedCapture) -> Result<PosedImage, String> {
    let world_from_camera = c
        .world_from_camera
        .isometry()
        .ok_or("invalid capture pose")?;
    let image = c.image.to_rgb()?;
    let mask = c
        .mask
        .as_ref()
        .ok_or("capture without a mask (segment the image first)")?
        .to_mask()?;
    Ok(PosedImage {
        camera: Camera {
            intrinsics: c.intrinsics,
            world_from_camera,
        },
        image,
        mask,
    })
}

impl State {
    fn send(&mut self, robot: &str, message: &Message) {
        let Ok(key) = keys::robot_downlink(robot) else {
            return;
        };
        match messages::encode(message) {
            Ok(bytes) => {
                if let Err(e) = self
                    .session
                    .put(key, bytes)
                    .congestion_control(zenoh::qos::CongestionControl::Block)
                    .wait()
                {
                    self.log_error(format!("sending to {robot}: {e}"));
                }
            }
            Err(e) => self.log_error(format!("encoding for {robot}: {e}")),
        }
    }

    fn log_error(&mut self, message: String) {
        tracing::warn!("{message}");
        self.errors.push(message);
        if self.errors.len() > 20 {
            self.errors.remove(0);
        }
    }

    fn fail(&mut self, job_id: &str, kind: ErrorKind, message: String) {
        let Some(job) = self.jobs.get_mut(job_id) else {
            return;
        };
        job.record.stage = JobStage::Failed;
        job.record.error = Some(message.clone());
        let robot = job.record.robot.clone();
        self.log_error(format!("{job_id}: {message}"));
        self.send(
            &robot,
            &Message::Error {
                job: Some(job_id.to_string()),
                kind,
                message,
            },
        );
    }

    fn on_uplink(&mut self, key: &str, bytes: &[u8], tx: &mpsc::Sender<Outcome>) {
        let Some(robot) = keys::id_after(key, "robot").map(str::to_string) else {
            self.log_error(format!("message on unexpected key {key}"));
            return;
        };
        let message = match messages::decode(bytes) {
            Ok(m) => m,
            Err(e) => {
                let kind = if matches!(e, messages::WireError::Version { .. }) {
                    ErrorKind::UnsupportedVersion
                } else {
                    ErrorKind::BadMessage
                };
                self.log_error(format!("from {robot}: {e}"));
                self.send(
                    &robot,
                    &Message::Error {
                        job: None,
                        kind,
                        message: e.to_string(),
                    },
                );
                return;
            }
        };
        // A robot speaks only for itself and only about its current job.
        let current = self.robot_job.get(&robot).cloned();
        let job_of = |m: &Message| -> Option<String> {
            match m {
                Message::CarvingCapture { job, .. }
                | Message::Reachability { job, .. }
                | Message::Progress { job, .. }
                | Message::CaptureUpload { job, .. }
                | Message::ExecutionDone { job, .. }
                | Message::Cancel { job, .. } => Some(job.clone()),
                Message::Error { job, .. } => job.clone(),
                _ => None,
            }
        };
        if let Some(job) = job_of(&message) {
            if current.as_deref() != Some(job.as_str()) {
                self.send(
                    &robot,
                    &Message::Error {
                        job: Some(job),
                        kind: ErrorKind::WrongState,
                        message: "not this robot's current job".into(),
                    },
                );
                return;
            }
        }
        match message {
            Message::Hello {
                robot: named,
                description,
                resume_job,
                ..
            } => {
                if named != robot {
                    self.send(
                        &robot,
                        &Message::Error {
                            job: None,
                            kind: ErrorKind::BadMessage,
                            message: format!("hello names {named} on {robot}'s key"),
                        },
                    );
                    return;
                }
                if let Some(job_id) = resume_job.filter(|j| self.jobs.contains_key(j)) {
                    let stage = self.jobs[&job_id].record.stage;
                    self.send(
                        &robot,
                        &Message::HelloAck {
                            job: job_id,
                            stage,
                            carving_poses: Vec::new(),
                        },
                    );
                    return;
                }
                let Some(world_from_base) = description.world_from_base.isometry() else {
                    return;
                };
                let job_id = format!("job-{:06}", self.next_job);
                self.next_job += 1;
                let region = self.region(&world_from_base);
                let poses: Vec<WirePose> = overview_poses(
                    &region,
                    self.config.carving_distance,
                    self.config.carving_views,
                )
                .iter()
                .map(WirePose::from)
                .collect();
                self.jobs.insert(
                    job_id.clone(),
                    Job {
                        record: JobRecord {
                            job: job_id.clone(),
                            robot: robot.clone(),
                            stage: JobStage::Localize,
                            planned_views: 0,
                            captured: 0,
                            unreachable: Vec::new(),
                            movement_cost: 0.0,
                            times: StageTimes::default(),
                            error: None,
                            dataset: None,
                        },
                        region,
                        allowed: Vec::new(),
                        reference_views: Vec::new(),
                        carving: Vec::new(),
                        localization: None,
                        candidates: Vec::new(),
                        captures: HashMap::new(),
                        plan_sent: None,
                    },
                );
                if let Some(old) = self.robot_job.insert(robot.clone(), job_id.clone()) {
                    if let Some(j) = self.jobs.get_mut(&old) {
                        if !matches!(j.record.stage, JobStage::Done | JobStage::Failed) {
                            j.record.stage = JobStage::Cancelled;
                        }
                    }
                }
                self.send(
                    &robot,
                    &Message::HelloAck {
                        job: job_id,
                        stage: JobStage::Localize,
                        carving_poses: poses,
                    },
                );
            }
            Message::CarvingCapture { job, captures } => {
                if self.jobs[&job].record.stage != JobStage::Localize {
                    return;
                }
                let silhouettes: Result<Vec<Silhouette>, String> = captures
                    .iter()
                    .map(|c| {
                        capture_to_posed(c).map(|p| Silhouette {
                            camera: p.camera,
                            mask: p.mask,
                        })
                    })
                    .collect();
                let silhouettes = match silhouettes {
                    Ok(s) => s,
                    Err(e) => return self.fail(&job, ErrorKind::BadMessage, e),
                };
                let config = self.config.plan.clone();
                let Some(j) = self.jobs.get_mut(&job) else {
                    return;
                };
                j.carving = silhouettes.clone();
                let region = j.region;
                let tx = tx.clone();
                rayon::spawn(move || {
                    let t = Instant::now();
                    let result = localize(&silhouettes, &region, &CarvingConfig::default())
                        .map_err(|e| e.to_string())
                        .and_then(|loc| {
                            ViewSpace::hemisphere(
                                loc.center,
                                config.radius_factor * loc.size,
                                config.views,
                            )
                            .map(|vs| Box::new((loc, vs)))
                            .map_err(|e| e.to_string())
                        });
                    let _ = tx.send(Outcome::Localized {
                        job,
                        result,
                        ms: t.elapsed().as_secs_f64() * 1e3,
                    });
                });
            }
            Message::Reachability {
                job,
                reachable,
                reference_views,
                captures,
            } => {
                let Some(j) = self.jobs.get_mut(&job) else {
                    return;
                };
                if j.record.stage != JobStage::Reference || reachable.len() != j.candidates.len() {
                    return self.fail(
                        &job,
                        ErrorKind::WrongState,
                        "unexpected reachability".into(),
                    );
                }
                let references: Result<Vec<PosedImage>, String> =
                    captures.iter().map(capture_to_posed).collect();
                let references = match references {
                    Ok(r) => r,
                    Err(e) => return self.fail(&job, ErrorKind::BadMessage, e),
                };
                let mut allowed = reachable.clone();
                for &v in &reference_views {
                    allowed[v as usize] = true;
                }
                j.record.stage = JobStage::Proxy;
                j.allowed = allowed;
                j.reference_views = reference_views;
                self.proxy_queue.push_back((job, references));
                self.dispatch_proxies(tx);
            }
            Message::CaptureUpload {
                job,
                sequence,
                capture,
                ..
            } => {
                let Some(j) = self.jobs.get_mut(&job) else {
                    return;
                };
                // Idempotent: a re-sent capture replaces itself.
                j.captures.insert(sequence, capture);
                j.record.captured = j.captures.len();
            }
            Message::Progress {
                job, unreachable, ..
            } => {
                if let Some(j) = self.jobs.get_mut(&job) {
                    j.record.unreachable = unreachable;
                }
            }
            Message::ExecutionDone {
                job, unreachable, ..
            } => self.finish(&job, unreachable),
            Message::Cancel { job, reason } => {
                if let Some(j) = self.jobs.get_mut(&job) {
                    j.record.stage = JobStage::Cancelled;
                    j.record.error = Some(reason);
                }
            }
            Message::Error { job, message, .. } => {
                if let Some(job) = job {
                    if let Some(j) = self.jobs.get_mut(&job) {
                        j.record.stage = JobStage::Failed;
                        j.record.error = Some(message.clone());
                    }
                }
                self.log_error(format!("{robot} reports: {message}"));
            }
            other => {
                self.send(
                    &robot,
                    &Message::Error {
                        job: None,
                        kind: ErrorKind::WrongState,
                        message: format!(
                            "unexpected message from an agent: {:?}",
                            std::mem::discriminant(&other)
                        ),
                    },
                );
            }
        }
    }
}

impl State {
    /// The carving region of a robot: the configured box in front of its base.
    fn region(&self, world_from_base: &Isometry3<f64>) -> CarvingRegion {
        let c = world_from_base * Point3::from(self.config.region_center_in_base);
        let (h, z) = (self.config.region_half, self.config.region_height);
        CarvingRegion {
            min: Point3::new(c.x - h, c.y - h, c.z),
            max: Point3::new(c.x + h, c.y + h, c.z + z),
        }
    }

    /// Starts proxy builds while slots are free.
    fn dispatch_proxies(&mut self, tx: &mpsc::Sender<Outcome>) {
        while self.proxy_in_flight < self.config.gpu_slots {
            let Some((job_id, references)) = self.proxy_queue.pop_front() else {
                return;
            };
            let Some(job) = self.jobs.get(&job_id) else {
                continue;
            };
            if job.record.stage != JobStage::Proxy {
                continue;
            }
            let Some(loc) = job.localization.clone() else {
                continue;
            };
            let carving = job.carving.clone();
            self.proxy_in_flight += 1;
            let tx = tx.clone();
            rayon::spawn(move || {
                let t = Instant::now();
                let result = HullProxy::default()
                    .build(&ProxyInput {
                        carving: &carving,
                        reference: &references,
                        localization: &loc,
                    })
                    .map_err(|e| e.to_string());
                let _ = tx.send(Outcome::Proxied {
                    job: job_id,
                    result,
                    ms: t.elapsed().as_secs_f64() * 1e3,
                });
            });
        }
    }

    fn on_outcome(&mut self, outcome: Outcome, tx: &mpsc::Sender<Outcome>) {
        match outcome {
            Outcome::Localized { job, result, ms } => {
                let Some(j) = self.jobs.get_mut(&job) else {
                    return;
                };
                if j.record.stage != JobStage::Localize {
                    return;
                }
                j.record.times.localize_ms = ms;
                match result {
                    Ok(boxed) => {
                        let (loc, view_space) = *boxed;
                        let center = loc.center;
                        let size = loc.size;
                        j.candidates = view_space
                            .views
                            .iter()
                            .map(|v| v.world_from_camera)
                            .collect();
                        j.localization = Some(Arc::new(loc));
                        j.record.stage = JobStage::Reference;
                        let robot = j.record.robot.clone();
                        let message = Message::ViewSpace {
                            job,
                            center: center.coords.into(),
                            size,
                            candidates: j.candidates.iter().map(WirePose::from).collect(),
                            reference_count: self.config.reference_views,
                        };
                        self.send(&robot, &message);
                    }
                    Err(e) => self.fail(&job, ErrorKind::Localization, e),
                }
            }
            Outcome::Proxied { job, result, ms } => {
                self.proxy_in_flight = self.proxy_in_flight.saturating_sub(1);
                self.dispatch_proxies(tx);
                let Some(j) = self.jobs.get_mut(&job) else {
                    return;
                };
                if j.record.stage != JobStage::Proxy {
                    return;
                }
                j.record.times.proxy_ms = ms;
                let proxy = match result {
                    Ok(p) => p,
                    Err(e) => return self.fail(&job, ErrorKind::Proxy, e),
                };
                let Some(loc) = j.localization.clone() else {
                    return;
                };
                j.record.stage = JobStage::Covering;
                let mut cfg = self.config.plan.clone();
                cfg.allowed = Some(j.allowed.clone());
                cfg.fixed_views = j.reference_views.iter().map(|&v| v as usize).collect();
                // The arm stands at the last reference view: the path starts there.
                cfg.start_view = j.reference_views.last().map(|&v| v as usize);
                let tx = tx.clone();
                rayon::spawn(move || {
                    let t = Instant::now();
                    let result = plan_in_world(
                        &proxy,
                        loc.center,
                        loc.size,
                        &nalgebra::Similarity3::identity(),
                        &cfg,
                    )
                    .map(|p| (p.path.iter().map(|&v| v as u32).collect(), p.movement_cost))
                    .map_err(|e| e.to_string());
                    let _ = tx.send(Outcome::Planned {
                        job,
                        result,
                        ms: t.elapsed().as_secs_f64() * 1e3,
                    });
                });
            }
            Outcome::Planned { job, result, ms } => {
                let Some(j) = self.jobs.get_mut(&job) else {
                    return;
                };
                if j.record.stage != JobStage::Covering {
                    return;
                }
                j.record.times.plan_ms = ms;
                match result {
                    Ok((path, cost)) => {
                        j.record.stage = JobStage::Executing;
                        j.record.planned_views = path.len();
                        j.record.movement_cost = cost;
                        j.plan_sent = Some(Instant::now());
                        let poses = path
                            .iter()
                            .map(|&v| WirePose::from(&j.candidates[v as usize]))
                            .collect();
                        let robot = j.record.robot.clone();
                        self.send(
                            &robot,
                            &Message::Plan {
                                job,
                                path,
                                poses,
                                movement_cost: cost,
                            },
                        );
                    }
                    Err(e) => self.fail(&job, ErrorKind::Planning, e),
                }
            }
        }
    }

    fn on_robot_lost(&mut self, robot: &str) {
        let Some(job) = self.robot_job.get(robot).cloned() else {
            return;
        };
        if let Some(j) = self.jobs.get_mut(&job) {
            if !matches!(
                j.record.stage,
                JobStage::Done | JobStage::Failed | JobStage::Cancelled
            ) {
                j.record.stage = JobStage::Cancelled;
                j.record.error = Some("the robot's liveliness token disappeared".into());
                self.log_error(format!("{job}: cancelled, {robot} is gone"));
            }
        }
    }

    /// Marks a job done and archives its captures as a dataset.
    fn finish(&mut self, job_id: &str, unreachable: Vec<u32>) {
        let Some(j) = self.jobs.get_mut(job_id) else {
            return;
        };
        if j.record.stage != JobStage::Executing {
            return;
        }
        j.record.unreachable = unreachable;
        j.record.times.execute_ms = j.plan_sent.map_or(0.0, |t| t.elapsed().as_secs_f64() * 1e3);
        let mut sequences: Vec<&u32> = j.captures.keys().collect();
        sequences.sort();
        let mut frames = Vec::new();
        let mut intrinsics = None;
        for s in sequences {
            let c = &j.captures[s];
            let (Some(pose), Ok(image)) = (c.world_from_camera.isometry(), c.image.to_rgb()) else {
                continue;
            };
            intrinsics.get_or_insert(c.intrinsics);
            frames.push(protocol::dataset::DatasetFrame {
                image,
                mask: c.mask.as_ref().and_then(|m| m.to_mask().ok()),
                world_from_camera: pose,
            });
        }
        let dir = self
            .config
            .state_dir
            .join("datasets")
            .join(&j.record.robot)
            .join(job_id);
        let center = j.localization.as_ref().map(|l| l.center.coords.into());
        let radius = j.localization.as_ref().map(|l| l.size);
        let info = protocol::dataset::DatasetInfo {
            units: "m".into(),
            camera_convention:
                "transform_matrix = camera-to-world, OpenGL camera axes; not re-centred".into(),
            object_center: center,
            object_radius: radius,
            source: format!("osvp server archive of {job_id} ({})", j.record.robot),
        };
        let archived = intrinsics
            .map(|intr| protocol::dataset::write_dataset(&dir, &intr, &frames, info, &|_| Ok(())));
        j.record.stage = JobStage::Done;
        match archived {
            Some(Ok(_)) => j.record.dataset = Some(dir),
            Some(Err(e)) => {
                let msg = format!("{job_id}: archiving failed: {e}");
                self.log_error(msg);
            }
            None => {}
        }
    }

    fn publish_status(&mut self) {
        let records: Vec<JobRecord> = self.jobs.values().map(|j| j.record.clone()).collect();
        if let Ok(mut s) = self.status.lock() {
            s.uptime_s = self.started.elapsed().as_secs_f64();
            s.robots = self
                .robot_job
                .iter()
                .filter_map(|(r, j)| {
                    self.jobs
                        .get(j)
                        .map(|job| (r.clone(), j.clone(), job.record.stage))
                })
                .collect();
            s.busy_jobs = records
                .iter()
                .filter(|r| {
                    matches!(
                        r.stage,
                        JobStage::Localize | JobStage::Proxy | JobStage::Covering
                    )
                })
                .count();
            s.completed = records.iter().filter(|r| r.stage == JobStage::Done).count();
            s.failed = records
                .iter()
                .filter(|r| matches!(r.stage, JobStage::Failed | JobStage::Cancelled))
                .count();
            s.recent_errors = self.errors.clone();
        }
        if let Ok(mut v) = self.jobs_view.lock() {
            *v = records;
        }
    }
}
