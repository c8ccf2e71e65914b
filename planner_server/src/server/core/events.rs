//! What goes in and out of the core: [`Event`]s, [`Effect`]s and the [`Work`] the edge runs for
//! it, with its [`WorkDone`] results.

use std::sync::Arc;
use std::time::Duration;

use nalgebra::Point3;
use protocol::messages::Message;
use protocol::Mesh;

use super::job::Job;
use crate::localization::{CarvingRegion, Localization, Silhouette};
use crate::plan::{PlanConfig, PlanReport};
use crate::server::store::{LoadedJob, StoredCapture};
use crate::server::workers::{ProxyBuilt, ProxyFailure, ReplyLimits};
use crate::view_space::ViewSpace;

/// Something that happened, for the core to act on.
pub enum Event {
    /// A message on a robot's uplink key.
    Uplink {
        /// The key it arrived on (`osvp/robot/{robot}/up/{server}`).
        key: String,
        /// Its bytes.
        payload: Vec<u8>,
    },
    /// A robot's liveliness token appeared or disappeared.
    AgentToken {
        /// Robot id.
        robot: String,
        /// Whether it is present now.
        present: bool,
    },
    /// A generative worker's liveliness token appeared or disappeared.
    WorkerToken {
        /// Worker id.
        worker: String,
        /// Whether it is present now.
        present: bool,
    },
    /// Another server's liveliness token appeared or disappeared.
    PeerToken {
        /// Server id.
        server: String,
        /// Whether it is present now.
        present: bool,
    },
    /// The answer to [`Effect::CheckRobot`].
    RobotChecked {
        /// Robot id.
        robot: String,
        /// Whether a token answered.
        alive: bool,
    },
    /// A peer's status answered [`Effect::QueryPeerStatus`].
    PeerSettings {
        /// Server id.
        server: String,
        /// Its `plan_settings` hash.
        plan_settings: String,
    },
    /// The answer to [`Effect::ReconcileWithPeer`]: a job this server holds active, held by
    /// the peer too, whose robot works with another server or on another job (the robot moved
    /// it while the servers could not see each other).
    HeldElsewhere {
        /// Job id.
        job: String,
        /// What its robot says (`osvp/robot/{robot}/status`).
        robot: protocol::monitoring::AgentStatus,
    },
    /// The answer to [`Effect::FindJobsElsewhere`]: the jobs another server holds, with it.
    JobsElsewhere {
        /// Why they were looked for.
        purpose: Elsewhere,
        /// The jobs asked about.
        asked: Vec<String>,
        /// `(job, server)` for each found on another server, not handed over there.
        found: Vec<(String, String)>,
    },
    /// Work started by an [`Effect::Work`] or [`Effect::RequestProxy`] ended or reported.
    Done(WorkDone),
    /// Time passed (timers are checked).
    Tick,
}

/// Why the core asks peers about jobs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Elsewhere {
    /// Recovered jobs whose robot did not come back within the grace: moved ones are marked
    /// handed over, the rest cancelled.
    ResumeGrace,
    /// A peer joined: recovered or recovery-cancelled jobs it holds are marked handed over.
    PeerJoined,
}

/// What the core asks the edge to do.
pub enum Effect {
    /// Send a message on a robot's downlink (in order per robot; must arrive).
    Send {
        /// Robot id.
        robot: String,
        /// The message.
        message: Box<Message>,
    },
    /// Ask whether a robot holds a liveliness token now; answer with [`Event::RobotChecked`].
    CheckRobot {
        /// Robot id.
        robot: String,
    },
    /// Ask the other servers whether they hold these jobs; answer with
    /// [`Event::JobsElsewhere`].
    FindJobsElsewhere {
        /// Why.
        purpose: Elsewhere,
        /// Job ids.
        jobs: Vec<String>,
    },
    /// Ask a peer that joined which of these active jobs (`(job, robot)`) it holds too, and
    /// each such job's robot what it works on and with which server; answer with
    /// [`Event::HeldElsewhere`] for each job whose robot is elsewhere.
    ReconcileWithPeer {
        /// Server id of the peer.
        server: String,
        /// This server's active jobs and their robots.
        jobs: Vec<(String, String)>,
    },
    /// Ask a peer server for its status; answer with [`Event::PeerSettings`].
    QueryPeerStatus {
        /// Server id.
        server: String,
    },
    /// Ask a worker for its slots; answer with [`WorkDone::WorkerInfo`].
    QueryWorkerInfo {
        /// Worker id.
        worker: String,
    },
    /// Tell a worker to stop a request (its command is killed).
    CancelOnWorker {
        /// Worker id.
        worker: String,
        /// Job id.
        job: String,
        /// Why.
        reason: String,
    },
    /// Send a proxy request to a worker and wait for its reply (progress as
    /// [`WorkDone::ProxyProgress`], the end as [`WorkDone::Proxied`]).
    RequestProxy(Box<RemoteProxy>),
    /// Run some computation or file work off the event loop; answer with its [`WorkDone`].
    Work(Box<Work>),
}

/// A plan's path, movement cost and report, or why it failed.
pub type PlanOutcome = Result<(Vec<u32>, f64, Box<PlanReport>), String>;

/// A proxy request to a worker.
pub struct RemoteProxy {
    /// Worker id.
    pub worker: String,
    /// Job id.
    pub job: String,
    /// The encoded `ProxyRequest`.
    pub request: Vec<u8>,
    /// Set by the core to stop waiting (cancelled, worker lost).
    pub stop: Arc<std::sync::atomic::AtomicU8>,
    /// The localized centre (for the reply's checks).
    pub center: Point3<f64>,
    /// The localized size.
    pub size: f64,
    /// What the server accepts.
    pub limits: ReplyLimits,
    /// Longest time for the whole request.
    pub timeout: Duration,
    /// Longest time without a progress report.
    pub stall_timeout: Duration,
}

/// Work off the event loop (see [`super::work`] for how each runs).
pub enum Work {
    /// Localize from carving silhouettes and build the view space.
    Localize {
        /// Job id.
        job: String,
        /// The silhouettes.
        carving: Vec<Silhouette>,
        /// The carving region.
        region: CarvingRegion,
        /// Planning settings (view space).
        plan: Box<PlanConfig>,
    },
    /// Build the `hull` proxy locally.
    Hull {
        /// Job id.
        job: String,
        /// The carving silhouettes.
        carving: Vec<Silhouette>,
        /// The reference captures.
        references: Vec<protocol::messages::PosedCapture>,
        /// The localization.
        localization: Arc<Localization>,
    },
    /// Covering and path on the planning pool.
    Plan {
        /// Job id.
        job: String,
        /// The proxy mesh.
        proxy: Arc<Mesh>,
        /// The localization (centre and size).
        localization: Arc<Localization>,
        /// Planning settings for this job (allowed, fixed and start views set).
        config: Box<PlanConfig>,
        /// Set when the job ends before its plan starts: the plan is then skipped.
        abandoned: Arc<std::sync::atomic::AtomicBool>,
    },
    /// Rebuild a handed-over job from the robot's journal.
    Adopt {
        /// The job as stored.
        loaded: Box<LoadedJob>,
        /// The carving region.
        region: CarvingRegion,
        /// Planning settings.
        plan: Box<PlanConfig>,
    },
    /// Decode and check an uploaded capture before it is stored.
    CheckUpload {
        /// Job id.
        job: String,
        /// Its sequence in the path.
        sequence: u32,
        /// The capture.
        capture: Box<StoredCapture>,
        /// The image size the robot declared.
        expected: (u32, u32),
    },
    /// Write a finished job's dataset, durably (files and folder synced).
    Archive(Box<ArchiveJob>),
}

/// A dataset to write.
pub struct ArchiveJob {
    /// Job id.
    pub job: String,
    /// The folder.
    pub dir: std::path::PathBuf,
    /// The dataset's frames: the reference captures, then the plan's captures by sequence.
    pub captures: Vec<StoredCapture>,
    /// What the dataset says about itself.
    pub info: protocol::dataset::DatasetInfo,
}

/// The result of work.
pub enum WorkDone {
    /// Localization ended.
    Localized {
        /// Job id.
        job: String,
        /// The localization and view space, or why it failed.
        result: Result<Box<(Localization, ViewSpace)>, String>,
        /// Time taken.
        ms: f64,
    },
    /// A proxy build ended (`worker` none: built locally).
    Proxied {
        /// Job id.
        job: String,
        /// The worker that built it.
        worker: Option<String>,
        /// The mesh or the failure.
        result: Result<ProxyBuilt, ProxyFailure>,
        /// Time taken.
        ms: f64,
    },
    /// A worker reported progress on a job's proxy.
    ProxyProgress {
        /// Job id.
        job: String,
        /// In `[0, 1]`.
        progress: f32,
        /// The worker's note.
        note: String,
    },
    /// A worker declared its slots.
    WorkerInfo {
        /// Worker id.
        worker: String,
        /// Requests it runs at once.
        slots: usize,
        /// Its backend.
        backend: String,
    },
    /// Covering and path ended.
    Planned {
        /// Job id.
        job: String,
        /// Path, movement cost and report, or why it failed (none: skipped, job abandoned).
        result: Option<PlanOutcome>,
        /// Time taken.
        ms: f64,
    },
    /// A handed-over job rebuilt from the robot's journal (or the problem with it).
    Adopted {
        /// The job.
        job: Box<Job>,
        /// What is wrong with it.
        problem: Option<String>,
        /// Its view space (and so its reachability and plan) is not this server's: the
        /// servers' planning settings differ. The job starts over from the view space here,
        /// keeping only its carving (why, and the inputs to keep).
        replan: Option<Replan>,
    },
    /// An uploaded capture was checked.
    UploadChecked {
        /// Job id.
        job: String,
        /// Sequence.
        sequence: u32,
        /// The capture, if it decodes and has the declared size.
        result: Result<Box<StoredCapture>, String>,
    },
    /// The archive was written (and synced), or why not.
    Archived {
        /// Job id.
        job: String,
        /// The dataset folder, or the failure.
        result: Result<std::path::PathBuf, String>,
    },
}

/// A handed-over job whose view space differs from this server's (see [`WorkDone::Adopted`]).
#[derive(Debug)]
pub struct Replan {
    /// What differs.
    pub why: String,
    /// The inputs that stay valid (the carving), as the store keeps them.
    pub inputs: Vec<(String, Vec<u8>)>,
}
