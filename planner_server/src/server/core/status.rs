//! The monitoring snapshot (`osvp/server/{id}/status`).

use std::collections::BTreeMap;
use std::time::Instant;

use protocol::messages::{self, JobStage};
use protocol::monitoring::{RobotEntry, ServerStatus, StageLoad};

use super::{terminal, Core};

impl Core {
    /// The server's status now.
    pub fn status(&self, now: Instant) -> ServerStatus {
        let count = |stage: JobStage| {
            self.jobs
                .values()
                .filter(|j| j.record().stage == stage)
                .count()
        };
        let mut stages = BTreeMap::new();
        stages.insert(
            "localize".to_string(),
            StageLoad {
                queued: count(JobStage::Localize).saturating_sub(self.localizing),
                running: self.localizing,
                slots: 0,
            },
        );
        stages.insert(
            "reference".to_string(),
            StageLoad {
                queued: 0,
                running: count(JobStage::Reference),
                slots: 0,
            },
        );
        stages.insert(
            "proxy".to_string(),
            StageLoad {
                queued: self.proxy_queue.len(),
                running: self.proxy_in_flight,
                slots: self.config.gpu_slots + self.workers.total_slots(),
            },
        );
        stages.insert(
            "planning".to_string(),
            StageLoad {
                queued: 0,
                running: self.planning,
                slots: self.planning_slots,
            },
        );
        stages.insert(
            "executing".to_string(),
            StageLoad {
                queued: 0,
                running: count(JobStage::Executing),
                slots: 0,
            },
        );
        let mut robots: Vec<RobotEntry> = self
            .robot_job
            .iter()
            .filter_map(|(r, j)| {
                self.jobs.get(j).map(|job| RobotEntry {
                    robot: r.clone(),
                    job: j.clone(),
                    stage: job.record().stage,
                    alive: self.alive_robots.contains(r),
                })
            })
            .collect();
        robots.sort_by(|a, b| a.robot.cmp(&b.robot));
        ServerStatus {
            server: self.server_id.clone(),
            version: env!("CARGO_PKG_VERSION").into(),
            protocol_version: messages::PROTOCOL_VERSION,
            uptime_s: now.saturating_duration_since(self.started).as_secs_f64(),
            robots,
            stages,
            workers: self.workers.entries(),
            proxy_queue: self.proxy_queue_entries(),
            proxy_retries: self.proxy_retries.clone(),
            active_jobs: self
                .jobs
                .values()
                .filter(|j| !terminal(j.record().stage))
                .count(),
            max_active_jobs: self.config.max_active_jobs,
            completed: self.finished.completed + count(JobStage::Done),
            failed: self.finished.failed + count(JobStage::Failed),
            cancelled: self.finished.cancelled + count(JobStage::Cancelled),
            recovered: self.recovered,
            adopted: self.adopted,
            replanned: self.replanned,
            handed_over: self.handed_over,
            busy_replies: self.busy_replies,
            rate_limited: self.rate_limited,
            unproven_plans: self.finished.unproven
                + self
                    .jobs
                    .values()
                    .filter_map(|j| j.record().plan.as_ref())
                    .filter(|p| p.covering_gap > 0.0 || p.path_gap > 0.0 || !p.beta_certified)
                    .count(),
            peers: self.peers.iter().cloned().collect(),
            plan_settings: self.plan_settings.clone(),
            mismatched_peers: self.mismatched_peers.iter().cloned().collect(),
            held_captures: self.jobs.values().map(|j| j.captures.len()).sum(),
            held_localizations: self
                .jobs
                .values()
                .filter(|j| j.localization.is_some())
                .count(),
            jobs_in_memory: self.jobs.len(),
            store: self.store.counts().unwrap_or_default(),
            latency: self.latencies.summary(),
            recent_errors: self.errors.clone(),
        }
    }
}
