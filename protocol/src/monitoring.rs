//! What monitoring shows: the JSON bodies of the server's status and job queries
//! (`osvp/server/{id}/status`, `osvp/server/{id}/job/{job}`), shared by the server that
//! writes them and every client that reads them (`planner_server status`, the simulated fleet,
//! dashboards). Fields are only ever added, each with a default, so an older client reads a
//! newer server's answers.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::messages::JobStage;

/// Per-stage time of a job (ms).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct StageTimes {
    /// Localization.
    pub localize_ms: f64,
    /// Proxy model.
    pub proxy_ms: f64,
    /// Covering + path.
    pub plan_ms: f64,
    /// Execution (plan sent → done).
    pub execute_ms: f64,
    /// Hello → done.
    pub total_ms: f64,
}

/// A job as monitoring sees it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct JobRecord {
    /// Job id.
    pub job: String,
    /// Robot id.
    pub robot: String,
    /// Stage.
    pub stage: JobStage,
    /// Views in the plan.
    pub planned_views: usize,
    /// Captures stored.
    pub captured: usize,
    /// Reference captures: views of the plan that the path does not visit again (the dataset
    /// holds them before the captures).
    #[serde(default)]
    pub references: usize,
    /// Views reported unreachable.
    pub unreachable: Vec<u32>,
    /// Re-plans after views failed during execution.
    #[serde(default)]
    pub replans: u32,
    /// Movement cost of the plan (after a re-plan: of its latest remainder, from where the
    /// arm stood).
    pub movement_cost: f64,
    /// Stage times.
    pub times: StageTimes,
    /// Last error.
    pub error: Option<String>,
    /// Where the dataset was archived.
    pub dataset: Option<PathBuf>,
    /// What built the proxy (`worker:{id}` or `hull`, with the reason for a fallback).
    pub proxy_backend: Option<String>,
    /// Mean silhouette IoU of the worker's proxy against the reference masks.
    #[serde(default)]
    pub proxy_iou: Option<f64>,
    /// Every failed proxy attempt: `worker: reason: details`.
    #[serde(default)]
    pub proxy_attempts: Vec<String>,
    /// Where the job came from or went to, if its robot moved it between servers.
    #[serde(default)]
    pub handover: Option<String>,
    /// The plan's β, gaps, constrained-point counts and stage times.
    #[serde(default)]
    pub plan: Option<PlanReport>,
}

/// A robot as monitoring sees it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RobotEntry {
    /// Robot id.
    pub robot: String,
    /// Its current (or last) job.
    pub job: String,
    /// That job's stage.
    pub stage: JobStage,
    /// Whether its liveliness token is present.
    pub alive: bool,
}

/// Queue depth and activity of one stage.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct StageLoad {
    /// Jobs waiting for this stage.
    pub queued: usize,
    /// Jobs in this stage now.
    pub running: usize,
    /// Concurrency limit (0: none).
    pub slots: usize,
}

/// Server status (JSON on `osvp/server/{id}/status`).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct ServerStatus {
    /// This server's id.
    pub server: String,
    /// Crate version.
    pub version: String,
    /// Protocol version.
    pub protocol_version: u16,
    /// Seconds since start.
    pub uptime_s: f64,
    /// Robots with their current job and stage.
    pub robots: Vec<RobotEntry>,
    /// Load per stage (`localize`, `reference`, `proxy`, `planning`, `executing`).
    pub stages: BTreeMap<String, StageLoad>,
    /// Live generative workers: slots, load, the requests running on each with their progress.
    pub workers: Vec<WorkerEntry>,
    /// Jobs waiting for the proxy stage, in the order they will be served.
    pub proxy_queue: Vec<QueuedProxy>,
    /// Proxy requests retried elsewhere or fallen back, by reason.
    pub proxy_retries: ProxyRetries,
    /// Unfinished jobs.
    pub active_jobs: usize,
    /// The limit on unfinished jobs.
    pub max_active_jobs: usize,
    /// Completed jobs.
    pub completed: usize,
    /// Failed jobs.
    pub failed: usize,
    /// Cancelled jobs.
    pub cancelled: usize,
    /// Jobs recovered from the store at start.
    pub recovered: usize,
    /// Jobs handed over to this server by robots whose server left.
    pub adopted: usize,
    /// Of those, jobs whose view space was another server's (the servers' planning settings
    /// differ): they started over from this server's view space.
    #[serde(default)]
    pub replanned: usize,
    /// Jobs this server held that their robots moved to another server.
    pub handed_over: usize,
    /// Hellos answered "busy".
    pub busy_replies: usize,
    /// Hellos answered "busy" because the robot started a job too recently.
    pub rate_limited: usize,
    /// Jobs held in memory (unfinished ones, and finished ones until their retention ends).
    pub jobs_in_memory: usize,
    /// What the server's store holds.
    pub store: StoreStats,
    /// Jobs whose plan is not proven optimal (a covering or path gap, or β not certified).
    pub unproven_plans: usize,
    /// Other live planning servers of the network.
    pub peers: Vec<String>,
    /// Hash of the settings that decide a job's view space and plan (`[plan]`, the carving
    /// region, the reference views): servers of one site must agree, or a job handed over
    /// between them cannot keep its plan.
    pub plan_settings: String,
    /// Peers whose `plan_settings` differ from this server's.
    pub mismatched_peers: Vec<String>,
    /// Captures held in memory (only unfinished jobs hold theirs; finished ones live in the
    /// store and the archive).
    pub held_captures: usize,
    /// Jobs holding a localization and candidate views in memory (unfinished ones only).
    pub held_localizations: usize,
    /// Latency per stage (and `job`: hello → done) over the jobs of this process.
    pub latency: BTreeMap<String, Percentiles>,
    /// Recent errors (newest last, at most 20).
    pub recent_errors: Vec<String>,
}

/// A request running on a worker, as monitoring sees it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct WorkerJob {
    /// Job id.
    pub job: String,
    /// Robot id.
    pub robot: String,
    /// Last reported progress in `[0, 1]`.
    pub progress: f32,
    /// Last reported note (`queued`, `running`, `registering`).
    pub note: String,
    /// Seconds since the request was sent.
    pub running_s: f64,
    /// Seconds since the worker last reported.
    pub since_report_s: f64,
}

/// A live worker as monitoring sees it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct WorkerEntry {
    /// Worker id.
    pub worker: String,
    /// Requests it runs at once (as it declared; 1 until its info arrives).
    pub slots: usize,
    /// Its backend, once known.
    pub backend: Option<String>,
    /// Requests in flight.
    pub in_flight: usize,
    /// Requests answered with a mesh.
    pub succeeded: usize,
    /// Requests that failed, timed out, stalled or were lost.
    pub failed: usize,
    /// Of those: lost with the worker's token.
    pub lost: usize,
    /// Of those: no progress for the stall timeout.
    pub stalled: usize,
    /// The requests running on it.
    pub jobs: Vec<WorkerJob>,
}

/// Counts of proxy requests retried elsewhere (or fallen back), by reason.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct ProxyRetries {
    /// The worker's liveliness token disappeared.
    pub lost: usize,
    /// No progress for the stall timeout.
    pub stalled: usize,
    /// The overall worker timeout.
    pub timed_out: usize,
    /// The worker answered an error.
    pub failed: usize,
    /// The reply failed the server's checks.
    pub invalid: usize,
}

/// Percentiles of one stage's latency.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    /// Samples.
    pub count: usize,
    /// Median (ms).
    pub p50_ms: f64,
    /// 99th percentile (ms).
    pub p99_ms: f64,
    /// Maximum (ms).
    pub max_ms: f64,
}

/// A job waiting for the proxy stage, as monitoring sees it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct QueuedProxy {
    /// Position in the queue (0: next).
    pub position: usize,
    /// Job id.
    pub job: String,
    /// Robot id.
    pub robot: String,
    /// Workers that already failed it.
    pub tried: Vec<String>,
}

/// Per-stage wall times, milliseconds.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Timings {
    /// View space (cached per view count within a process).
    pub view_space: f64,
    /// Surface sampling and voxelisation.
    pub surface: f64,
    /// Visibility.
    pub visibility: f64,
    /// Normals and PFHRGB complexity.
    pub complexity: f64,
    /// Covering ILP and β search.
    pub covering: f64,
    /// Global path.
    pub path: f64,
    /// Whole plan.
    pub total: f64,
}

/// What a plan reports about its own quality and cost (the fleet's job records carry it).
/// Every field has a default, so a client reads the report of a server older than a field.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PlanReport {
    /// β used.
    pub beta: f64,
    /// Whether β is certified as the largest feasible grid value.
    pub beta_certified: bool,
    /// Relative gap of the covering selection (0 = proven minimal).
    pub covering_gap: f64,
    /// Relative gap of the path (0 = proven shortest).
    pub path_gap: f64,
    /// Surface points.
    pub surface_points: usize,
    /// Points with a ⌈αC(p)⌉ row.
    pub constrained_points: usize,
    /// Points with a coverage-only row.
    pub coverage_points: usize,
    /// Views selected only for coverage-only rows.
    pub coverage_views: usize,
    /// Mesh samples outside the surface grid.
    pub surface_clipped_samples: usize,
    /// Stage times.
    pub timings_ms: Timings,
}

impl JobRecord {
    /// A new job of `robot`, waiting for its carving captures.
    pub fn new(job: &str, robot: &str) -> Self {
        Self {
            job: job.into(),
            robot: robot.into(),
            stage: JobStage::Localize,
            planned_views: 0,
            captured: 0,
            references: 0,
            unreachable: Vec::new(),
            replans: 0,
            movement_cost: 0.0,
            times: StageTimes::default(),
            error: None,
            dataset: None,
            proxy_backend: None,
            proxy_iou: None,
            proxy_attempts: Vec::new(),
            handover: None,
            plan: None,
        }
    }
}

/// What a server's store holds (entries per table, file size).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct StoreStats {
    /// Job records.
    pub records: u64,
    /// Stored inputs (carving, reachability, plan messages).
    pub inputs: u64,
    /// Stored captures.
    pub captures: u64,
    /// Size of the store's file (bytes).
    pub file_bytes: u64,
}

/// The agent's state (JSON on `osvp/robot/{robot}/status`).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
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
    /// Times the job started over from another view space (it moved to a server whose
    /// planning settings differ).
    #[serde(default)]
    pub replans: u32,
    /// The error that ended the job, if any.
    pub error: Option<String>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn job_records_of_older_servers_read_with_defaults() {
        let mut record = JobRecord::new("j1.s1", "r1");
        record.plan = Some(PlanReport {
            beta: 1.7,
            beta_certified: true,
            covering_gap: 0.0,
            path_gap: 0.01,
            surface_points: 5733,
            constrained_points: 2758,
            coverage_points: 1113,
            coverage_views: 2,
            surface_clipped_samples: 0,
            timings_ms: Timings {
                covering: 120.0,
                path: 9.0,
                total: 400.0,
                ..Timings::default()
            },
        });
        let json = serde_json::to_value(&record).expect("serialises");
        let back: JobRecord = serde_json::from_value(json.clone()).expect("reads");
        assert_eq!(back.plan, record.plan);
        // A record from before the plan report: no `plan` at all.
        let mut old = json.clone();
        old.as_object_mut().expect("object").remove("plan");
        let back: JobRecord = serde_json::from_value(old).expect("reads without plan");
        assert_eq!(back.plan, None);
        // A report from before some of its fields: those read as their defaults.
        let mut partial = json;
        let plan = partial["plan"].as_object_mut().expect("plan object");
        plan.remove("coverage_points");
        plan.remove("surface_clipped_samples");
        plan["timings_ms"]
            .as_object_mut()
            .expect("timings object")
            .remove("view_space");
        let back: JobRecord = serde_json::from_value(partial).expect("reads a partial report");
        let plan = back.plan.expect("plan");
        assert_eq!((plan.coverage_points, plan.surface_clipped_samples), (0, 0));
        assert_eq!(plan.path_gap, 0.01);
        assert_eq!(plan.timings_ms.covering, 120.0);
    }
}
