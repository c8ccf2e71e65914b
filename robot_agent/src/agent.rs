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
//! over to the survivor of its choice (carving, reachability and plan so far). After execution
//! it uploads again whatever capture the server's `JobStatus` does not list.
//! `osvp/robot/{robot}/status` answers its state in JSON.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Point3, Vector3};
use protocol::keys;
use protocol::messages::{
    self, ErrorKind, HandedPlan, HandedReachability, JobStage, Message, PosedCapture,
    RobotDescription, WireImage, WirePose,
};
use protocol::placement;
use serde::Serialize;
use zenoh::Wait;

use crate::cell::Cell;
use crate::collision::{CollisionChecker, Environment, SafetyVolume};
use crate::motion::{MotionConfig, MotionPlanner};
use crate::reachability::reachability;
use crate::reference_views::{carved_footprint, object_axes, reference_views};
use crate::robot::{Capture, Robot, StopSignal};
use crate::segmentation::{Backgrounds, SegmentationConfig};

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
        kind: ErrorKind,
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

/// The agent's state (JSON on `osvp/robot/{robot}/status`).
#[derive(Clone, Debug, Default, Serialize)]
pub struct AgentStatus {
    /// Robot id.
    pub robot: String,
    /// Current job.
    pub job: Option<String>,
    /// What the agent is doing.
    pub phase: String,
    /// Plan views captured.
    pub captured: usize,
    /// Plan views.
    pub total: usize,
    /// Plan views found unreachable.
    pub unreachable: usize,
    /// The server the agent talks to.
    pub server: Option<String>,
    /// Whether that server's liveliness token is present.
    pub server_present: bool,
    /// Times the agent re-announced its job to a (restarted) server.
    pub resumes: u32,
    /// Times the agent moved its job to another server.
    pub handovers: u32,
    /// The error that ended the job, if any.
    pub error: Option<String>,
}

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
    /// Capture uploads the server did not acknowledge the first time and got again.
    pub reuploads: usize,
    /// Every executed motion of the job, in order (carving, references, plan, home).
    pub motions: Vec<MotionRecord>,
    /// Object axes the reference views were chosen along (x: the carved footprint's principal
    /// axis, z up).
    pub reference_axes: [[f64; 3]; 3],
    /// Poses of the captured plan views, in order (for the caller's dataset checks).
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

type SampleSubscriber =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// The agent's side of the conversation: sends, waits, rejoins a restarted server and moves
/// the job to another server when its own is gone.
struct Link<'a> {
    session: &'a zenoh::Session,
    robot: String,
    description: RobotDescription,
    downlink: SampleSubscriber,
    servers_alive: SampleSubscriber,
    /// Servers whose liveliness token is present.
    live: BTreeSet<String>,
    /// The server the agent talks to.
    server: Option<String>,
    /// When the current server's token disappeared (it is gone while this is set).
    lost_at: Option<Instant>,
    failover: Duration,
    timeout: Duration,
    resync: Duration,
    hello: Message,
    job: Option<String>,
    /// What the agent sent for the job that a restarted server may lack (replayed on resume).
    journal: Vec<Message>,
    /// The plan received (handed over with the journal when the job moves).
    plan: Option<HandedPlan>,
    /// Times the agent (re)joined a server for the job: resumes and handovers.
    joins: u32,
    /// When the live servers were last asked for.
    last_probe: Instant,
    last_heard: Instant,
    status: Arc<Mutex<AgentStatus>>,
    hook: Option<ProgressHook>,
    stop: StopSignal,
    /// Every view is captured: a stop waits for the server's acknowledgement.
    finishing: bool,
}

impl Link<'_> {
    fn check_stop(&self) -> Result<(), AgentError> {
        if self.stop.stop_requested() && !self.finishing {
            return Err(AgentError::Cancelled("the agent is stopping".into()));
        }
        Ok(())
    }

    fn send(&self, message: &Message) -> Result<(), AgentError> {
        let server = self
            .server
            .as_deref()
            .ok_or(AgentError::Timeout(self.timeout, "a planning server"))?;
        let key = keys::robot_uplink(&self.robot, server)
            .map_err(|e| AgentError::Config(e.to_string()))?;
        let bytes = messages::encode(message).map_err(|e| AgentError::Config(e.to_string()))?;
        self.session
            .put(key, bytes)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .map_err(zerr)
    }

    /// Sends and remembers for replay.
    fn send_journaled(&mut self, message: Message) -> Result<(), AgentError> {
        self.send(&message)?;
        self.journal.push(message);
        Ok(())
    }

    fn update(&self, f: impl FnOnce(&mut AgentStatus)) {
        if let Ok(mut s) = self.status.lock() {
            f(&mut s);
            if let Some(hook) = &self.hook {
                (hook.0)(&s);
            }
        }
    }

    /// Re-announces the job (the server answers with its stage and what the agent waits for).
    fn resume(&mut self) -> Result<(), AgentError> {
        let Some(job) = self.job.clone() else {
            return self.send(&self.hello);
        };
        let mut hello = self.hello.clone();
        if let Message::Hello { resume_job, .. } = &mut hello {
            *resume_job = Some(job);
        }
        self.last_heard = Instant::now();
        self.joins += 1;
        self.update(|s| s.resumes += 1);
        self.send(&hello)
    }

    /// The job with everything the agent sent and received for it, for a new server.
    fn handover(&self, job: &str) -> Message {
        let mut carving = Vec::new();
        let mut reachability = None;
        for m in &self.journal {
            match m {
                Message::CarvingCapture { captures, .. } => carving = captures.clone(),
                Message::Reachability {
                    reachable,
                    reference_views,
                    captures,
                    ..
                } => {
                    reachability = Some(HandedReachability {
                        reachable: reachable.clone(),
                        reference_views: reference_views.clone(),
                        captures: captures.clone(),
                    })
                }
                _ => {}
            }
        }
        Message::Handover {
            robot: self.robot.clone(),
            description: self.description.clone(),
            job: job.to_string(),
            carving,
            reachability,
            plan: self.plan.clone(),
        }
    }

    /// Talks to `server` from now on: a job in progress is handed over, else the hello goes
    /// there.
    fn move_to(&mut self, server: String) -> Result<(), AgentError> {
        tracing::info!(
            "{}: server {} gone; moving to {server}",
            self.robot,
            self.server.as_deref().unwrap_or("-")
        );
        self.server = Some(server.clone());
        self.lost_at = None;
        self.last_heard = Instant::now();
        self.joins += 1;
        self.update(|s| {
            s.server = Some(server);
            s.server_present = true;
            s.handovers += 1;
        });
        match self.job.clone() {
            Some(job) => self.send(&self.handover(&job)),
            None => self.send(&self.hello),
        }
    }

    /// Drains the servers' liveliness changes: the agent's server coming back gets a resume;
    /// when it has been gone for `failover` and another is live, the job moves there.
    fn poll_server(&mut self) -> Result<(), AgentError> {
        while let Ok(Some(sample)) = self.servers_alive.try_recv() {
            let Some(id) = keys::id_after(sample.key_expr().as_str(), "server") else {
                continue;
            };
            let ours = self.server.as_deref() == Some(id);
            if sample.kind() == zenoh::sample::SampleKind::Delete {
                self.live.remove(id);
                if ours && self.lost_at.is_none() {
                    self.lost_at = Some(Instant::now());
                    self.update(|s| s.server_present = false);
                    tracing::warn!("server {id} gone; waiting for it or another");
                }
            } else {
                self.live.insert(id.to_string());
                if ours && self.lost_at.is_some() {
                    self.lost_at = None;
                    self.update(|s| s.server_present = true);
                    tracing::info!("server {id} present again; re-announcing");
                    self.resume()?;
                }
            }
        }
        if self.lost_at.is_some_and(|at| at.elapsed() >= self.failover) {
            // Ask, too (at most twice a second): after this session moves to another router,
            // tokens already there may not be announced again.
            if self.last_probe.elapsed() >= Duration::from_millis(500) {
                self.last_probe = Instant::now();
                self.probe_servers();
            }
            if let Some(current) = self.server.clone().filter(|s| self.live.contains(s)) {
                self.lost_at = None;
                self.update(|s| s.server_present = true);
                tracing::info!("server {current} answers again; re-announcing");
                return self.resume();
            }
            let next = placement::server_for(&self.robot, self.live.iter().map(String::as_str))
                .map(str::to_string);
            if let Some(next) = next {
                self.move_to(next)?;
            }
        }
        Ok(())
    }

    /// Replaces the set of live servers by a liveliness query's answer (when one comes).
    fn probe_servers(&mut self) {
        let Ok(replies) = self
            .session
            .liveliness()
            .get(keys::all_servers_liveliness())
            .timeout(Duration::from_millis(500))
            .wait()
        else {
            return;
        };
        let live: BTreeSet<String> = std::iter::from_fn(|| replies.recv().ok())
            .filter_map(|r| {
                let sample = r.result().ok()?;
                keys::id_after(sample.key_expr().as_str(), "server").map(str::to_string)
            })
            .collect();
        if !live.is_empty() {
            self.live = live;
        }
    }

    /// Waits until a server's liveliness token is present and picks the server for this job.
    fn wait_for_server(&mut self) -> Result<(), AgentError> {
        let deadline = Instant::now() + self.timeout;
        while self.live.is_empty() && Instant::now() < deadline {
            self.check_stop()?;
            if let Some(sample) = self
                .servers_alive
                .recv_timeout(Duration::from_millis(200))
                .map_err(zerr)?
            {
                let Some(id) = keys::id_after(sample.key_expr().as_str(), "server") else {
                    continue;
                };
                if sample.kind() == zenoh::sample::SampleKind::Delete {
                    self.live.remove(id);
                } else {
                    self.live.insert(id.to_string());
                    // The other tokens of the history arrive right behind the first.
                    std::thread::sleep(Duration::from_millis(50));
                    self.poll_server()?;
                }
            }
        }
        let Some(server) = placement::server_for(&self.robot, self.live.iter().map(String::as_str))
            .map(str::to_string)
        else {
            return Err(AgentError::Timeout(
                self.timeout,
                "a planning server's liveliness token",
            ));
        };
        self.server = Some(server.clone());
        self.lost_at = None;
        self.update(|s| {
            s.server = Some(server);
            s.server_present = true;
        });
        Ok(())
    }

    /// Another live server after the current one in this robot's preference order.
    fn next_server(&self) -> Option<String> {
        let ranked = placement::ranked(&self.robot, self.live.iter().map(String::as_str));
        let at = ranked
            .iter()
            .position(|s| Some(*s) == self.server.as_deref())?;
        let next = ranked[(at + 1) % ranked.len()];
        (Some(next) != self.server.as_deref()).then(|| next.to_string())
    }

    /// Waits for the next message accepted by `want`; server errors and cancels end the wait.
    /// A restarted server is rejoined on the way (the wait starts over).
    fn wait_for<T>(
        &mut self,
        what: &'static str,
        mut want: impl FnMut(Message) -> Option<T>,
    ) -> Result<T, AgentError> {
        let mut deadline = Instant::now() + self.timeout;
        // A server that keeps answering resumes but never sends what is awaited is a fault too.
        let hard_deadline = Instant::now() + 4 * self.timeout;
        loop {
            self.check_stop()?;
            self.poll_server()?;
            let now = Instant::now();
            if now >= deadline.min(hard_deadline) {
                return Err(AgentError::Timeout(self.timeout, what));
            }
            if self.job.is_some() && now.duration_since(self.last_heard) > self.resync {
                self.resume()?;
            }
            let slice = deadline
                .saturating_duration_since(now)
                .min(Duration::from_millis(200));
            let Some(sample) = self.downlink.recv_timeout(slice).map_err(zerr)? else {
                continue;
            };
            if let Some(message) = self.handle(&sample, &mut deadline)? {
                if let Some(t) = want(message) {
                    return Ok(t);
                }
            }
        }
    }

    /// Handles what every wait handles (errors and cancels end it, busy replies, a resuming
    /// server's ack); returns any other message of the agent's server.
    fn handle(
        &mut self,
        sample: &zenoh::sample::Sample,
        deadline: &mut Instant,
    ) -> Result<Option<Message>, AgentError> {
        // Only the server that holds the job speaks for it (one that lost it after a handover
        // may still answer late).
        if keys::id_after(sample.key_expr().as_str(), "down") != self.server.as_deref() {
            return Ok(None);
        }
        self.last_heard = Instant::now();
        let message = match messages::decode(&sample.payload().to_bytes()) {
            Ok(m) => m,
            Err(e) => {
                tracing::warn!("undecodable message from the server: {e}");
                return Ok(None);
            }
        };
        let ours = |j: &str| self.job.as_deref() == Some(j);
        match message {
            Message::Error { kind, message, job } if job.as_deref().is_none_or(&ours) => {
                Err(AgentError::Server { kind, message })
            }
            Message::Cancel { reason, job } if ours(&job) => Err(AgentError::Cancelled(reason)),
            Message::Busy { retry_after_ms } => {
                let pause = Duration::from_millis(retry_after_ms.clamp(100, 10_000));
                tracing::info!("server busy; retrying in {pause:?}");
                std::thread::sleep(pause);
                *deadline += pause;
                if self.job.is_none() {
                    // Another live server may have room: try the next one.
                    if let Some(next) = self.next_server() {
                        self.server = Some(next.clone());
                        self.update(|s| s.server = Some(next));
                    }
                    self.send(&self.hello)?;
                }
                Ok(None)
            }
            Message::HelloAck { job, .. } if ours(&job) => {
                // The (restarted) server knows the job: replay what it may lack.
                *deadline = Instant::now() + self.timeout;
                for m in &self.journal {
                    self.send(m)?;
                }
                Ok(None)
            }
            other => Ok(Some(other)),
        }
    }

    /// Handles what arrived while the agent was not listening (during execution) and drops
    /// the rest: a capture status sent then is older than the uploads that followed it.
    fn drain_queued(&mut self) -> Result<(), AgentError> {
        let mut deadline = Instant::now() + self.timeout;
        while let Some(sample) = self.downlink.try_recv().map_err(zerr)? {
            self.handle(&sample, &mut deadline)?;
        }
        Ok(())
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
    let result = run_job_inner(session, config, robot, status.clone());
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

fn run_job_inner(
    session: &zenoh::Session,
    config: &AgentConfig,
    robot: &mut dyn Robot,
    status: Arc<Mutex<AgentStatus>>,
) -> Result<AgentReport, AgentError> {
    let started = Instant::now();
    let cfg_err = |e: protocol::keys::InvalidId| AgentError::Config(e.to_string());
    let downlinks_key = keys::robot_downlinks(&config.robot).map_err(cfg_err)?;
    let alive_key = keys::agent_liveliness(&config.robot).map_err(cfg_err)?;
    let _token = session
        .liveliness()
        .declare_token(alive_key)
        .wait()
        .map_err(zerr)?;
    let arm = robot.arm().clone();
    let home = robot
        .joints()
        .map_err(|e| AgentError::Robot(e.to_string()))?;
    let intrinsics = robot
        .capture()
        .map_err(|e| AgentError::Robot(e.to_string()))?
        .camera
        .intrinsics;
    let description = RobotDescription {
        arm: arm.chain.name.clone(),
        dof: arm.dof() as u32,
        world_from_base: WirePose::from(&arm.world_from_base),
        intrinsics,
    };
    let mut link = Link {
        session,
        robot: config.robot.clone(),
        description: description.clone(),
        downlink: session
            .declare_subscriber(downlinks_key)
            .wait()
            .map_err(zerr)?,
        servers_alive: session
            .liveliness()
            .declare_subscriber(keys::all_servers_liveliness())
            .history(true)
            .wait()
            .map_err(zerr)?,
        live: BTreeSet::new(),
        server: None,
        lost_at: None,
        failover: config.failover_after,
        timeout: config.reply_timeout,
        resync: config.resync_interval,
        hello: Message::Hello {
            robot: config.robot.clone(),
            protocol_version: messages::PROTOCOL_VERSION,
            description,
            resume_job: None,
        },
        job: None,
        journal: Vec::new(),
        plan: None,
        joins: 0,
        last_probe: Instant::now(),
        last_heard: Instant::now(),
        status,
        hook: config.on_progress.clone(),
        stop: config.stop.clone(),
        finishing: false,
    };
    link.update(|s| s.phase = "waiting for the server".into());
    link.wait_for_server()?;
    link.update(|s| s.phase = "hello".into());
    link.send(&link.hello)?;
    let (job, carving_poses) = link.wait_for("hello ack", |m| match m {
        Message::HelloAck {
            job, carving_poses, ..
        } => Some((job, carving_poses)),
        _ => None,
    })?;
    link.job = Some(job.clone());
    link.update(|s| {
        s.job = Some(job.clone());
        s.phase = "carving".into();
    });
    // The agent reads the downlink between steps; a cancel during a motion must reach the
    // driver at once (it cancels the goal in flight).
    let watched_job = job.clone();
    let stop = config.stop.clone();
    let _cancel_watch = session
        .declare_subscriber(keys::robot_downlinks(&config.robot).map_err(cfg_err)?)
        .callback(move |sample| {
            if let Ok(Message::Cancel { job, .. }) = messages::decode(&sample.payload().to_bytes())
            {
                if job == watched_job {
                    stop.cancel_motion();
                }
            }
        })
        .wait()
        .map_err(zerr)?;
    let fail = |link: &Link<'_>, e: AgentError| -> AgentError {
        let _ = link.send(&Message::Error {
            job: Some(job.clone()),
            kind: ErrorKind::Execution,
            message: e.to_string(),
        });
        e
    };

    // Carving: the object is not known yet; keep the arm out of the whole carving region by
    // treating the view targets' surroundings conservatively (table + region box below the
    // poses' common target).
    let carving_env = Environment {
        table: Some(config.cell.table),
        object: carving_keep_out(&carving_poses),
        fixtures: config.cell.fixtures.clone(),
    };
    let checker = CollisionChecker::new(arm.clone(), &carving_env)
        .map_err(|e| fail(&link, AgentError::Robot(e.to_string())))?;
    let planner = MotionPlanner::new(&checker, config.motion.clone(), None);
    let mut carving = Vec::new();
    let mut carving_captures = Vec::new();
    let mut motions = Vec::new();
    for pose in &carving_poses {
        let target = pose
            .isometry()
            .ok_or_else(|| fail(&link, AgentError::Config("bad carving pose".into())))?;
        let capture = move_and_capture(robot, config, &planner, &target, &mut motions)
            .map_err(|e| fail(&link, e))?
            .ok_or_else(|| {
                fail(
                    &link,
                    AgentError::Robot("a carving pose is unreachable".into()),
                )
            })?;
        carving.push(posed(&capture));
        carving_captures.push(capture);
    }
    link.send_journaled(Message::CarvingCapture {
        job: job.clone(),
        captures: carving,
    })?;
    link.update(|s| s.phase = "waiting for the view space".into());

    let (center, size, candidates, reference_count) = link.wait_for("view space", |m| match m {
        Message::ViewSpace {
            center,
            size,
            candidates,
            reference_count,
            ..
        } => Some((Point3::from(center), size, candidates, reference_count)),
        _ => None,
    })?;
    link.update(|s| s.phase = "reachability and references".into());
    let candidates: Vec<Isometry3<f64>> =
        candidates.iter().filter_map(WirePose::isometry).collect();
    let safety = size * config.safety_margin;
    let env = Environment {
        table: Some(config.cell.table),
        object: Some(SafetyVolume::Sphere {
            center,
            radius: safety,
        }),
        fixtures: config.cell.fixtures.clone(),
    };
    let checker = CollisionChecker::new(arm.clone(), &env)
        .map_err(|e| fail(&link, AgentError::Robot(e.to_string())))?;
    let planner = MotionPlanner::new(&checker, config.motion.clone(), Some((center, safety)));
    let current = robot
        .joints()
        .map_err(|e| AgentError::Robot(e.to_string()))?;
    let reach = reachability(&checker, &candidates, &current, config.motion.margin);
    let mask = reach.mask();
    let directions: Vec<Vector3<f64>> = candidates
        .iter()
        .map(|p| Point3::from(p.translation.vector) - center)
        .collect();
    let axes = reference_axes(&carving_captures, &center, size, config.cell.table.top_z);
    let mut refs = Vec::new();
    let mut ref_views = Vec::new();
    for index in reference_views(&directions, &mask, &axes, reference_count as usize) {
        if let Some(capture) =
            move_and_capture(robot, config, &planner, &candidates[index], &mut motions)
                .map_err(|e| fail(&link, e))?
        {
            refs.push(posed(&capture));
            ref_views.push(index as u32);
        }
    }
    link.send_journaled(Message::Reachability {
        job: job.clone(),
        reachable: mask,
        reference_views: ref_views,
        captures: refs,
    })?;
    link.update(|s| s.phase = "waiting for the plan".into());

    let (path, poses, movement_cost) = link.wait_for("plan", |m| match m {
        Message::Plan {
            path,
            poses,
            movement_cost,
            ..
        } => Some((path, poses, movement_cost)),
        _ => None,
    })?;
    link.plan = Some(HandedPlan {
        path: path.clone(),
        poses: poses.clone(),
        movement_cost,
    });
    let planning_s = started.elapsed().as_secs_f64();
    link.update(|s| {
        s.phase = "executing".into();
        s.total = path.len();
    });
    let t_exec = Instant::now();
    let mut captures = Vec::new();
    let mut uploads: std::collections::BTreeMap<u32, Message> = std::collections::BTreeMap::new();
    let mut unreachable = Vec::new();
    for (sequence, (view, pose)) in path.iter().zip(&poses).enumerate() {
        let Some(target) = pose.isometry() else {
            unreachable.push(*view);
            continue;
        };
        match move_and_capture(robot, config, &planner, &target, &mut motions)
            .map_err(|e| fail(&link, e))?
        {
            Some(capture) => {
                let upload = Message::CaptureUpload {
                    job: job.clone(),
                    sequence: sequence as u32,
                    view: *view,
                    capture: posed(&capture),
                };
                if !dropped(&job, sequence, config.upload_drop_rate) {
                    link.send(&upload)?;
                }
                uploads.insert(sequence as u32, upload);
                captures.push(capture);
            }
            None => unreachable.push(*view),
        }
        link.send(&Message::Progress {
            job: job.clone(),
            captured: captures.len() as u32,
            total: path.len() as u32,
            unreachable: unreachable.clone(),
        })?;
        let (n, u) = (captures.len(), unreachable.len());
        link.update(|s| {
            s.captured = n;
            s.unreachable = u;
        });
        // Execution is local; a server restart meanwhile is rejoined here.
        link.poll_server()?;
    }
    link.finishing = true;
    link.update(|s| s.phase = "confirming uploads".into());
    // Until the server has stored every capture: it lists what it holds, the rest goes again.
    let mut reuploads = 0;
    // Re-sent to the server the agent talks to since it last (re)joined: a reply to an earlier
    // `ExecutionDone` (still queued) must not make them go twice; a resume or handover clears
    // it, since that server may have lost them.
    let mut resent = std::collections::BTreeSet::new();
    let mut joined = link.joins;
    let done = Message::ExecutionDone {
        job: job.clone(),
        captured: captures.len() as u32,
        unreachable: unreachable.clone(),
    };
    link.poll_server()?;
    link.drain_queued()?;
    // Journaled once: a restarted server that missed it gets it again on resume.
    link.send_journaled(done.clone())?;
    for round in 0.. {
        if round > 0 {
            link.send(&done)?;
        }
        let (stage, received) = link.wait_for("acknowledgement of the captures", |m| match m {
            Message::JobStatus {
                job: j,
                stage,
                received,
            } if j == job => Some((stage, received)),
            _ => None,
        })?;
        match stage {
            JobStage::Done => break,
            // Each round answers one queued or fresh status; a server that still lacks
            // captures after this many got them re-sent is faulty.
            JobStage::Executing if round < 32 => {
                if link.joins != joined {
                    joined = link.joins;
                    resent.clear();
                }
                let received: std::collections::BTreeSet<u32> = received.into_iter().collect();
                for (sequence, upload) in &uploads {
                    if !received.contains(sequence) && resent.insert(*sequence) {
                        link.send(upload)?;
                        reuploads += 1;
                    }
                }
            }
            other => {
                return Err(AgentError::Server {
                    kind: ErrorKind::WrongState,
                    message: format!("the server holds the job as {other:?} after execution"),
                })
            }
        }
    }
    // Park at home (best effort) so the next job starts from a known configuration.
    if let Ok(current) = robot.joints() {
        if let Ok(motion) = planner.plan(&current, &home) {
            if robot.execute(&motion.trajectory).is_ok() {
                motions.push(MotionRecord::of(&motion));
            }
        }
    }
    if let (Some(out), Some(first)) = (&config.out, captures.first()) {
        let frames: Vec<protocol::dataset::DatasetFrame> = captures
            .iter()
            .map(|c| protocol::dataset::DatasetFrame {
                image: c.image.clone(),
                mask: c.mask.clone(),
                world_from_camera: c.camera.world_from_camera,
            })
            .collect();
        let info = protocol::dataset::DatasetInfo {
            units: "m".into(),
            camera_convention:
                "transform_matrix = camera-to-world, OpenGL camera axes; not re-centred".into(),
            object_center: Some(center.coords.into()),
            object_radius: Some(size),
            source: format!("osvp agent {} job {job}", config.robot),
        };
        protocol::dataset::write_dataset(out, &first.camera.intrinsics, &frames, info, &|_| Ok(()))
            .map_err(|e| AgentError::Robot(e.to_string()))?;
    }
    let (resumes, handovers) = link
        .status
        .lock()
        .map_or((0, 0), |s| (s.resumes, s.handovers));
    let server = link.server.clone().unwrap_or_default();
    Ok(AgentReport {
        robot: config.robot.clone(),
        job,
        planned: path.len(),
        captured: captures.len(),
        unreachable,
        movement_cost,
        planning_s,
        execution_s: t_exec.elapsed().as_secs_f64(),
        resumes,
        server,
        handovers,
        reuploads,
        motions,
        reference_axes: axes.map(|a| [a.x, a.y, a.z]),
        captures,
    })
}

/// Whether the fault injector drops this upload: a fixed hash of (job, sequence) against the
/// rate, so a run is reproducible.
fn dropped(job: &str, sequence: usize, rate: f64) -> bool {
    if rate <= 0.0 {
        return false;
    }
    let key: Vec<u8> = job.bytes().chain(sequence.to_le_bytes()).collect();
    let h = protocol::numeric::fnv1a_64(&key);
    (h % 10_000) as f64 / 10_000.0 < rate
}

/// A keep-out sphere around the carving poses' common target (the region centre), while the
/// object's place is unknown: radius 60 % of the distance to the nearest pose.
fn carving_keep_out(poses: &[WirePose]) -> Option<SafetyVolume> {
    let isos: Vec<Isometry3<f64>> = poses.iter().filter_map(WirePose::isometry).collect();
    let first = isos.first()?;
    // Target: along the first camera's optical axis, at the point closest to the others' axes
    // (for one pose: 0.45 m ahead).
    let axis = |p: &Isometry3<f64>| {
        (
            Point3::from(p.translation.vector),
            p.rotation * Vector3::z(),
        )
    };
    let (o, d) = axis(first);
    let mut t_best = 0.45;
    if let Some(second) = isos.get(1) {
        let (o2, d2) = axis(second);
        let w = o - o2;
        let (a, b, c, dd, e) = (d.dot(&d), d.dot(&d2), d2.dot(&d2), d.dot(&w), d2.dot(&w));
        let den = a * c - b * b;
        if den.abs() > 1e-9 {
            t_best = (b * e - c * dd) / den;
        }
    }
    let target = o + d * t_best;
    let nearest = isos
        .iter()
        .map(|p| (Point3::from(p.translation.vector) - target).norm())
        .fold(f64::MAX, f64::min);
    Some(SafetyVolume::Sphere {
        center: target,
        radius: 0.6 * nearest,
    })
}

/// Moves to the camera pose (IK nearest the current joints, collision-free motion) and
/// captures; `None` when no collision-free motion reaches it.
fn move_and_capture(
    robot: &mut dyn Robot,
    config: &AgentConfig,
    planner: &MotionPlanner<'_>,
    world_from_camera: &Isometry3<f64>,
    motions: &mut Vec<MotionRecord>,
) -> Result<Option<Capture>, AgentError> {
    if config.stop.stop_requested() {
        return Err(AgentError::Cancelled(
            "the agent is stopping (the step in progress was finished)".into(),
        ));
    }
    let current = robot
        .joints()
        .map_err(|e| AgentError::Robot(e.to_string()))?;
    let motion = match planner.plan_to_camera_pose(&current, world_from_camera) {
        Ok((_, motion)) => motion,
        Err(e) => {
            tracing::info!("view skipped: {e}");
            return Ok(None);
        }
    };
    robot
        .execute(&motion.trajectory)
        .map_err(|e| AgentError::Robot(e.to_string()))?;
    motions.push(MotionRecord::of(&motion));
    let mut capture = robot
        .capture()
        .map_err(|e| AgentError::Robot(e.to_string()))?;
    if capture.mask.is_none() {
        if let Some(backgrounds) = &config.backgrounds {
            match backgrounds.mask_for(&capture, &config.segmentation) {
                Some(mask) => {
                    capture.mask = Some(mask.map_err(|e| AgentError::Robot(e.to_string()))?)
                }
                None => tracing::debug!("no background image at this pose: capture without mask"),
            }
        }
    }
    Ok(Some(capture))
}
