//! The agent: one robot's side of a job over Zenoh, driving a [`Robot`].
//!
//! State machine: hello → capture the carving views → (view space) compute reachability and
//! capture the reference views → (plan) move to each planned view with IK nearest the current
//! joints and a collision-free motion, capture, upload → done. Captures are also written to a
//! local dataset. A view that no motion reaches is skipped and reported as unreachable.
//! The agent holds a liveliness token for its whole session, so the server cancels its job if
//! the agent dies. It watches the servers' tokens in turn and talks to one server, chosen by
//! rendezvous hashing over the live ones ([`protocol::placement`]) when a job starts and kept
//! for the job: when that server comes back after a restart (or nothing arrived for
//! `resync_interval`) it sends a hello naming its job and replays what the server may lack; when
//! it stays gone for `failover_after` while another server is live, the agent hands the job
//! over to the survivor of its choice (carving, reachability and plan so far). A server whose
//! planning settings differ answers with its own view space: the job starts over from there
//! (reachability, references, plan, execution), keeping its carving. After execution it uploads
//! again whatever capture the server's `JobStatus` does not list.
//! `osvp/robot/{robot}/status` answers its state in JSON.
//!
//! The waits for the server run on a tokio runtime of the agent's own ([`link`]); the robot's
//! steps run on the caller's thread between them.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::{Point3, Vector3};
use protocol::keys;
use protocol::messages::{PosedCapture, WireImage, WirePose};
use serde::Serialize;
use zenoh::Wait;

use crate::cell::Cell;
use crate::motion::MotionConfig;
use crate::reference_views::{carved_footprint, object_axes};
use crate::robot::{Capture, Robot, StopSignal};
use crate::segmentation::{Backgrounds, SegmentationConfig};

mod job;
mod link;

/// Called on every change of the agent's state (progress bars, logs).
#[derive(Clone)]
pub struct ProgressHook(pub Arc<dyn Fn(&AgentStatus) + Send + Sync>);

impl std::fmt::Debug for ProgressHook {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ProgressHook")
    }
}

/// Agent configuration.
#[derive(Clone, Debug)]
pub struct AgentConfig {
    /// Robot id (a single key chunk).
    pub robot: String,
    /// How long to wait for each server reply (a server restart in between extends it).
    pub reply_timeout: Duration,
    /// While waiting, re-announce the job this often when nothing arrives (covers a server
    /// restart whose liveliness change was missed).
    pub resync_interval: Duration,
    /// How long the job's server may be gone before the job moves to another live server
    /// (a restart quicker than this keeps the job where it is).
    pub failover_after: Duration,
    /// Motion planning options.
    pub motion: MotionConfig,
    /// Safety sphere radius as a multiple of the object size.
    pub safety_margin: f64,
    /// Where the local dataset is written (`{out}/transforms.json`, ...), if anywhere.
    pub out: Option<PathBuf>,
    /// Progress callback.
    pub on_progress: Option<ProgressHook>,
    /// Fault injection for soak tests: this fraction of capture uploads is not sent the first
    /// time (as if lost on the way); the acknowledgement at the end recovers them. 0 in use.
    pub upload_drop_rate: f64,
    /// The work cell: its table and fixtures are avoided by every motion.
    pub cell: Cell,
    /// Stops the agent: after the step in progress the job ends (the server is told); the
    /// agent sets its motion cancel when the server cancels the job (shared with the driver).
    pub stop: StopSignal,
    /// Empty-cell images ([`crate::segmentation::calibrate_background`]): a capture the robot
    /// gives without a mask is segmented against the one taken at its pose.
    pub backgrounds: Option<Arc<Backgrounds>>,
    /// Thresholds of that segmentation.
    pub segmentation: SegmentationConfig,
    /// When views of the plan fail during execution, ask the server to re-plan the rest (else
    /// the remaining path is executed as planned).
    pub replan: bool,
    /// Motions that may fail in a row before the job fails (a driver that lost the arm fails
    /// every motion).
    pub max_failed_motions: usize,
}

impl AgentConfig {
    /// Defaults for a robot id.
    pub fn new(robot: &str) -> Self {
        Self {
            robot: robot.into(),
            reply_timeout: Duration::from_secs(300),
            resync_interval: Duration::from_secs(10),
            failover_after: Duration::from_secs(1),
            motion: MotionConfig::default(),
            safety_margin: 1.2,
            out: None,
            on_progress: None,
            upload_drop_rate: 0.0,
            cell: Cell::default(),
            stop: StopSignal::default(),
            backgrounds: None,
            segmentation: SegmentationConfig::default(),
            replan: true,
            max_failed_motions: 3,
        }
    }
}

/// Why a job failed on the agent side.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// Zenoh failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// No reply in time.
    #[error("no reply from the server within {0:?} (waiting for {1})")]
    Timeout(Duration, &'static str),
    /// The server reported an error.
    #[error("server error ({kind:?}): {message}")]
    Server {
        /// Kind.
        kind: protocol::messages::ErrorKind,
        /// Message.
        message: String,
    },
    /// The job was cancelled.
    #[error("job cancelled: {0}")]
    Cancelled(String),
    /// The robot failed.
    #[error("robot: {0}")]
    Robot(String),
    /// Bad configuration.
    #[error("invalid agent configuration: {0}")]
    Config(String),
    /// The Zenoh client configuration could not be made.
    #[error("invalid client configuration: {0}")]
    ClientConfig(#[from] protocol::client::ClientConfigError),
}

fn zerr(e: impl std::fmt::Display) -> AgentError {
    AgentError::Zenoh(e.to_string())
}

pub use protocol::monitoring::AgentStatus;

/// What the agent did.
#[derive(Clone, Debug, Serialize)]
pub struct AgentReport {
    /// Robot id.
    pub robot: String,
    /// Job id.
    pub job: String,
    /// Views in the plan.
    pub planned: usize,
    /// Views captured.
    pub captured: usize,
    /// Candidate indices found unreachable at execution.
    pub unreachable: Vec<u32>,
    /// Movement cost of the plan (m).
    pub movement_cost: f64,
    /// Seconds from hello to the plan.
    pub planning_s: f64,
    /// Seconds of execution.
    pub execution_s: f64,
    /// Times the job was resumed with a (restarted) server.
    pub resumes: u32,
    /// The server that finished the job.
    pub server: String,
    /// Times the job moved to another server.
    pub handovers: u32,
    /// Times the job started over from another server's view space.
    pub replans: u32,
    /// Revisions of the plan after views failed during execution.
    pub path_replans: u32,
    /// Capture uploads the server did not acknowledge the first time and got again.
    pub reuploads: usize,
    /// Every executed motion of the job, in order (carving, references, plan, home).
    pub motions: Vec<MotionRecord>,
    /// Object axes the reference views were chosen along (x: the carved footprint's principal
    /// axis, z up).
    pub reference_axes: [[f64; 3]; 3],
    /// Reference captures among [`AgentReport::captures`] (the first ones): views of the plan
    /// that the path does not visit again.
    pub references: usize,
    /// The dataset's frames in order: the reference captures, then the captured plan views
    /// (for the caller's dataset checks).
    #[serde(skip)]
    pub captures: Vec<Capture>,
}

/// One executed motion's timing figures.
#[derive(Clone, Debug, Serialize)]
pub struct MotionRecord {
    /// Its duration as executed (s).
    pub duration_s: f64,
    /// The same path's rest-to-rest trapezoid duration (s), the timing before the cone program.
    pub rest_to_rest_s: f64,
    /// Timed by the cone program.
    pub time_optimal: bool,
    /// The cone program's set-up and solve time (s), when it ran.
    pub solve_s: Option<f64>,
}

impl MotionRecord {
    fn of(motion: &crate::motion::Motion) -> Self {
        Self {
            duration_s: motion.duration,
            rest_to_rest_s: motion.timing.rest_to_rest_s,
            time_optimal: motion.timing.time_optimal,
            solve_s: motion.timing.solve.map(|s| s.solve_s),
        }
    }
}

/// The object's axes for the reference views: x along the principal axis of the footprint that
/// the carving silhouettes (with masks) leave around `center` (z up); world axes when the
/// footprint is too small to have one.
pub fn reference_axes(
    carving: &[Capture],
    center: &Point3<f64>,
    size: f64,
    floor: f64,
) -> [Vector3<f64>; 3] {
    let silhouettes: Vec<(protocol::Camera, &protocol::Mask)> = carving
        .iter()
        .filter_map(|c| c.mask.as_ref().map(|m| (c.camera, m)))
        .collect();
    let footprint = carved_footprint(&silhouettes, center, size, floor);
    if silhouettes.is_empty() || footprint.len() < 3 {
        tracing::info!("no carved footprint: reference views along the world axes");
        return [Vector3::x(), Vector3::y(), Vector3::z()];
    }
    object_axes(&footprint)
}

fn posed(capture: &Capture) -> PosedCapture {
    PosedCapture {
        intrinsics: capture.camera.intrinsics,
        world_from_camera: WirePose::from(&capture.camera.world_from_camera),
        image: WireImage::rgb(&capture.image),
        mask: capture.mask.as_ref().map(WireImage::mask),
    }
}

/// Client-mode Zenoh configuration connecting to `connect`, multicast scouting off.
pub fn client_config(connect: &[String]) -> Result<zenoh::Config, AgentError> {
    client_config_as(connect, None)
}

/// [`client_config`] authenticating as `user` with `password` (a server with access control
/// checks them against its dictionary and grants the username's keys only).
pub fn client_config_as(
    connect: &[String],
    credentials: Option<(&str, &str)>,
) -> Result<zenoh::Config, AgentError> {
    let mut config = zenoh::Config::default();
    for (key, value) in protocol::client::client_entries(connect, credentials)? {
        config.insert_json5(key, &value).map_err(zerr)?;
    }
    Ok(config)
}

/// Adds the root CA (PEM) that a server's TLS certificate is checked against, for `tls/`
/// endpoints in `connect` (the certificate must name the endpoint's host).
pub fn with_tls_root_ca(
    mut config: zenoh::Config,
    root_ca: &std::path::Path,
) -> Result<zenoh::Config, AgentError> {
    let (key, value) = protocol::client::tls_root_ca_entry(root_ca)?;
    config.insert_json5(key, &value).map_err(zerr)?;
    Ok(config)
}

/// Opens a client session on `connect`, retrying every 250 ms for up to `patience` while no
/// router answers (agents and workers may start before the server). Once open, Zenoh itself
/// reconnects to a restarted router and re-declares the session's subscribers and tokens.
pub fn open_client(connect: &[String], patience: Duration) -> Result<zenoh::Session, AgentError> {
    open_client_with(client_config(connect)?, patience)
}

/// [`open_client`] with a prepared configuration (e.g. from [`client_config_as`]).
pub fn open_client_with(
    config: zenoh::Config,
    patience: Duration,
) -> Result<zenoh::Session, AgentError> {
    let deadline = Instant::now() + patience;
    loop {
        match zenoh::open(config.clone()).wait() {
            Ok(session) => return Ok(session),
            Err(e) if Instant::now() >= deadline => return Err(zerr(e)),
            Err(_) => std::thread::sleep(Duration::from_millis(250)),
        }
    }
}

/// Runs one job to completion on an open session.
pub fn run_job(
    session: &zenoh::Session,
    config: &AgentConfig,
    robot: &mut dyn Robot,
) -> Result<AgentReport, AgentError> {
    let status = Arc::new(Mutex::new(AgentStatus {
        robot: config.robot.clone(),
        phase: "starting".into(),
        ..AgentStatus::default()
    }));
    let status_key =
        keys::robot_status(&config.robot).map_err(|e| AgentError::Config(e.to_string()))?;
    let status_q = status.clone();
    let reply_key = status_key.clone();
    let _status_queryable = session
        .declare_queryable(&status_key)
        .callback(move |query| {
            let body = status_q
                .lock()
                .ok()
                .and_then(|s| serde_json::to_string(&*s).ok())
                .unwrap_or_else(|| "{}".into());
            let _ = query
                .reply(&reply_key, body)
                .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
                .wait();
        })
        .wait()
        .map_err(zerr)?;
    let result = job::run_job_inner(session, config, robot, status.clone());
    // A cancelled job's motion cancel must not reach the next job.
    config.stop.clear_cancel();
    if let Ok(mut s) = status.lock() {
        match &result {
            Ok(_) => s.phase = "done".into(),
            Err(e) => {
                s.phase = "failed".into();
                s.error = Some(e.to_string());
            }
        }
        if let Some(hook) = &config.on_progress {
            (hook.0)(&s);
        }
    }
    result
}
