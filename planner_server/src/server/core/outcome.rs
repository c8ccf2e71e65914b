//! Finished work: localization → the view space goes to the robot; a proxy → planning starts;
//! a plan → it is stored and sent; a checked upload → stored; the archive → the job is Done.

use std::sync::Arc;
use std::time::Instant;

use protocol::messages::{ErrorKind, JobStage, Message, WirePose};

use super::{ms_between, terminal, ArchiveJob, Core, Effect, Work, WorkDone};

impl Core {
    pub(crate) fn on_done(&mut self, done: WorkDone, now: Instant) {
        match done {
            WorkDone::Localized { job, result, ms } => {
                self.localizing = self.localizing.saturating_sub(1);
                let Some(j) = self.jobs.get_mut(&job) else {
                    return;
                };
                if j.record().stage != JobStage::Localize {
                    return;
                }
                j.record_mut().times.localize_ms = ms;
                j.last_progress = now;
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
                        j.record_mut().stage = JobStage::Reference;
                        let robot = j.record().robot.clone();
                        let message = Message::ViewSpace {
                            job: job.clone(),
                            center: center.coords.into(),
                            size,
                            candidates: j.candidates.iter().map(WirePose::from).collect(),
                            reference_count: self.config.reference_views,
                        };
                        self.latencies.record("localize", ms);
                        self.persist(&job);
                        self.send(&robot, message);
                    }
                    Err(e) => self.fail(&job, ErrorKind::Localization, e),
                }
            }
            WorkDone::Proxied {
                job,
                worker,
                result,
                ms,
            } => {
                let Some(proxy) = self.on_proxied(&job, worker, result, ms, now) else {
                    return;
                };
                let Some(j) = self.jobs.get_mut(&job) else {
                    return;
                };
                let Some(loc) = j.localization.clone() else {
                    return;
                };
                j.record_mut().stage = JobStage::Covering;
                j.last_progress = now;
                let proxy = std::sync::Arc::new(proxy);
                j.proxy = Some(proxy.clone());
                let fixed = j.reference_views.clone();
                // The arm stands at the last reference view: the path starts there.
                let start = j.reference_views.last().copied();
                let config = self.plan_config(&job, None, &fixed, start);
                self.persist(&job);
                self.start_plan(&job, proxy, loc, config);
                self.dispatch_proxies(now);
            }
            WorkDone::Adopted {
                job,
                problem,
                replan,
            } => self.on_adopted(*job, problem, replan, now),
            WorkDone::ProxyProgress {
                job,
                progress,
                note,
            } => {
                if let Some(j) = self.jobs.get_mut(&job) {
                    j.last_progress = now;
                }
                self.workers.progress(&job, progress, note);
            }
            WorkDone::WorkerInfo {
                worker,
                slots,
                backend,
            } => self.on_worker_info(&worker, slots, backend, now),
            WorkDone::Planned { job, result, ms } => {
                self.planning = self.planning.saturating_sub(1);
                let Some(result) = result else {
                    return;
                };
                self.on_planned(&job, result, ms, now);
            }
            WorkDone::UploadChecked {
                job,
                sequence,
                result,
            } => self.on_upload_checked(&job, sequence, result, now),
            WorkDone::Archived { job, result } => self.on_archived(&job, result, now),
        }
    }

    fn on_planned(&mut self, job: &str, result: super::PlanOutcome, ms: f64, now: Instant) {
        let Some(j) = self.jobs.get_mut(job) else {
            return;
        };
        if j.replanning.is_some() && j.record().stage == JobStage::Executing {
            return self.on_replanned(job, result, now);
        }
        if j.record().stage != JobStage::Covering {
            return;
        }
        j.record_mut().times.plan_ms = ms;
        let (path, cost, report) = match result {
            Ok(p) => p,
            Err(e) => return self.fail(job, ErrorKind::Planning, e),
        };
        if let Some(v) = path.iter().find(|&&v| v as usize >= j.candidates.len()) {
            let message = format!("the plan names view {v}, not a candidate");
            return self.fail(job, ErrorKind::Internal, message);
        }
        self.latencies.record_solve(&report.timings_ms);
        let Some(j) = self.jobs.get_mut(job) else {
            return;
        };
        // The path starts where the arm stands: at the last reference view, captured already.
        let mut path = path;
        if path
            .first()
            .is_some_and(|v| j.reference_views.last() == Some(v))
        {
            path.remove(0);
        }
        j.record_mut().plan = Some(*report);
        let poses: Vec<WirePose> = path
            .iter()
            .map(|&v| WirePose::from(&j.candidates[v as usize]))
            .collect();
        let message = Message::Plan {
            job: job.to_string(),
            path: path.clone(),
            poses: poses.clone(),
            movement_cost: cost,
        };
        j.record_mut().stage = JobStage::Executing;
        j.record_mut().planned_views = path.len();
        j.record_mut().movement_cost = cost;
        j.plan = Some((path, poses, cost));
        j.plan_sent = Some(now);
        j.last_progress = now;
        let robot = j.record().robot.clone();
        self.latencies.record("plan", ms);
        let Ok(bytes) = protocol::messages::encode(&message) else {
            return self.fail(job, ErrorKind::Internal, "plan does not encode".into());
        };
        if self.persist_input(job, "plan", &bytes) {
            self.send(&robot, message);
        }
    }

    /// A checked upload: stored if it decoded (then it counts as received); refused otherwise.
    fn on_upload_checked(
        &mut self,
        job: &str,
        sequence: u32,
        result: Result<Box<crate::server::store::StoredCapture>, String>,
        now: Instant,
    ) {
        let Some(j) = self.jobs.get_mut(job) else {
            return;
        };
        j.checking.remove(&sequence);
        if j.record().stage != JobStage::Executing {
            return;
        }
        let robot = j.record().robot.clone();
        match result {
            Ok(stored) => match self.store.put_capture(job, sequence, &stored) {
                Ok(_) => {
                    if let Some(j) = self.jobs.get_mut(job) {
                        j.captures.insert(sequence, *stored);
                        j.sequences.insert(sequence);
                        j.stored.record.captured = j.sequences.len();
                        j.last_progress = now;
                    }
                }
                // Not stored, not acknowledged: the agent re-sends it (JobStatus).
                Err(e) => self.log_error(format!("{job}: storing capture {sequence}: {e}")),
            },
            Err(e) => {
                let message = format!("capture {sequence}: {e}");
                self.log_error(format!("{job}: {message}"));
                self.reply_error(
                    &robot,
                    Some(job.to_string()),
                    ErrorKind::BadMessage,
                    message,
                );
            }
        }
        let Some(j) = self.jobs.get_mut(job) else {
            return;
        };
        if j.checking.is_empty() {
            if let Some((captured, unreachable)) = j.done_request.take() {
                self.on_execution_done(&robot, job, captured, unreachable, now);
            }
        }
    }

    /// Every capture is stored: the archive is written off the loop; the job becomes Done when
    /// it is durable ([`Self::on_archived`]).
    pub(crate) fn finish(&mut self, job_id: &str, now: Instant) {
        let Some(j) = self.jobs.get_mut(job_id) else {
            return;
        };
        j.archiving = true;
        j.last_progress = now;
        let dir = self
            .config
            .state_dir
            .join("datasets")
            .join(&j.stored.record.robot)
            .join(job_id);
        let info = protocol::dataset::DatasetInfo {
            units: "m".into(),
            camera_convention:
                "transform_matrix = camera-to-world, OpenGL camera axes; not re-centred".into(),
            object_center: j.localization.as_ref().map(|l| l.center.coords.into()),
            object_radius: j.localization.as_ref().map(|l| l.size),
            source: format!(
                "osvp server archive of {job_id} ({})",
                j.stored.record.robot
            ),
        };
        // The reference captures are views of the plan too (it was solved with them fixed):
        // the dataset holds them first, then the plan's captures in order.
        let references = j
            .reference_views
            .iter()
            .zip(&j.references)
            .map(|(&view, c)| crate::server::store::StoredCapture {
                view,
                capture: c.clone(),
            });
        let captures = references.chain(j.captures.values().cloned()).collect();
        self.effect(Effect::Work(Box::new(Work::Archive(Box::new(
            ArchiveJob {
                job: job_id.to_string(),
                dir,
                captures,
                info,
            },
        )))));
    }

    /// The archive is written and synced: Done is committed, then acknowledged. A failed
    /// archive fails the job with the reason (never a silent Done).
    fn on_archived(
        &mut self,
        job_id: &str,
        result: Result<std::path::PathBuf, String>,
        now: Instant,
    ) {
        let Some(j) = self.jobs.get_mut(job_id) else {
            return;
        };
        if !j.archiving || terminal(j.record().stage) {
            return;
        }
        j.archiving = false;
        let dir = match result {
            Ok(dir) => dir,
            Err(e) => {
                let message = format!("archiving the dataset failed: {e}");
                return self.fail(job_id, ErrorKind::Internal, message);
            }
        };
        let execute_ms = j.plan_sent.map_or(0.0, |t| ms_between(t, now));
        let total_ms = ms_between(j.started, now);
        j.record_mut().times.execute_ms = execute_ms;
        j.record_mut().times.total_ms = total_ms;
        j.record_mut().stage = JobStage::Done;
        j.record_mut().dataset = Some(dir);
        let robot = j.record().robot.clone();
        let received: Vec<u32> = j.sequences.iter().copied().collect();
        if let Err(e) = self.store.put_record(&j.stored) {
            // Not durable: the job stays executing; the agent's next ExecutionDone retries.
            let Some(j) = self.jobs.get_mut(job_id) else {
                return;
            };
            j.record_mut().stage = JobStage::Executing;
            j.record_mut().dataset = None;
            return self.log_error(format!("{job_id}: committing Done: {e}"));
        }
        if let Some(j) = self.jobs.get_mut(job_id) {
            j.release();
        }
        self.latencies.record("execute", execute_ms);
        self.latencies.record("job", total_ms);
        self.send(
            &robot,
            Message::JobStatus {
                job: job_id.to_string(),
                stage: JobStage::Done,
                received,
            },
        );
    }
}
