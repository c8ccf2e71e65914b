//! Restart, handover and peers: jobs rebuilt from the store, the grace for their robots to come
//! back, jobs a robot moves here from a server that left, and jobs moved away while this server
//! was down.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use protocol::messages::{self, ErrorKind, JobStage};
use protocol::monitoring::{AgentStatus, JobRecord};
use rayon::prelude::*;

use super::job::{recover_job, Job, Journal};
use super::{terminal, unix_ms, Core, Effect, Elsewhere, Replan, Work};
use crate::localization::CarvingRegion;
use crate::server::store::{LoadedJob, StoredRecord};

/// Asks of the peers about unsettled recovered jobs after a peer joins, at most.
const PEER_ASKS: u32 = 4;
/// Time between those asks.
const PEER_RECHECK: Duration = Duration::from_secs(1);
/// How long an ask may stay unanswered before it is made again (the edge's queries time
/// out well within it).
const PEER_RECHECK_PENDING: Duration = Duration::from_secs(10);

impl Core {
    /// Rebuilds the jobs found in the store.
    pub(crate) fn recover(&mut self, loaded: Vec<LoadedJob>, now: Instant) {
        let plan_config = self.config.plan.clone();
        let regions: Vec<Option<CarvingRegion>> = loaded
            .iter()
            .map(|l| l.record.world_from_base.isometry().map(|w| self.region(&w)))
            .collect();
        let rebuilt: Vec<(Job, Option<String>)> = loaded
            .into_par_iter()
            .zip(regions)
            .map(|(l, region)| recover_job(l, region, &plan_config, now))
            .collect();
        let mut by_robot: BTreeMap<String, String> = BTreeMap::new();
        for (job, problem) in rebuilt {
            let id = job.record().job.clone();
            let robot = job.record().robot.clone();
            let active = !terminal(job.record().stage);
            // The robot's current job: its unfinished one, else its latest.
            let keep = match by_robot.get(&robot).and_then(|j| self.jobs.get(j)) {
                Some(other) => {
                    active || (terminal(other.record().stage) && id > other.record().job)
                }
                None => true,
            };
            if keep {
                by_robot.insert(robot, id.clone());
            }
            if active {
                self.recovered += 1;
            }
            let stage = job.record().stage;
            self.jobs.insert(id.clone(), job);
            if let Some(problem) = problem {
                self.fail(&id, ErrorKind::Internal, format!("recovery: {problem}"));
            } else if active {
                tracing::info!("recovered {id} at stage {stage:?}");
                self.persist(&id);
                if stage == JobStage::Proxy {
                    self.proxy_queue.push_back(id);
                }
            }
        }
        self.robot_job = by_robot.into_iter().collect();
        // Recovery replies go nowhere: the robots are not connected yet.
        self.out.clear();
    }

    /// After `resume_grace`, asks the peers about recovered jobs whose robot never came back.
    pub(crate) fn check_resume_grace(&mut self, now: Instant) {
        if self.grace_checked
            || now.saturating_duration_since(self.started)
                < Duration::from_millis(self.config.resume_grace_ms)
        {
            return;
        }
        self.grace_checked = true;
        let stale: Vec<String> = self
            .jobs
            .values()
            .filter(|j| j.awaiting_robot && !terminal(j.record().stage))
            .map(|j| j.record().job.clone())
            .collect();
        if !stale.is_empty() {
            self.effect(Effect::FindJobsElsewhere {
                purpose: Elsewhere::ResumeGrace,
                jobs: stale,
            });
        }
    }

    /// The peers' answer: jobs they hold are marked handed over; after the grace, the rest
    /// whose robot is not alive are cancelled.
    pub(crate) fn on_jobs_elsewhere(
        &mut self,
        purpose: Elsewhere,
        asked: Vec<String>,
        found: Vec<(String, String)>,
        now: Instant,
    ) {
        for (job, server) in &found {
            let Some(j) = self.jobs.get_mut(job) else {
                continue;
            };
            if !(j.awaiting_robot || j.cancelled_on_recovery) {
                continue;
            }
            j.record_mut().stage = JobStage::HandedOver;
            j.record_mut().handover = Some(format!("handed over to {server} by its robot"));
            j.record_mut().error = None;
            j.awaiting_robot = false;
            j.cancelled_on_recovery = false;
            j.release();
            self.handed_over += 1;
            tracing::info!("{job} moved to {server} while this server was down");
            self.persist(job);
            self.forget_inputs(job);
        }
        if purpose == Elsewhere::PeerJoined {
            // Ask again (a few times) while some asked job is unsettled and a peer is there.
            let unsettled = self.unsettled_jobs();
            let open = asked.iter().any(|job| unsettled.contains(job));
            self.peer_recheck = match self.peer_recheck {
                Some((_, left)) if open && left > 0 && !self.peers.is_empty() => {
                    Some((now + PEER_RECHECK, left - 1))
                }
                _ => None,
            };
        }
        if purpose != Elsewhere::ResumeGrace {
            return;
        }
        for job in asked {
            if found.iter().any(|(j, _)| *j == job) {
                continue;
            }
            let Some(j) = self.jobs.get(&job) else {
                continue;
            };
            // A robot that is alive but has not resumed yet may still do so.
            if !j.awaiting_robot
                || terminal(j.record().stage)
                || self.alive_robots.contains(&j.record().robot)
            {
                continue;
            }
            self.cancel(
                &job,
                "its robot did not come back after the server restarted".into(),
            );
            if let Some(j) = self.jobs.get_mut(&job) {
                j.cancelled_on_recovery = true;
            }
        }
    }

    /// A peer server joined (or rejoined after this one restarted, or after a partition):
    /// recovered jobs not resumed here may be held there, and an active job may be active there
    /// too (its robot moved it while the two could not see each other).
    pub(crate) fn on_peer_joined(&mut self, server: String, now: Instant) {
        let active: Vec<(String, String)> = self
            .jobs
            .values()
            .filter(|j| !terminal(j.record().stage) && !j.awaiting_robot)
            .map(|j| (j.record().job.clone(), j.record().robot.clone()))
            .collect();
        if !active.is_empty() {
            self.effect(Effect::ReconcileWithPeer {
                server,
                jobs: active,
            });
        }
        let unsettled = self.unsettled_jobs();
        if !unsettled.is_empty() {
            // Pending until the answer schedules the next ask (or ends the asking).
            self.peer_recheck = Some((now + PEER_RECHECK_PENDING, PEER_ASKS - 1));
            self.effect(Effect::FindJobsElsewhere {
                purpose: Elsewhere::PeerJoined,
                jobs: unsettled,
            });
        }
    }

    /// Recovered jobs neither resumed here nor found elsewhere yet (awaiting their robot, or
    /// cancelled on recovery, which a peer may still hold).
    fn unsettled_jobs(&self) -> Vec<String> {
        self.jobs
            .values()
            .filter(|j| {
                (j.awaiting_robot && !terminal(j.record().stage)) || j.cancelled_on_recovery
            })
            .map(|j| j.record().job.clone())
            .collect()
    }

    /// The peer-joined ask again, once its time has come (see [`Core::peer_recheck`]).
    pub(crate) fn check_peer_recheck(&mut self, now: Instant) {
        let Some((at, left)) = self.peer_recheck else {
            return;
        };
        if now < at {
            return;
        }
        let unsettled = self.unsettled_jobs();
        if unsettled.is_empty() || self.peers.is_empty() {
            self.peer_recheck = None;
            return;
        }
        // Pending until the answer schedules the next one (or ends the asking).
        self.peer_recheck = Some((now + PEER_RECHECK_PENDING, left));
        self.effect(Effect::FindJobsElsewhere {
            purpose: Elsewhere::PeerJoined,
            jobs: unsettled,
        });
    }

    /// A job active here and held by a peer too, whose robot works with another server or on
    /// another job: this copy is stale (the robot handed the job over while the servers were
    /// apart), so it ends here as handed over, with nothing said to the robot.
    pub(crate) fn on_held_elsewhere(&mut self, job: &str, robot: &AgentStatus) {
        let Some(j) = self.jobs.get(job) else {
            return;
        };
        if terminal(j.record().stage) {
            return;
        }
        let server = robot.server.as_deref().unwrap_or("another server");
        let reason = match robot.job.as_deref() {
            Some(current) if current == job => format!("its robot works on it with {server}"),
            Some(current) => format!("its robot works on {current} with {server}"),
            None => format!("its robot has no job (with {server})"),
        };
        self.stop_proxy(job, &reason);
        let Some(j) = self.jobs.get_mut(job) else {
            return;
        };
        tracing::warn!("{job} is held by a peer too and {reason}: dropping it here");
        j.record_mut().stage = JobStage::HandedOver;
        j.record_mut().handover = Some(format!(
            "handed over by its robot: {reason} (found when the servers met again)"
        ));
        j.archiving = false;
        j.release();
        self.handed_over += 1;
        self.persist(job);
        self.forget_inputs(job);
    }

    /// A robot moves its job here (its server left): rebuild the job from the robot's journal
    /// (off the event loop) and answer like a resume. A job this server still holds is simply
    /// resumed.
    pub(crate) fn on_handover(
        &mut self,
        robot: &str,
        description: &messages::RobotDescription,
        job_id: &str,
        journal: Journal,
        now: Instant,
    ) {
        if let Some(j) = self.jobs.get(job_id) {
            if j.record().robot != robot {
                let message = format!("{job_id} is not {robot}'s job");
                self.reply_error(robot, Some(job_id.into()), ErrorKind::WrongState, message);
                return;
            }
            if j.record().stage != JobStage::HandedOver {
                return self.on_resume(robot, job_id, now);
            }
        }
        if self.adopting.contains(job_id) {
            return;
        }
        let Some(world_from_base) = description.world_from_base.isometry() else {
            return;
        };
        if let Some(camera) = self.robot_camera.get(robot).map(|i| (i.width, i.height)) {
            if let Err(e) = super::uplink::check_capture_sizes(&journal.carving, camera) {
                let message = format!("handover of {job_id}: {e}");
                return self.reply_error(
                    robot,
                    Some(job_id.into()),
                    ErrorKind::BadMessage,
                    message,
                );
            }
        }
        let (stage, inputs) = match journal.inputs(job_id) {
            Ok(x) => x,
            Err(e) => {
                let message = format!("handover of {job_id}: {e}");
                return self.reply_error(
                    robot,
                    Some(job_id.into()),
                    ErrorKind::BadMessage,
                    message,
                );
            }
        };
        if let Some(old) = self.robot_job.get(robot).cloned() {
            if old != job_id {
                self.cancel(&old, "the robot moved on to another job".into());
            }
        }
        let mut record = JobRecord::new(job_id, robot);
        record.stage = stage;
        record.handover = Some(format!("handed over to {} by its robot", self.server_id));
        let stored = StoredRecord {
            record,
            world_from_base: description.world_from_base,
            created_unix_ms: unix_ms(),
        };
        if let Err(e) = self.store.adopt_job(&stored, &inputs) {
            self.log_error(format!("adopting {job_id}: {e}"));
            let message = format!("the server cannot store the job: {e}");
            return self.reply_error(robot, Some(job_id.into()), ErrorKind::Internal, message);
        }
        tracing::info!("{robot} hands over {job_id} at stage {stage:?}");
        self.adopting.insert(job_id.to_string());
        let region = self.region(&world_from_base);
        let plan = Box::new(self.config.plan.clone());
        let loaded = LoadedJob {
            record: stored,
            inputs,
            captures: Vec::new(),
            sequences: Vec::new(),
        };
        self.effect(Effect::Work(Box::new(Work::Adopt {
            loaded: Box::new(loaded),
            region,
            plan,
        })));
    }

    /// A handed-over job is rebuilt: take it on and answer the robot. One whose view space is
    /// not this server's starts over from the view space.
    pub(crate) fn on_adopted(
        &mut self,
        mut job: Job,
        problem: Option<String>,
        replan: Option<Replan>,
        now: Instant,
    ) {
        let id = job.record().job.clone();
        let robot = job.record().robot.clone();
        self.adopting.remove(&id);
        if let (None, Some(replan)) = (&problem, &replan) {
            tracing::warn!("{id}: {}; re-planning it here", replan.why);
            job.start_over_from_view_space(&replan.why);
            if let Err(e) = self.store.adopt_job(&job.stored, &replan.inputs) {
                self.jobs.insert(id.clone(), job);
                self.robot_job.insert(robot, id.clone());
                let message = format!("the server cannot store the job: {e}");
                return self.fail(&id, ErrorKind::Internal, message);
            }
            self.replanned += 1;
        }
        let stage = job.record().stage;
        self.jobs.insert(id.clone(), job);
        self.robot_job.insert(robot.clone(), id.clone());
        if let Some(problem) = problem {
            return self.fail(&id, ErrorKind::BadMessage, format!("handover: {problem}"));
        }
        self.adopted += 1;
        if replan.is_some() {
            // Before the acknowledgement: the agent replays its journal on that, and must have
            // dropped the old reachability and plan by then.
            if let Some(view_space) = self.view_space_message(&id) {
                self.send(&robot, view_space);
            }
        }
        if let Some(j) = self.jobs.get_mut(&id) {
            j.last_progress = now;
            if let Some((path, _, cost)) = &j.plan {
                j.stored.record.planned_views = path.len();
                j.stored.record.movement_cost = *cost;
            }
        }
        self.persist(&id);
        if stage == JobStage::Proxy {
            self.proxy_queue.push_back(id.clone());
            self.dispatch_proxies(now);
        }
        self.on_resume(&robot, &id, now);
    }
}
