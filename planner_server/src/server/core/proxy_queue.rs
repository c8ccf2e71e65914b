//! The proxy stage of the server's event loop: one FIFO queue across robots, dispatched to the
//! least-loaded live worker with a free slot (each worker keeps at most the slots it
//! declared), retried on another worker after a failure (at once when the worker's token
//! disappears), built locally with the `hull` backend (at most `gpu_slots` at once) when no
//! worker is left to try. Progress reports keep a request alive; the job record collects the
//! reason of every failed attempt.

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use protocol::messages::{self, ErrorKind, JobStage, Message};
pub use protocol::monitoring::QueuedProxy;
use protocol::Mesh;

use super::{Core, Effect, RemoteProxy, Work};
use crate::server::workers::{self, FailureKind, ProxyBuilt, ProxyFailure};

impl Core {
    /// Starts proxy builds while there is capacity: each queued job, in order, goes to the
    /// least-loaded live worker with a free slot that it has not failed on yet; a job with no
    /// such worker alive (or out of attempts) is built locally while a local slot is free.
    pub(crate) fn dispatch_proxies(&mut self, _now: Instant) {
        let mut i = 0;
        while i < self.proxy_queue.len() {
            let job_id = self.proxy_queue[i].clone();
            let usable = self
                .jobs
                .get(&job_id)
                .is_some_and(|j| j.record().stage == JobStage::Proxy && j.localization.is_some());
            if !usable {
                self.proxy_queue.remove(i);
                continue;
            }
            let Some(job) = self.jobs.get(&job_id) else {
                self.proxy_queue.remove(i);
                continue;
            };
            let tried = job.proxy_failed_workers.clone();
            let remote =
                tried.len() < self.config.worker_attempts && self.workers.any_besides(&tried);
            if remote {
                match self.workers.take(&tried) {
                    Some(worker) => {
                        self.proxy_queue.remove(i);
                        self.start_remote(&job_id, worker);
                    }
                    // Every worker it may use is full: it keeps its place.
                    None => i += 1,
                }
            } else if self.hull_in_flight < self.config.gpu_slots {
                self.proxy_queue.remove(i);
                self.start_hull(&job_id);
            } else {
                i += 1;
            }
        }
    }

    fn start_remote(&mut self, job_id: &str, worker: String) {
        let Some(job) = self.jobs.get(job_id) else {
            return;
        };
        let Some(loc) = job.localization.clone() else {
            return;
        };
        let robot = job.record().robot.clone();
        let request = Message::ProxyRequest {
            job: job_id.to_string(),
            robot: robot.clone(),
            center: loc.center.coords.into(),
            size: loc.size,
            references: job.references.clone(),
        };
        let bytes = match messages::encode(&request) {
            Ok(b) => b,
            Err(e) => {
                self.workers
                    .done(&worker, job_id, Some(FailureKind::Failed));
                return self.fail(job_id, ErrorKind::Internal, format!("proxy request: {e}"));
            }
        };
        let stop = self.workers.start(job_id, &robot, &worker);
        self.proxy_in_flight += 1;
        tracing::info!("{job_id}: proxy on worker {worker}");
        self.effect(Effect::RequestProxy(Box::new(RemoteProxy {
            worker,
            job: job_id.to_string(),
            request: bytes,
            stop,
            center: loc.center,
            size: loc.size,
            limits: self.config.proxy_limits,
            timeout: Duration::from_millis(self.config.worker_timeout_ms),
            stall_timeout: Duration::from_millis(self.config.worker_stall_timeout_ms),
        })));
    }

    fn start_hull(&mut self, job_id: &str) {
        let Some(job) = self.jobs.get(job_id) else {
            return;
        };
        let Some(loc) = job.localization.clone() else {
            return;
        };
        self.proxy_in_flight += 1;
        self.hull_in_flight += 1;
        let work = Work::Hull {
            job: job_id.to_string(),
            carving: job.carving.clone(),
            references: job.references.clone(),
            localization: loc,
        };
        self.effect(Effect::Work(Box::new(work)));
    }

    /// A proxy build ended: returns the mesh to plan on, or `None` after arranging a retry,
    /// a fallback or the job's failure (and dispatching the queue).
    pub(crate) fn on_proxied(
        &mut self,
        job: &str,
        worker: Option<String>,
        result: Result<ProxyBuilt, ProxyFailure>,
        ms: f64,
        now: Instant,
    ) -> Option<Mesh> {
        self.proxy_in_flight = self.proxy_in_flight.saturating_sub(1);
        match &worker {
            Some(w) => {
                let failure = result.as_ref().err().map(|f| f.kind);
                // A worker that is alive but late or wrong still runs the command: stop it.
                if let Some(
                    kind @ (FailureKind::Stalled | FailureKind::TimedOut | FailureKind::Invalid),
                ) = failure
                {
                    self.tell_worker_to_cancel(w, job, &format!("{kind:?}"));
                }
                self.workers.done(w, job, failure);
                let r = &mut self.proxy_retries;
                match failure {
                    Some(FailureKind::Lost) => r.lost += 1,
                    Some(FailureKind::Stalled) => r.stalled += 1,
                    Some(FailureKind::TimedOut) => r.timed_out += 1,
                    Some(FailureKind::Failed) => r.failed += 1,
                    Some(FailureKind::Invalid) => r.invalid += 1,
                    Some(FailureKind::Cancelled) | None => {}
                }
            }
            None => self.hull_in_flight = self.hull_in_flight.saturating_sub(1),
        }
        let in_stage = self
            .jobs
            .get(job)
            .is_some_and(|j| j.record().stage == JobStage::Proxy);
        if !in_stage {
            self.dispatch_proxies(now);
            return None;
        }
        let j = self.jobs.get_mut(job)?;
        match (result, worker) {
            (Ok(built), worker) => {
                let backend = match (worker, j.proxy_note.take()) {
                    (Some(w), _) => format!("worker:{w}"),
                    (None, Some(note)) => format!("hull (fallback: {note})"),
                    (None, None) => "hull".into(),
                };
                j.record_mut().proxy_backend = Some(backend);
                j.record_mut().proxy_iou = built.iou.map(f64::from);
                j.record_mut().times.proxy_ms = ms;
                self.latencies.record("proxy", ms);
                j.last_progress = now;
                Some(built.mesh)
            }
            (Err(e), Some(w)) => {
                // Retry on another worker, or locally; ahead of jobs that wait.
                j.proxy_failed_workers.push(w.clone());
                j.proxy_note = Some(format!("{w}: {}", e.message));
                j.record_mut()
                    .proxy_attempts
                    .push(format!("{w}: {:?}: {}", e.kind, e.message));
                self.log_error(format!("{job}: proxy on {w} failed: {}", e.message));
                self.persist(job);
                self.proxy_queue.push_front(job.to_string());
                self.dispatch_proxies(now);
                None
            }
            (Err(e), None) => {
                self.fail(job, ErrorKind::Proxy, e.message);
                self.dispatch_proxies(now);
                None
            }
        }
    }

    /// A worker's token appeared: it serves with one slot until its info says more.
    pub(crate) fn on_worker_joined(&mut self, worker: &str, now: Instant) {
        tracing::info!("generative worker {worker} joined");
        self.workers.joined(worker);
        self.effect(Effect::QueryWorkerInfo {
            worker: worker.to_string(),
        });
        self.dispatch_proxies(now);
    }

    /// A worker declared its slots.
    pub(crate) fn on_worker_info(
        &mut self,
        worker: &str,
        slots: usize,
        backend: String,
        now: Instant,
    ) {
        tracing::info!("generative worker {worker}: {slots} slot(s), backend {backend}");
        self.workers.set_info(worker, slots, backend);
        self.dispatch_proxies(now);
    }

    /// A worker's token disappeared: its requests end now (and are retried elsewhere).
    pub(crate) fn on_worker_left(&mut self, worker: &str) {
        tracing::info!("generative worker {worker} left");
        for job in self.workers.left(worker) {
            tracing::info!("{job}: its worker {worker} is gone; retrying");
        }
    }

    /// The job's proxy request (if one runs on a worker) is abandoned and the worker told to
    /// kill its command.
    pub(crate) fn stop_proxy(&mut self, job: &str, reason: &str) {
        let Some((worker, stop)) = self.workers.running(job) else {
            return;
        };
        stop.store(workers::CANCELLED, Ordering::SeqCst);
        self.tell_worker_to_cancel(&worker, job, reason);
    }

    /// Tells a worker to kill its command for a job (the edge waits for its echo).
    fn tell_worker_to_cancel(&mut self, worker: &str, job: &str, reason: &str) {
        self.effect(Effect::CancelOnWorker {
            worker: worker.to_string(),
            job: job.to_string(),
            reason: reason.to_string(),
        });
    }

    /// The proxy queue for monitoring.
    pub(crate) fn proxy_queue_entries(&self) -> Vec<QueuedProxy> {
        self.proxy_queue
            .iter()
            .enumerate()
            .filter_map(|(position, job)| {
                self.jobs.get(job).map(|j| QueuedProxy {
                    position,
                    job: job.clone(),
                    robot: j.record().robot.clone(),
                    tried: j.proxy_failed_workers.clone(),
                })
            })
            .collect()
    }
}
