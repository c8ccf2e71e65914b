//! Robots' messages: hello (a new job or a resume), carving captures, reachability with the
//! reference captures, uploads, progress, the end of execution, cancellation and errors. Every
//! message is checked against the robot's own key, its current job and the job's stage; what
//! a stage does not expect is answered with an error (or ignored when it is a replay).

use std::time::{Duration, Instant};

use protocol::keys;
use protocol::messages::{self, ErrorKind, JobStage, Message, PosedCapture, WirePose};
use protocol::monitoring::JobRecord;

use super::job::{new_job, silhouettes};
use super::{terminal, Core, Effect, Work};
use crate::localization::{base_heading, overview_poses, CarvingRegion};
use crate::server::store::{StoredCapture, StoredRecord};

/// The image size of every capture (and its mask) must be the robot's declared camera size:
/// checked on the declared header fields before anything is decoded.
pub(crate) fn check_capture_sizes(
    captures: &[PosedCapture],
    expected: (u32, u32),
) -> Result<(), String> {
    for (i, c) in captures.iter().enumerate() {
        let declared = (c.intrinsics.width, c.intrinsics.height);
        let image = (c.image.width, c.image.height);
        let mask = c.mask.as_ref().map(|m| (m.width, m.height));
        if declared != expected || image != expected || mask.is_some_and(|m| m != expected) {
            return Err(format!(
                "capture {i} is {}×{} (intrinsics {}×{}), but the robot declared a {}×{} camera",
                image.0, image.1, declared.0, declared.1, expected.0, expected.1
            ));
        }
    }
    Ok(())
}

impl Core {
    pub(crate) fn on_uplink(&mut self, key: &str, bytes: &[u8], now: Instant) {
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
                self.reply_error(&robot, None, kind, e.to_string());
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
                | Message::ReplanRequest { job, .. }
                | Message::ExecutionDone { job, .. }
                | Message::Cancel { job, .. } => Some(job.clone()),
                Message::Error { job, .. } => job.clone(),
                _ => None,
            }
        };
        if let Some(job) = job_of(&message) {
            // Uploads that overtake a handover being rebuilt: the agent sends them again when
            // the server's `JobStatus` lacks them.
            if self.adopting.contains(&job) {
                return;
            }
            if current.as_deref() != Some(job.as_str()) {
                let message = "not this robot's current job".to_string();
                self.reply_error(&robot, Some(job), ErrorKind::WrongState, message);
                return;
            }
            if let Some(j) = self.jobs.get_mut(&job) {
                j.last_progress = now;
            }
        }
        match message {
            Message::Hello {
                robot: named,
                description,
                resume_job,
                ..
            } => {
                if !self.speaks_for_itself(&robot, &named) {
                    return;
                }
                self.robot_camera
                    .insert(robot.clone(), description.intrinsics);
                match resume_job {
                    Some(job) => self.on_resume(&robot, &job, now),
                    None => self.on_new_job(&robot, &description, now),
                }
            }
            Message::Handover {
                robot: named,
                description,
                job,
                carving,
                reachability,
                plan,
            } => {
                if !self.speaks_for_itself(&robot, &named) {
                    return;
                }
                self.robot_camera
                    .insert(robot.clone(), description.intrinsics);
                let journal = super::job::Journal {
                    carving,
                    reachability,
                    plan,
                };
                self.on_handover(&robot, &description, &job, journal, now);
            }
            Message::CarvingCapture { job, captures } => {
                self.on_carving(&robot, job, captures, bytes)
            }
            Message::Reachability {
                job,
                reachable,
                reference_views,
                captures,
            } => {
                let Some(j) = self.jobs.get(&job) else {
                    return;
                };
                if j.record().stage != JobStage::Reference {
                    // A replay after the server already moved on.
                    return;
                }
                if j.record().handover.is_some() {
                    let stale = super::job::reachability_mismatch(
                        &j.candidates,
                        reachable.len(),
                        &reference_views,
                        &captures,
                    );
                    if let Some(why) = stale {
                        // Measured over the candidates of the server the job came from (one
                        // with other planning settings): the agent starts over from ours.
                        tracing::info!("{job}: reachability over another view space ({why})");
                        if let Some(view_space) = self.view_space_message(&job) {
                            self.send(&robot, view_space);
                        }
                        return;
                    }
                }
                let candidates = j.candidates.len();
                let problem = if reachable.len() != candidates {
                    Some(format!(
                        "reachability has {} flags for {candidates} candidates",
                        reachable.len()
                    ))
                } else if let Some(v) = reference_views.iter().find(|&&v| v as usize >= candidates)
                {
                    Some(format!("reference view {v} is not a candidate"))
                } else if captures.len() > self.config.reference_views as usize
                    || reference_views.len() > self.config.reference_views as usize
                {
                    Some(format!(
                        "{} reference captures for {} views, {} asked for",
                        captures.len(),
                        reference_views.len(),
                        self.config.reference_views
                    ))
                } else {
                    self.camera_of(&robot)
                        .and_then(|c| check_capture_sizes(&captures, c).err())
                        .or_else(|| {
                            captures
                                .iter()
                                .try_for_each(|c| super::job::capture_to_posed(c).map(drop))
                                .err()
                        })
                };
                if let Some(e) = problem {
                    return self.fail(&job, ErrorKind::BadMessage, e);
                }
                let Some(j) = self.jobs.get_mut(&job) else {
                    return;
                };
                let mut allowed = reachable;
                for &v in &reference_views {
                    allowed[v as usize] = true;
                }
                j.record_mut().stage = JobStage::Proxy;
                j.record_mut().references = captures.len();
                j.allowed = allowed;
                j.reference_views = reference_views;
                j.references = captures;
                if !self.persist_input(&job, "reachability", bytes) {
                    return;
                }
                self.proxy_queue.push_back(job);
                self.dispatch_proxies(now);
            }
            Message::CaptureUpload {
                job,
                sequence,
                view,
                capture,
            } => {
                let Some(j) = self.jobs.get(&job) else {
                    return;
                };
                if j.record().stage != JobStage::Executing || j.archiving {
                    return;
                }
                if j.sequences.contains(&sequence) || j.checking.contains(&sequence) {
                    return;
                }
                if let Some((path, _, _)) = &j.plan {
                    if sequence as usize >= path.len() || path[sequence as usize] != view {
                        let message = format!("capture {sequence} is not view {view} of the plan");
                        self.reply_error(&robot, Some(job), ErrorKind::BadMessage, message);
                        return;
                    }
                }
                let Some(expected) = self.camera_of(&robot) else {
                    return;
                };
                if let Err(e) = check_capture_sizes(std::slice::from_ref(&capture), expected) {
                    self.reply_error(&robot, Some(job), ErrorKind::BadMessage, e);
                    return;
                }
                if let Some(j) = self.jobs.get_mut(&job) {
                    j.checking.insert(sequence);
                }
                // Decoded off the event loop; stored (and so acknowledged) only if it decodes.
                self.effect(Effect::Work(Box::new(Work::CheckUpload {
                    job,
                    sequence,
                    capture: Box::new(StoredCapture { view, capture }),
                    expected,
                })));
            }
            Message::Progress {
                job, unreachable, ..
            } => {
                if let Some(j) = self.jobs.get_mut(&job) {
                    j.record_mut().unreachable = unreachable;
                }
            }
            Message::ReplanRequest {
                job,
                revision,
                attempted,
                failed,
            } => self.on_replan_request(&robot, &job, revision, attempted, failed, now),
            Message::ExecutionDone {
                job,
                captured,
                unreachable,
            } => self.on_execution_done(&robot, &job, captured, unreachable, now),
            Message::Cancel { job, reason } => self.cancel(&job, format!("by the robot: {reason}")),
            Message::Error { job, message, .. } => {
                if let Some(job) = job {
                    if let Some(j) = self.jobs.get_mut(&job) {
                        if !terminal(j.record().stage) {
                            self.stop_proxy(&job, &message);
                            if let Some(j) = self.jobs.get_mut(&job) {
                                j.record_mut().stage = JobStage::Failed;
                                j.record_mut().error = Some(message.clone());
                                j.archiving = false;
                                j.release();
                            }
                            self.persist(&job);
                            self.forget_inputs(&job);
                        }
                    }
                }
                self.log_error(format!("{robot} reports: {message}"));
            }
            other => {
                self.reply_error(
                    &robot,
                    None,
                    ErrorKind::WrongState,
                    format!(
                        "unexpected message from an agent: {:?}",
                        std::mem::discriminant(&other)
                    ),
                );
            }
        }
    }

    /// The image size a robot declared (none before its hello in this process: a recovered job
    /// learns it from the robot's resume).
    fn camera_of(&self, robot: &str) -> Option<(u32, u32)> {
        self.robot_camera.get(robot).map(|i| (i.width, i.height))
    }

    fn on_carving(&mut self, robot: &str, job: String, captures: Vec<PosedCapture>, bytes: &[u8]) {
        let Some(j) = self.jobs.get(&job) else {
            return;
        };
        // Duplicates (a resuming agent replays what it sent) are ignored.
        if j.record().stage != JobStage::Localize || !j.carving.is_empty() {
            return;
        }
        let asked = self.config.carving_views;
        let problem = if captures.is_empty() || captures.len() > asked {
            Some(format!(
                "{} carving captures, {asked} asked for",
                captures.len()
            ))
        } else {
            self.camera_of(robot)
                .and_then(|c| check_capture_sizes(&captures, c).err())
        };
        if let Some(e) = problem {
            return self.fail(&job, ErrorKind::BadMessage, e);
        }
        let carving = match silhouettes(&captures) {
            Ok(s) => s,
            Err(e) => return self.fail(&job, ErrorKind::BadMessage, e),
        };
        if !self.persist_input(&job, "carving", bytes) {
            return;
        }
        let Some(j) = self.jobs.get_mut(&job) else {
            return;
        };
        j.carving = carving.clone();
        let region = j.region;
        let plan = Box::new(self.config.plan.clone());
        self.localizing += 1;
        self.effect(Effect::Work(Box::new(Work::Localize {
            job,
            carving,
            region,
            plan,
        })));
    }

    /// Whether a message on `robot`'s key names that robot (else it gets an error reply).
    fn speaks_for_itself(&mut self, robot: &str, named: &str) -> bool {
        if named != robot {
            let message = format!("the message names {named} on {robot}'s key");
            self.reply_error(robot, None, ErrorKind::BadMessage, message);
        }
        named == robot
    }

    fn on_new_job(&mut self, robot: &str, description: &messages::RobotDescription, now: Instant) {
        let Some(world_from_base) = description.world_from_base.isometry() else {
            let message = "the robot's base pose is not a valid pose".to_string();
            return self.reply_error(robot, None, ErrorKind::BadMessage, message);
        };
        // One new job per robot per interval: a robot that loops hello cannot make the
        // server start (and store) jobs faster than that.
        let interval = Duration::from_millis(self.config.min_job_interval_ms);
        if let Some(last) = self.last_new_job.get(robot) {
            let since = now.saturating_duration_since(*last);
            if since < interval {
                self.rate_limited += 1;
                let wait = (interval - since).as_millis() as u64;
                self.send(
                    robot,
                    Message::Busy {
                        retry_after_ms: wait.max(1),
                    },
                );
                return;
            }
        }
        // The robot's previous unfinished job is superseded.
        if let Some(old) = self.robot_job.get(robot).cloned() {
            self.cancel(&old, "the robot started a new job".into());
        }
        if self.active_jobs() >= self.config.max_active_jobs {
            self.busy_replies += 1;
            // Retry after roughly the time one job takes to leave the planning stages.
            self.send(
                robot,
                Message::Busy {
                    retry_after_ms: 2_000,
                },
            );
            return;
        }
        let region = self.region(&world_from_base);
        let server_id = self.server_id.clone();
        let record = self.store.create_job(|epoch, n| StoredRecord {
            record: JobRecord::new(&format!("job-{epoch}-{n:06}.{server_id}"), robot),
            world_from_base: description.world_from_base,
            created_unix_ms: super::unix_ms(),
        });
        let stored = match record {
            Ok(r) => r,
            Err(e) => {
                self.log_error(format!("creating a job for {robot}: {e}"));
                self.reply_error(
                    robot,
                    None,
                    ErrorKind::Internal,
                    format!("the server cannot store a job: {e}"),
                );
                return;
            }
        };
        self.last_new_job.insert(robot.to_string(), now);
        let job_id = stored.record.job.clone();
        self.jobs
            .insert(job_id.clone(), new_job(stored, region, now));
        self.robot_job.insert(robot.to_string(), job_id.clone());
        let poses = self.carving_poses(&region, &world_from_base);
        self.send(
            robot,
            Message::HelloAck {
                job: job_id,
                stage: JobStage::Localize,
                carving_poses: poses,
            },
        );
    }

    pub(crate) fn carving_poses(
        &self,
        region: &CarvingRegion,
        world_from_base: &nalgebra::Isometry3<f64>,
    ) -> Vec<WirePose> {
        overview_poses(
            region,
            base_heading(world_from_base),
            self.config.carving_distance,
            self.config.carving_views,
        )
        .iter()
        .map(WirePose::from)
        .collect()
    }

    /// A robot rejoins naming its job: acknowledge with the stage and re-send what the agent
    /// waits for in that stage.
    pub(crate) fn on_resume(&mut self, robot: &str, job_id: &str, now: Instant) {
        if !self.jobs.contains_key(job_id) {
            self.reload_finished(job_id, now);
        }
        let Some(j) = self.jobs.get_mut(job_id) else {
            self.reply_error(
                robot,
                Some(job_id.to_string()),
                ErrorKind::WrongState,
                format!("unknown job {job_id}"),
            );
            return;
        };
        if j.record().robot != robot {
            self.reply_error(
                robot,
                Some(job_id.to_string()),
                ErrorKind::WrongState,
                format!("{job_id} is not {robot}'s job"),
            );
            return;
        }
        j.awaiting_robot = false;
        j.last_progress = now;
        let stage = j.record().stage;
        let region = j.region;
        // A base pose that is not one was refused when the job was created.
        let world_from_base = j
            .stored
            .world_from_base
            .isometry()
            .unwrap_or_else(nalgebra::Isometry3::identity);
        self.robot_job.insert(robot.to_string(), job_id.to_string());
        let poses = self.carving_poses(&region, &world_from_base);
        self.send(
            robot,
            Message::HelloAck {
                job: job_id.to_string(),
                stage,
                carving_poses: poses,
            },
        );
        let Some(j) = self.jobs.get(job_id) else {
            return;
        };
        let follow_up = match stage {
            JobStage::Reference => self.view_space_message(job_id),
            JobStage::Executing => self.revision_message(job_id),
            JobStage::Done => Some(Message::JobStatus {
                job: job_id.to_string(),
                stage,
                received: j.sequences.iter().copied().collect(),
            }),
            JobStage::Failed => Some(Message::Error {
                job: Some(job_id.to_string()),
                kind: ErrorKind::Internal,
                message: j.record().error.clone().unwrap_or_else(|| "failed".into()),
            }),
            JobStage::Cancelled => Some(Message::Cancel {
                job: job_id.to_string(),
                reason: j
                    .record()
                    .error
                    .clone()
                    .unwrap_or_else(|| "cancelled".into()),
            }),
            // The agent moved the job away; a resume here means it lost that server too and
            // must hand the job over again (with its journal) rather than resume.
            JobStage::HandedOver => Some(Message::Error {
                job: Some(job_id.to_string()),
                kind: ErrorKind::WrongState,
                message: format!(
                    "{job_id} was handed over ({}); send a handover",
                    j.record().handover.clone().unwrap_or_default()
                ),
            }),
            JobStage::Localize | JobStage::Proxy | JobStage::Covering | JobStage::Path => None,
        };
        if let Some(m) = follow_up {
            self.send(robot, m);
        }
        // An executing agent may be past its last upload: tell it which captures are stored
        // (not while the archive is written: the answer then comes when it is durable).
        if stage == JobStage::Executing {
            if let Some(j) = self.jobs.get(job_id) {
                if !j.archiving {
                    let status = Message::JobStatus {
                        job: job_id.to_string(),
                        stage,
                        received: j.sequences.iter().copied().collect(),
                    };
                    self.send(robot, status);
                }
            }
        }
    }

    /// The view space of a job that has one.
    pub(crate) fn view_space_message(&self, job_id: &str) -> Option<Message> {
        let j = self.jobs.get(job_id)?;
        let loc = j.localization.as_ref()?;
        Some(Message::ViewSpace {
            job: job_id.to_string(),
            center: loc.center.coords.into(),
            size: loc.size,
            candidates: j.candidates.iter().map(WirePose::from).collect(),
            reference_count: self.config.reference_views,
        })
    }

    /// A finished job that left memory but whose record is still stored: back into memory
    /// (for its retention grace) to answer its robot.
    fn reload_finished(&mut self, job_id: &str, now: Instant) {
        let stored = match self.store.get_record(job_id) {
            Ok(Some(r)) if terminal(r.record.stage) => r,
            Ok(_) => return,
            Err(e) => return self.log_error(format!("{job_id}: {e}")),
        };
        let region = stored
            .world_from_base
            .isometry()
            .map(|w| self.region(&w))
            .unwrap_or(CarvingRegion {
                min: nalgebra::Point3::origin(),
                max: nalgebra::Point3::new(1.0, 1.0, 1.0),
            });
        let captured = stored.record.captured as u32;
        let mut job = new_job(stored, region, now);
        job.sequences = (0..captured).collect();
        job.finished_at = Some(now);
        match job.record().stage {
            JobStage::Done => self.finished.completed = self.finished.completed.saturating_sub(1),
            JobStage::Failed => self.finished.failed = self.finished.failed.saturating_sub(1),
            JobStage::Cancelled => {
                self.finished.cancelled = self.finished.cancelled.saturating_sub(1)
            }
            _ => {}
        }
        self.jobs.insert(job_id.to_string(), job);
    }

    pub(crate) fn on_execution_done(
        &mut self,
        robot: &str,
        job_id: &str,
        captured: u32,
        unreachable: Vec<u32>,
        now: Instant,
    ) {
        let Some(j) = self.jobs.get_mut(job_id) else {
            return;
        };
        let stage = j.record().stage;
        if stage == JobStage::Executing {
            if j.archiving {
                // The answer comes once the archive is durable.
                return;
            }
            if !j.checking.is_empty() {
                // Answered once the uploads being checked are stored (or refused).
                j.done_request = Some((captured, unreachable));
                return;
            }
            if j.sequences.len() >= captured as usize {
                j.record_mut().unreachable = unreachable;
                return self.finish(job_id, now);
            }
        }
        let reply = Message::JobStatus {
            job: job_id.to_string(),
            stage: j.record().stage,
            received: j.sequences.iter().copied().collect(),
        };
        self.send(robot, reply);
    }
}
