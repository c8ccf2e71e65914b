//! Re-plans after views fail during execution: the agent names the views that failed and how
//! far along the path it is; the covering is solved again for the rest of the job with the
//! failed views excluded and the views captured so far (references included) fixed, from
//! where the arm stands; the agent gets the plan's next revision, whose path keeps the
//! attempted views as its start so that a capture's `sequence` stays its position in the path.

use std::collections::BTreeSet;
use std::sync::Arc;
use std::time::Instant;

use protocol::messages::{ErrorKind, JobStage, Message, WirePose};
use protocol::Mesh;

use super::{Core, Effect, PlanOutcome, Work};
use crate::localization::Localization;
use crate::plan::PlanConfig;

impl Core {
    /// The planning settings of one job's plan: the robot's camera, its reachable candidates
    /// less `excluded`, `fixed` views counted as taken, the path from `start`.
    pub(crate) fn plan_config(
        &self,
        job: &str,
        excluded: Option<&BTreeSet<u32>>,
        fixed: &[u32],
        start: Option<u32>,
    ) -> PlanConfig {
        let mut config = self.config.plan.clone();
        let Some(j) = self.jobs.get(job) else {
            return config;
        };
        let mut allowed = j.allowed.clone();
        for &v in excluded.into_iter().flatten() {
            if let Some(a) = allowed.get_mut(v as usize) {
                *a = false;
            }
        }
        config.allowed = Some(allowed);
        config.fixed_views = fixed.iter().map(|&v| v as usize).collect();
        config.start_view = start.map(|v| v as usize);
        // Visibility with the robot's own camera (each robot of a fleet may differ).
        if let Some(intrinsics) = self.robot_camera.get(&j.stored.record.robot) {
            config.intrinsics = *intrinsics;
        }
        config
    }

    /// Starts a plan (covering and path) on the planning pool.
    pub(crate) fn start_plan(
        &mut self,
        job: &str,
        proxy: Arc<Mesh>,
        localization: Arc<Localization>,
        config: PlanConfig,
    ) {
        let Some(j) = self.jobs.get(job) else {
            return;
        };
        let abandoned = j.abandoned.clone();
        self.planning += 1;
        self.effect(Effect::Work(Box::new(Work::Plan {
            job: job.to_string(),
            proxy,
            localization,
            config: Box::new(config),
            abandoned,
        })));
    }

    /// A robot's views failed: re-solve the rest of its plan (or, when this server cannot,
    /// send the same remaining path as the next revision so that the agent goes on).
    pub(crate) fn on_replan_request(
        &mut self,
        robot: &str,
        job_id: &str,
        revision: u32,
        attempted: u32,
        failed: Vec<u32>,
        now: Instant,
    ) {
        let Some(j) = self.jobs.get_mut(job_id) else {
            return;
        };
        let executing = j.record().stage == JobStage::Executing && !j.archiving;
        if revision < j.revision {
            // Answered already: the agent's journal replays it on every resume, also while the
            // archive is written and after the job ended. Still executing, it gets the current
            // revision; otherwise there is nothing to answer.
            if executing {
                self.send_revision(robot, job_id);
            }
            return;
        }
        if !executing {
            let message = format!("{job_id} is {:?}, not executing", j.record().stage);
            return self.reply_error(robot, Some(job_id.into()), ErrorKind::WrongState, message);
        }
        let Some(path) = j.plan.as_ref().map(|(path, _, _)| path.clone()) else {
            return;
        };
        if j.replanning.is_some() {
            return;
        }
        let done = attempted as usize;
        if done > path.len() || failed.iter().any(|v| !path[..done].contains(v)) {
            let message = format!(
                "a re-plan after {attempted} of {} views names failed views not among them",
                path.len()
            );
            return self.reply_error(robot, Some(job_id.into()), ErrorKind::BadMessage, message);
        }
        j.last_progress = now;
        j.record_mut().unreachable = failed.clone();
        let failed: BTreeSet<u32> = failed.into_iter().collect();
        let captured: Vec<u32> = path[..done]
            .iter()
            .copied()
            .filter(|v| !failed.contains(v))
            .collect();
        // The arm stands at the last view it captured (a failed motion may have stopped it
        // short; the path is a plan of visits, the agent's motion starts from its joints).
        let start = captured.last().or(j.reference_views.last()).copied();
        let mut fixed = j.reference_views.clone();
        for &v in &captured {
            if !fixed.contains(&v) {
                fixed.push(v);
            }
        }
        let (Some(proxy), Some(localization)) = (j.proxy.clone(), j.localization.clone()) else {
            // Recovered from the store or adopted in a handover: the proxy is not here.
            tracing::warn!(
                "{job_id}: cannot re-plan without the proxy (recovered or handed over); the \
                 remaining path stays"
            );
            j.revision = revision + 1;
            j.record_mut().replans += 1;
            return self.store_and_send_revision(robot, job_id);
        };
        j.revision = revision;
        j.replanning = Some(attempted);
        let config = self.plan_config(job_id, Some(&failed), &fixed, start);
        tracing::info!(
            "{job_id}: {} views failed after {attempted} attempted; re-planning the rest",
            failed.len()
        );
        self.start_plan(job_id, proxy, localization, config);
    }

    /// The re-plan's result: the attempted views, then the new remainder (without the view the
    /// arm stands at); a failed solve keeps the old remainder.
    pub(crate) fn on_replanned(&mut self, job_id: &str, result: PlanOutcome, now: Instant) {
        let Some(j) = self.jobs.get_mut(job_id) else {
            return;
        };
        let Some(attempted) = j.replanning.take() else {
            return;
        };
        let Some((path, poses, cost)) = j.plan.clone() else {
            return;
        };
        let done = (attempted as usize).min(path.len());
        let failed: BTreeSet<u32> = j.record().unreachable.iter().copied().collect();
        let (mut new_path, mut new_poses, mut new_cost) =
            (path[..done].to_vec(), poses[..done].to_vec(), cost);
        // The report of the plan the robot now follows (a re-plan's own gaps, β and times).
        let mut new_report = None;
        match result {
            Ok((rest, rest_cost, report)) => {
                let start = path[..done]
                    .iter()
                    .rev()
                    .find(|v| !failed.contains(v))
                    .or(j.reference_views.last())
                    .copied();
                let mut rest = rest;
                if rest.first().copied() == start {
                    rest.remove(0);
                }
                if let Some(v) = rest
                    .iter()
                    .find(|&&v| v as usize >= j.candidates.len() || failed.contains(&v))
                {
                    tracing::error!("{job_id}: the re-plan names view {v}; the path stays");
                    new_path.extend_from_slice(&path[done..]);
                    new_poses.extend_from_slice(&poses[done..]);
                } else {
                    new_poses.extend(
                        rest.iter()
                            .map(|&v| WirePose::from(&j.candidates[v as usize])),
                    );
                    new_path.extend(rest);
                    new_cost = rest_cost;
                    new_report = Some(report);
                }
            }
            Err(e) => {
                tracing::warn!("{job_id}: re-plan failed ({e}); the remaining path stays");
                new_path.extend_from_slice(&path[done..]);
                new_poses.extend_from_slice(&poses[done..]);
            }
        }
        j.revision += 1;
        j.last_progress = now;
        let record = j.record_mut();
        record.replans += 1;
        record.planned_views = new_path.len();
        record.movement_cost = new_cost;
        if let Some(report) = &new_report {
            record.plan = Some((**report).clone());
        }
        j.plan = Some((new_path, new_poses, new_cost));
        let robot = j.record().robot.clone();
        if let Some(report) = new_report {
            self.latencies.record_solve(&report.timings_ms);
        }
        self.store_and_send_revision(&robot, job_id);
    }

    /// The current revision, stored as the job's plan (a restarted server resumes from it),
    /// then sent.
    fn store_and_send_revision(&mut self, robot: &str, job_id: &str) {
        let Some(message) = self.revision_message(job_id) else {
            return;
        };
        let Ok(bytes) = protocol::messages::encode(&message) else {
            let why = "the re-plan does not encode".to_string();
            return self.fail(job_id, ErrorKind::Internal, why);
        };
        self.persist(job_id);
        if self.persist_input(job_id, "plan", &bytes) {
            self.send(robot, message);
        }
    }

    fn send_revision(&mut self, robot: &str, job_id: &str) {
        if let Some(message) = self.revision_message(job_id) {
            self.send(robot, message);
        }
    }

    /// The plan as the agent holds it now: the first `Plan` or the latest `Replanned`.
    pub(crate) fn revision_message(&self, job_id: &str) -> Option<Message> {
        let j = self.jobs.get(job_id)?;
        let (path, poses, cost) = j.plan.clone()?;
        Some(if j.revision == 0 {
            Message::Plan {
                job: job_id.to_string(),
                path,
                poses,
                movement_cost: cost,
            }
        } else {
            Message::Replanned {
                job: job_id.to_string(),
                revision: j.revision,
                path,
                poses,
                movement_cost: cost,
            }
        })
    }
}
