//! The server's job state machine without a transport (sans-IO): [`Core::handle`] takes an
//! [`Event`] (an uplink message, a liveliness change, the result of work, a timer tick) and the
//! time, and returns [`Effect`]s (messages to send, queries to make, work to start). The store
//! is the only I/O it does itself: a message is acted on only after it is committed, so the core
//! decides with the commit's result in hand. Everything else — Zenoh, thread pools, the archive's
//! files — is the edge's ([`super::edge`]); the core is unit-tested by feeding it events.
//!
//! Submodules by concern: [`job`] (one job and how it is rebuilt), [`uplink`] (robots' messages),
//! [`outcome`] (finished work), [`replan`] (re-plans after failed views), [`recovery`] (restart,
//! handover, peers), [`proxy_queue`] (the
//! proxy stage), [`status`] (the monitoring snapshot).

mod events;
pub mod job;
mod outcome;
pub mod proxy_queue;
mod recovery;
mod replan;
mod status;
#[cfg(test)]
mod tests;
mod uplink;

use std::collections::{BTreeSet, HashMap, HashSet, VecDeque};
use std::time::{Duration, Instant};

use nalgebra::Isometry3;
use protocol::messages::{ErrorKind, JobStage, Message};
use protocol::monitoring::ProxyRetries;

use super::stats::Latencies;
use super::store::Store;
use super::workers::Workers;
use super::ServerConfig;
use crate::localization::CarvingRegion;
pub use events::{
    ArchiveJob, Effect, Elsewhere, Event, PlanOutcome, RemoteProxy, Replan, Work, WorkDone,
};
pub use job::{terminal, Job};

/// The job state machine of one server.
pub struct Core {
    pub(crate) server_id: String,
    pub(crate) config: ServerConfig,
    pub(crate) store: Store,
    pub(crate) jobs: HashMap<String, Job>,
    pub(crate) robot_job: HashMap<String, String>,
    pub(crate) alive_robots: HashSet<String>,
    /// The camera each robot declared in its hello: captures must have its size, and the
    /// robot's plan is made with its intrinsics.
    pub(crate) robot_camera: HashMap<String, protocol::Intrinsics>,
    /// When each robot last started a job (new jobs are rate-limited per robot).
    pub(crate) last_new_job: HashMap<String, Instant>,
    pub(crate) started: Instant,
    pub(crate) proxy_in_flight: usize,
    /// Of those, built locally (at most `gpu_slots`).
    pub(crate) hull_in_flight: usize,
    /// Jobs waiting for a proxy slot, first come first served.
    pub(crate) proxy_queue: VecDeque<String>,
    pub(crate) proxy_retries: ProxyRetries,
    pub(crate) localizing: usize,
    pub(crate) planning: usize,
    pub(crate) planning_slots: usize,
    pub(crate) workers: Workers,
    pub(crate) latencies: Latencies,
    pub(crate) errors: Vec<String>,
    pub(crate) recovered: usize,
    pub(crate) busy_replies: usize,
    pub(crate) rate_limited: usize,
    pub(crate) grace_checked: bool,
    /// When to ask the peers again about recovered jobs a peer-joined ask did not settle, and
    /// how many more asks are left (a peer's routes can trail its liveliness token, so the
    /// first ask may miss what it holds).
    pub(crate) peer_recheck: Option<(Instant, u32)>,
    /// Robots whose token disappeared, to confirm (by a liveliness query) at the instant given.
    pub(crate) pending_losses: HashMap<String, Instant>,
    /// Handed-over jobs being rebuilt.
    pub(crate) adopting: HashSet<String>,
    pub(crate) adopted: usize,
    /// Adopted jobs started over from this server's view space (planning settings differ).
    pub(crate) replanned: usize,
    pub(crate) handed_over: usize,
    /// Other live servers of the network.
    pub(crate) peers: BTreeSet<String>,
    /// This server's planning-settings hash, and the peers whose hash differs.
    pub(crate) plan_settings: String,
    pub(crate) mismatched_peers: BTreeSet<String>,
    /// Finished jobs that left memory.
    pub(crate) finished: FinishedCounts,
    /// Jobs deleted from the store since it was last compacted.
    deleted_since_compaction: usize,
    next_sweep: Instant,
    next_record_sweep: Instant,
    out: Vec<Effect>,
}

/// Counts of the finished jobs that left memory (monitoring adds the ones still held).
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct FinishedCounts {
    pub(crate) completed: usize,
    pub(crate) failed: usize,
    pub(crate) cancelled: usize,
    pub(crate) unproven: usize,
}

impl Core {
    /// A core over an open store, with the jobs found in it recovered (localization runs
    /// again for unfinished ones, in parallel).
    pub fn new(
        server_id: String,
        config: ServerConfig,
        store: Store,
        planning_slots: usize,
        now: Instant,
    ) -> Result<Self, super::store::StoreError> {
        let loaded = store.load()?;
        let plan_settings = plan_settings_hash(&config);
        let mut core = Self {
            plan_settings,
            mismatched_peers: BTreeSet::new(),
            server_id,
            config,
            store,
            jobs: HashMap::new(),
            robot_job: HashMap::new(),
            alive_robots: HashSet::new(),
            robot_camera: HashMap::new(),
            last_new_job: HashMap::new(),
            started: now,
            proxy_in_flight: 0,
            hull_in_flight: 0,
            proxy_queue: VecDeque::new(),
            proxy_retries: ProxyRetries::default(),
            localizing: 0,
            planning: 0,
            planning_slots,
            workers: Workers::default(),
            latencies: Latencies::default(),
            errors: Vec::new(),
            recovered: 0,
            busy_replies: 0,
            rate_limited: 0,
            grace_checked: false,
            peer_recheck: None,
            pending_losses: HashMap::new(),
            adopting: HashSet::new(),
            adopted: 0,
            replanned: 0,
            handed_over: 0,
            peers: BTreeSet::new(),
            finished: FinishedCounts::default(),
            deleted_since_compaction: 0,
            next_sweep: now,
            next_record_sweep: now,
            out: Vec::new(),
        };
        core.recover(loaded, now);
        Ok(core)
    }

    /// This server's id.
    pub fn server_id(&self) -> &str {
        &self.server_id
    }

    /// Effects that are due without an event (the proxy queue after recovery).
    pub fn start(&mut self, now: Instant) -> Vec<Effect> {
        self.dispatch_proxies(now);
        std::mem::take(&mut self.out)
    }

    /// Acts on one event.
    pub fn handle(&mut self, event: Event, now: Instant) -> Vec<Effect> {
        match event {
            Event::Uplink { key, payload } => self.on_uplink(&key, &payload, now),
            Event::AgentToken { robot, present } => {
                if present {
                    self.alive_robots.insert(robot);
                } else {
                    self.alive_robots.remove(&robot);
                    // Confirmed shortly: the robot's next session may already hold a new
                    // token (a Delete of the old one can arrive after the new job's hello).
                    let delay = Duration::from_millis(self.config.robot_loss_ms);
                    self.pending_losses.insert(robot, now + delay);
                }
            }
            Event::WorkerToken { worker, present } => {
                if present {
                    self.on_worker_joined(&worker, now);
                } else {
                    self.on_worker_left(&worker);
                }
            }
            Event::PeerToken { server, present } => {
                if server != self.server_id {
                    if present {
                        tracing::info!("peer server {server} joined");
                        self.effect(Effect::QueryPeerStatus {
                            server: server.clone(),
                        });
                        self.peers.insert(server.clone());
                        self.on_peer_joined(server, now);
                    } else {
                        tracing::info!("peer server {server} left");
                        self.peers.remove(&server);
                        self.mismatched_peers.remove(&server);
                    }
                }
            }
            Event::PeerSettings {
                server,
                plan_settings,
            } => {
                if plan_settings != self.plan_settings {
                    self.log_error(format!(
                        "peer server {server} plans with other settings ({plan_settings}, this \
                         one {}): a job handed over between us starts over from the view space",
                        self.plan_settings
                    ));
                    self.mismatched_peers.insert(server);
                } else {
                    self.mismatched_peers.remove(&server);
                }
            }
            Event::RobotChecked { robot, alive } => {
                if alive {
                    self.alive_robots.insert(robot);
                } else if !self.alive_robots.contains(&robot) {
                    self.on_robot_lost(&robot, now);
                }
            }
            Event::HeldElsewhere { job, robot } => self.on_held_elsewhere(&job, &robot),
            Event::JobsElsewhere {
                purpose,
                asked,
                found,
            } => self.on_jobs_elsewhere(purpose, asked, found, now),
            Event::Done(done) => self.on_done(done, now),
            Event::Tick => {}
        }
        self.on_timers(now);
        std::mem::take(&mut self.out)
    }

    /// The jobs as monitoring sees them.
    pub fn records(&self) -> Vec<protocol::monitoring::JobRecord> {
        self.jobs.values().map(|j| j.record().clone()).collect()
    }

    /// A job, for tests and the edge's snapshot.
    pub fn job(&self, job: &str) -> Option<&Job> {
        self.jobs.get(job)
    }

    fn on_timers(&mut self, now: Instant) {
        let due: Vec<String> = self
            .pending_losses
            .iter()
            .filter(|(_, at)| **at <= now)
            .map(|(r, _)| r.clone())
            .collect();
        for robot in due {
            self.pending_losses.remove(&robot);
            self.out.push(Effect::CheckRobot { robot });
        }
        self.check_resume_grace(now);
        self.check_peer_recheck(now);
        self.cancel_stalled(now);
        self.sweep_finished(now);
    }

    /// Retention: finished jobs leave memory (and their inputs and captures the store) after
    /// `finished_grace_ms`; their records leave the store after `records_ms`; the store is
    /// compacted after enough deletions.
    fn sweep_finished(&mut self, now: Instant) {
        if now < self.next_sweep {
            return;
        }
        self.next_sweep = now + Duration::from_secs(1);
        let grace = Duration::from_millis(self.config.retention.finished_grace_ms);
        let mut leaving = Vec::new();
        for j in self.jobs.values_mut() {
            if !terminal(j.record().stage) || j.archiving {
                continue;
            }
            match j.finished_at {
                None => j.finished_at = Some(now),
                Some(t) if now.saturating_duration_since(t) >= grace => {
                    leaving.push(j.record().job.clone());
                }
                Some(_) => {}
            }
        }
        for id in leaving {
            let Some(j) = self.jobs.remove(&id) else {
                continue;
            };
            let record = j.record();
            match record.stage {
                JobStage::Done => self.finished.completed += 1,
                JobStage::Failed => self.finished.failed += 1,
                JobStage::Cancelled => self.finished.cancelled += 1,
                _ => {}
            }
            if record
                .plan
                .as_ref()
                .is_some_and(|p| p.covering_gap > 0.0 || p.path_gap > 0.0 || !p.beta_certified)
            {
                self.finished.unproven += 1;
            }
            if self.robot_job.get(&record.robot) == Some(&id) {
                self.robot_job.remove(&record.robot);
            }
            self.forget_inputs(&id);
            self.deleted_since_compaction += 1;
        }
        if now >= self.next_record_sweep {
            // Records are old after days: a sweep a minute is often enough (sooner when they
            // are kept for less).
            let period = self.config.retention.records_ms.clamp(1_000, 60_000);
            self.next_record_sweep = now + Duration::from_millis(period);
            let before = unix_ms().saturating_sub(self.config.retention.records_ms);
            match self.store.finished_before(before) {
                Ok(old) => {
                    let old: Vec<String> = old
                        .into_iter()
                        .filter(|id| !self.jobs.contains_key(id))
                        .collect();
                    for id in old {
                        if let Err(e) = self.store.delete_job(&id) {
                            self.log_error(format!("{id}: deleting its record: {e}"));
                        }
                        self.deleted_since_compaction += 1;
                    }
                }
                Err(e) => self.log_error(format!("retention: {e}")),
            }
        }
        if self.deleted_since_compaction >= self.config.retention.compact_after_jobs.max(1) {
            self.deleted_since_compaction = 0;
            if let Err(e) = self.store.compact() {
                self.log_error(format!("compacting the store: {e}"));
            }
        }
    }

    /// Cancels unfinished jobs with no progress for `job_stall_ms`.
    fn cancel_stalled(&mut self, now: Instant) {
        let Some(limit) =
            (self.config.job_stall_ms > 0).then(|| Duration::from_millis(self.config.job_stall_ms))
        else {
            return;
        };
        let stalled: Vec<String> = self
            .jobs
            .values()
            .filter(|j| !terminal(j.record().stage) && !j.archiving)
            .filter(|j| now.saturating_duration_since(j.last_progress) >= limit)
            .map(|j| j.record().job.clone())
            .collect();
        for job in stalled {
            let robot = self.jobs.get(&job).map(|j| j.record().robot.clone());
            let reason = format!("no progress for {} s", limit.as_secs());
            self.cancel(&job, reason.clone());
            if let Some(robot) = robot {
                self.send(&robot, Message::Cancel { job, reason });
            }
        }
    }

    pub(crate) fn send(&mut self, robot: &str, message: Message) {
        self.out.push(Effect::Send {
            robot: robot.to_string(),
            message: Box::new(message),
        });
    }

    pub(crate) fn effect(&mut self, effect: Effect) {
        self.out.push(effect);
    }

    /// An `Error` reply on the robot's downlink.
    pub(crate) fn reply_error(
        &mut self,
        robot: &str,
        job: Option<String>,
        kind: ErrorKind,
        message: String,
    ) {
        self.send(robot, Message::Error { job, kind, message });
    }

    pub(crate) fn log_error(&mut self, message: String) {
        tracing::warn!("{message}");
        self.errors.push(message);
        if self.errors.len() > 20 {
            self.errors.remove(0);
        }
    }

    /// Writes a job's record; a failure is logged (the in-memory state stays authoritative
    /// until the next successful write).
    pub(crate) fn persist(&mut self, job_id: &str) {
        let Some(j) = self.jobs.get(job_id) else {
            return;
        };
        if let Err(e) = self.store.put_record(&j.stored) {
            self.log_error(format!("{job_id}: {e}"));
        }
    }

    /// Stores an input with the job's record; on failure the job fails (nothing is acted on
    /// that is not stored).
    pub(crate) fn persist_input(&mut self, job_id: &str, name: &str, bytes: &[u8]) -> bool {
        let Some(j) = self.jobs.get(job_id) else {
            return false;
        };
        match self.store.put_input(&j.stored, name, bytes) {
            Ok(()) => true,
            Err(e) => {
                self.fail(job_id, ErrorKind::Internal, format!("storing {name}: {e}"));
                false
            }
        }
    }

    /// Ends a job as failed and tells its robot.
    pub(crate) fn fail(&mut self, job_id: &str, kind: ErrorKind, message: String) {
        self.stop_proxy(job_id, &message);
        let Some(job) = self.jobs.get_mut(job_id) else {
            return;
        };
        job.record_mut().stage = JobStage::Failed;
        job.record_mut().error = Some(message.clone());
        job.archiving = false;
        job.release();
        let robot = job.record().robot.clone();
        self.persist(job_id);
        self.forget_inputs(job_id);
        self.log_error(format!("{job_id}: {message}"));
        self.reply_error(&robot, Some(job_id.to_string()), kind, message);
    }

    /// Ends an unfinished job as cancelled.
    pub(crate) fn cancel(&mut self, job_id: &str, reason: String) {
        let Some(j) = self.jobs.get_mut(job_id) else {
            return;
        };
        if terminal(j.record().stage) {
            return;
        }
        self.stop_proxy(job_id, &reason);
        self.proxy_queue.retain(|j| j != job_id);
        let Some(j) = self.jobs.get_mut(job_id) else {
            return;
        };
        j.record_mut().stage = JobStage::Cancelled;
        j.record_mut().error = Some(reason.clone());
        j.archiving = false;
        j.release();
        self.persist(job_id);
        self.forget_inputs(job_id);
        self.log_error(format!("{job_id}: cancelled: {reason}"));
    }

    /// Deletes a job's inputs and captures from the store once nothing needs them (a failed or
    /// cancelled job is never resumed; a done one is archived).
    pub(crate) fn forget_inputs(&mut self, job_id: &str) {
        if let Err(e) = self.store.delete_payloads(job_id) {
            self.log_error(format!("{job_id}: deleting its stored inputs: {e}"));
        }
    }

    fn active_jobs(&self) -> usize {
        self.jobs
            .values()
            .filter(|j| !terminal(j.record().stage))
            .count()
    }

    /// The carving region of a robot: the configured box in front of its base.
    pub(crate) fn region(&self, world_from_base: &Isometry3<f64>) -> CarvingRegion {
        CarvingRegion::in_front_of(
            world_from_base,
            self.config.region_center_in_base,
            self.config.region_half,
            self.config.region_height,
        )
    }

    fn on_robot_lost(&mut self, robot: &str, _now: Instant) {
        let Some(job) = self.robot_job.get(robot).cloned() else {
            return;
        };
        self.cancel(&job, format!("{robot}'s liveliness token disappeared"));
    }
}

/// The hash servers of one site compare: every setting that decides a job's carving region,
/// view space or plan (FNV-1a 64 of their JSON).
pub fn plan_settings_hash(config: &ServerConfig) -> String {
    let settings = serde_json::json!({
        "plan": config.plan,
        "region_center_in_base": config.region_center_in_base,
        "region_half": config.region_half,
        "region_height": config.region_height,
        "carving_distance": config.carving_distance,
        "carving_views": config.carving_views,
        "reference_views": config.reference_views,
    });
    format!(
        "{:016x}",
        protocol::numeric::fnv1a_64(settings.to_string().as_bytes())
    )
}

/// Milliseconds between two instants.
pub(crate) fn ms_between(from: Instant, to: Instant) -> f64 {
    to.saturating_duration_since(from).as_secs_f64() * 1e3
}

/// Milliseconds since the Unix epoch.
pub(crate) fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}
