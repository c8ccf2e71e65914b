//! Remote generative workers: who is alive, how many slots each declared, what runs where
//! (with its progress), and one proxy request over a Zenoh query that stays alive while the
//! worker reports progress.
//!
//! A request ends with the worker's `ProxyReply` (checked: the job id, vertex and triangle
//! limits, finite coordinates, colours in [0, 1], every vertex within a few object sizes of
//! the localized centre), its `Error`, or a failure the server acts on: the worker's token
//! disappeared (retry at once), no progress for the stall timeout, the overall timeout, or the
//! job was cancelled (the worker is told to kill its command).

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use nalgebra::Point3;
use protocol::messages::{self, Message};
pub use protocol::monitoring::{ProxyRetries, WorkerEntry, WorkerJob};
use protocol::Mesh;
use serde::{Deserialize, Serialize};
use zenoh::Wait;

/// A request's stop reason, set by the event loop: none yet.
pub const RUNNING: u8 = 0;
/// The job was cancelled (or failed) on the server.
pub const CANCELLED: u8 = 1;
/// The worker's liveliness token disappeared.
pub const LOST: u8 = 2;

struct Running {
    worker: String,
    robot: String,
    started: Instant,
    last: Instant,
    progress: f32,
    note: String,
    stop: Arc<AtomicU8>,
}

/// The live workers (by liveliness token), their slots and what runs on them.
#[derive(Default)]
pub struct Workers {
    live: BTreeMap<String, WorkerEntry>,
    running: BTreeMap<String, Running>,
}

impl Workers {
    /// A worker's token appeared.
    pub fn joined(&mut self, worker: &str) {
        self.live
            .entry(worker.to_string())
            .or_insert_with(|| WorkerEntry {
                worker: worker.to_string(),
                slots: 1,
                backend: None,
                in_flight: 0,
                succeeded: 0,
                failed: 0,
                lost: 0,
                stalled: 0,
                jobs: Vec::new(),
            });
    }

    /// A worker declared its slots and backend.
    pub fn set_info(&mut self, worker: &str, slots: usize, backend: String) {
        if let Some(w) = self.live.get_mut(worker) {
            w.slots = slots.max(1);
            w.backend = Some(backend);
        }
    }

    /// A worker's token disappeared: its requests are stopped as lost; returns their jobs.
    pub fn left(&mut self, worker: &str) -> Vec<String> {
        self.live.remove(worker);
        self.running
            .iter()
            .filter(|(_, r)| r.worker == worker)
            .map(|(job, r)| {
                r.stop.store(LOST, Ordering::SeqCst);
                job.clone()
            })
            .collect()
    }

    /// Whether a live worker not in `exclude` exists (free or busy).
    pub fn any_besides(&self, exclude: &[String]) -> bool {
        self.live.keys().any(|w| !exclude.contains(w))
    }

    /// The least-loaded live worker with a free slot not in `exclude` (ties: by id), marked
    /// busy.
    pub fn take(&mut self, exclude: &[String]) -> Option<String> {
        let id = self
            .live
            .values()
            .filter(|w| !exclude.contains(&w.worker) && w.in_flight < w.slots)
            .min_by(|a, b| {
                let load = |w: &WorkerEntry| w.in_flight as f64 / w.slots as f64;
                load(a).total_cmp(&load(b))
            })?
            .worker
            .clone();
        if let Some(w) = self.live.get_mut(&id) {
            w.in_flight += 1;
        }
        Some(id)
    }

    /// A request of `job` (of `robot`) goes to `worker`; returns its stop flag.
    pub fn start(&mut self, job: &str, robot: &str, worker: &str) -> Arc<AtomicU8> {
        let stop = Arc::new(AtomicU8::new(RUNNING));
        let now = Instant::now();
        self.running.insert(
            job.to_string(),
            Running {
                worker: worker.to_string(),
                robot: robot.to_string(),
                started: now,
                last: now,
                progress: 0.0,
                note: "sent".into(),
                stop: stop.clone(),
            },
        );
        stop
    }

    /// A progress report of `job`.
    pub fn progress(&mut self, job: &str, progress: f32, note: String) {
        if let Some(r) = self.running.get_mut(job) {
            r.progress = progress;
            r.note = note;
            r.last = Instant::now();
        }
    }

    /// The worker running `job` and its stop flag, if any.
    pub fn running(&self, job: &str) -> Option<(String, Arc<AtomicU8>)> {
        self.running
            .get(job)
            .map(|r| (r.worker.clone(), r.stop.clone()))
    }

    /// A request of `job` to `worker` ended (`failure`: none when it brought a mesh).
    pub fn done(&mut self, worker: &str, job: &str, failure: Option<FailureKind>) {
        self.running.remove(job);
        if let Some(w) = self.live.get_mut(worker) {
            w.in_flight = w.in_flight.saturating_sub(1);
            match failure {
                None => w.succeeded += 1,
                // The server's own decision, not the worker's failure.
                Some(FailureKind::Cancelled) => {}
                Some(kind) => {
                    w.failed += 1;
                    w.lost += usize::from(kind == FailureKind::Lost);
                    w.stalled += usize::from(kind == FailureKind::Stalled);
                }
            }
        }
    }

    /// Slots of all live workers.
    pub fn total_slots(&self) -> usize {
        self.live.values().map(|w| w.slots).sum()
    }

    /// Snapshot for monitoring.
    pub fn entries(&self) -> Vec<WorkerEntry> {
        let now = Instant::now();
        self.live
            .values()
            .map(|w| {
                let mut w = w.clone();
                w.jobs = self
                    .running
                    .iter()
                    .filter(|(_, r)| r.worker == w.worker)
                    .map(|(job, r)| WorkerJob {
                        job: job.clone(),
                        robot: r.robot.clone(),
                        progress: r.progress,
                        note: r.note.clone(),
                        running_s: (now - r.started).as_secs_f64(),
                        since_report_s: (now - r.last).as_secs_f64(),
                    })
                    .collect();
                w
            })
            .collect()
    }
}

/// Why a proxy request brought no mesh.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FailureKind {
    /// The worker's token disappeared, or its queryable went away without a reply.
    Lost,
    /// No progress report for the stall timeout.
    Stalled,
    /// The overall timeout.
    TimedOut,
    /// The worker (or the built-in backend) answered an error.
    Failed,
    /// The reply failed the server's checks.
    Invalid,
    /// The job was cancelled on the server.
    Cancelled,
}

/// A failed proxy request.
#[derive(Clone, Debug, PartialEq)]
pub struct ProxyFailure {
    /// Why.
    pub kind: FailureKind,
    /// The details (for the job record).
    pub message: String,
}

impl ProxyFailure {
    fn new(kind: FailureKind, message: String) -> Self {
        Self { kind, message }
    }
}

/// A proxy mesh and its registration IoU (when the worker measured it).
#[derive(Clone, Debug)]
pub struct ProxyBuilt {
    /// The mesh, world frame.
    pub mesh: Mesh,
    /// Mean silhouette IoU against the reference masks.
    pub iou: Option<f32>,
}

/// What the server accepts from a worker.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplyLimits {
    /// Most vertices.
    pub max_vertices: usize,
    /// Most triangles.
    pub max_triangles: usize,
    /// Every vertex within this many object sizes of the localized centre.
    pub max_distance_sizes: f64,
}

impl Default for ReplyLimits {
    fn default() -> Self {
        Self {
            max_vertices: 2_000_000,
            max_triangles: 4_000_000,
            max_distance_sizes: 4.0,
        }
    }
}

/// The server's checks of a `ProxyReply` (beyond what decoding validates).
pub fn check_reply(
    expected_job: &str,
    message: Message,
    center: &Point3<f64>,
    size: f64,
    limits: &ReplyLimits,
) -> Result<ProxyBuilt, String> {
    let Message::ProxyReply {
        job,
        positions,
        triangles,
        colors,
        iou,
    } = message
    else {
        return Err("not a proxy reply".into());
    };
    if job != expected_job {
        return Err(format!("a reply for job {job}, not {expected_job}"));
    }
    if positions.len() > limits.max_vertices || triangles.len() > limits.max_triangles {
        return Err(format!(
            "{} vertices / {} triangles exceed the limits ({} / {})",
            positions.len(),
            triangles.len(),
            limits.max_vertices,
            limits.max_triangles
        ));
    }
    if triangles.is_empty() {
        return Err("a mesh without triangles".into());
    }
    if positions.iter().flatten().any(|v| !v.is_finite()) {
        return Err("non-finite vertex coordinates".into());
    }
    if !protocol::mesh::colors_in_unit_range(&colors) {
        return Err("vertex colours outside [0, 1]".into());
    }
    let reach = limits.max_distance_sizes * size;
    let far = positions
        .iter()
        .map(|p| (Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])) - center).norm())
        .fold(0.0, f64::max);
    if far.is_nan() || far > reach {
        return Err(format!(
            "a vertex lies {far:.3} m from the localized centre (limit {reach:.3} m = {} sizes)",
            limits.max_distance_sizes
        ));
    }
    let mesh = messages::proxy_mesh(&positions, &triangles, &colors);
    mesh.validate().map_err(|e| e.to_string())?;
    Ok(ProxyBuilt { mesh, iou })
}

/// One proxy request to a worker.
pub struct ProxyCall<'a> {
    /// The server's session.
    pub session: &'a zenoh::Session,
    /// Worker id.
    pub worker: &'a str,
    /// Job id.
    pub job: &'a str,
    /// The encoded `ProxyRequest`.
    pub request: Vec<u8>,
    /// Longest time for the whole request.
    pub timeout: Duration,
    /// Longest time without a progress report.
    pub stall_timeout: Duration,
    /// Set by the event loop to stop waiting ([`CANCELLED`], [`LOST`]).
    pub stop: &'a AtomicU8,
    /// The localized centre and size (for the reply's checks).
    pub center: Point3<f64>,
    /// The localized size.
    pub size: f64,
    /// What the server accepts.
    pub limits: ReplyLimits,
}

/// Sends the request to the worker's queryable and waits for its `ProxyReply`, passing each
/// `ProxyProgress` to `on_progress`. Blocking: run it off the event loop.
pub fn request_proxy(
    call: ProxyCall<'_>,
    on_progress: &dyn Fn(f32, String),
) -> Result<ProxyBuilt, ProxyFailure> {
    use FailureKind::*;
    let worker = call.worker;
    let key = protocol::keys::worker_proxy(worker)
        .map_err(|e| ProxyFailure::new(Failed, e.to_string()))?;
    // No consolidation: every progress reply is delivered as it arrives.
    let replies = call
        .session
        .get(key)
        .payload(call.request)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(call.timeout)
        .wait()
        .map_err(|e| ProxyFailure::new(Failed, format!("query to {worker}: {e}")))?;
    let started = Instant::now();
    let mut last = started;
    loop {
        match call.stop.load(Ordering::SeqCst) {
            CANCELLED => return Err(ProxyFailure::new(Cancelled, "cancelled".into())),
            LOST => {
                let m = format!("{worker}'s liveliness token disappeared");
                return Err(ProxyFailure::new(Lost, m));
            }
            _ => {}
        }
        if started.elapsed() >= call.timeout {
            let m = format!("no reply from {worker} within {:?}", call.timeout);
            return Err(ProxyFailure::new(TimedOut, m));
        }
        if last.elapsed() >= call.stall_timeout {
            let m = format!("no progress from {worker} for {:?}", call.stall_timeout);
            return Err(ProxyFailure::new(Stalled, m));
        }
        let reply = match replies.recv_timeout(Duration::from_millis(100)) {
            Ok(Some(r)) => r,
            Ok(None) => continue,
            // The query is finalised without a final reply: the worker's queryable is gone.
            Err(_) => {
                let m = format!("{worker} went away without a reply");
                return Err(ProxyFailure::new(Lost, m));
            }
        };
        last = Instant::now();
        let sample = reply.result().map_err(|e| {
            let m = format!(
                "{worker} replied with an error: {}",
                String::from_utf8_lossy(&e.payload().to_bytes())
            );
            ProxyFailure::new(Failed, m)
        })?;
        match messages::decode(&sample.payload().to_bytes()) {
            Ok(Message::ProxyProgress {
                job,
                progress,
                note,
            }) => {
                if job != call.job {
                    let m = format!("{worker} reported progress of {job}, not {}", call.job);
                    return Err(ProxyFailure::new(Invalid, m));
                }
                on_progress(progress, note);
            }
            Ok(m @ Message::ProxyReply { .. }) => {
                return check_reply(call.job, m, &call.center, call.size, &call.limits)
                    .map_err(|e| ProxyFailure::new(Invalid, format!("{worker}'s reply: {e}")));
            }
            Ok(Message::Error { message, .. }) => {
                return Err(ProxyFailure::new(Failed, format!("{worker}: {message}")))
            }
            Ok(_) => {
                let m = format!("{worker} replied with an unexpected message");
                return Err(ProxyFailure::new(Invalid, m));
            }
            Err(e) => return Err(ProxyFailure::new(Invalid, format!("{worker}'s reply: {e}"))),
        }
    }
}

/// Asks a worker for its `WorkerInfo` (slots, backend). Blocking.
pub fn query_info(session: &zenoh::Session, worker: &str) -> Option<(usize, String)> {
    let key = protocol::keys::worker_info(worker).ok()?;
    let replies = session
        .get(key)
        .timeout(Duration::from_secs(5))
        .wait()
        .ok()?;
    while let Ok(reply) = replies.recv() {
        let Ok(sample) = reply.result() else { continue };
        if let Ok(Message::WorkerInfo {
            worker: w,
            slots,
            backend,
        }) = messages::decode(&sample.payload().to_bytes())
        {
            if w == worker {
                return Some((slots as usize, backend));
            }
        }
    }
    None
}

/// Tells a worker to stop a job (its command is killed). Blocking; waits for the echo.
pub fn send_cancel(
    session: &zenoh::Session,
    worker: &str,
    job: &str,
    reason: &str,
    patience: Duration,
) -> bool {
    let Ok(key) = protocol::keys::worker_cancel(worker) else {
        return false;
    };
    let Ok(bytes) = messages::encode(&Message::ProxyCancel {
        job: job.into(),
        reason: reason.into(),
    }) else {
        return false;
    };
    let Ok(replies) = session.get(key).payload(bytes).timeout(patience).wait() else {
        return false;
    };
    std::iter::from_fn(|| replies.recv().ok()).any(|r| r.result().is_ok())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn least_loaded_worker_with_a_free_slot_not_excluded() {
        let mut w = Workers::default();
        assert_eq!(w.take(&[]), None);
        w.joined("b");
        w.joined("a");
        assert_eq!(w.take(&[]).as_deref(), Some("a"));
        assert_eq!(w.take(&[]).as_deref(), Some("b"));
        // One slot each, both busy.
        assert_eq!(w.take(&[]), None);
        assert!(w.any_besides(&["a".into()]));
        w.set_info("b", 3, "exec".into());
        assert_eq!(w.take(&["a".into()]).as_deref(), Some("b"));
        assert_eq!(w.entries()[1].slots, 3);
        w.done("a", "j1", None);
        assert_eq!(w.take(&[]).as_deref(), Some("a"));
        let stop = w.start("j2", "r1", "a");
        assert_eq!(w.left("a"), vec!["j2".to_string()]);
        assert_eq!(stop.load(Ordering::SeqCst), LOST);
        assert_eq!(w.take(&["b".into()]), None);
        assert!(!w.any_besides(&["b".into()]));
        assert_eq!(w.entries().len(), 1);
        assert_eq!(w.total_slots(), 3);
    }

    #[test]
    fn replies_that_could_hurt_the_server_are_refused() {
        let good = || Message::ProxyReply {
            job: "j1".into(),
            positions: vec![[0.5, 0.0, 0.1], [0.55, 0.0, 0.1], [0.5, 0.05, 0.1]],
            triangles: vec![[0, 1, 2]],
            colors: vec![[0.5; 3]; 3],
            iou: Some(0.9),
        };
        let c = Point3::new(0.5, 0.0, 0.1);
        let limits = ReplyLimits::default();
        let ok = check_reply("j1", good(), &c, 0.1, &limits).expect("accepted");
        assert_eq!(ok.iou, Some(0.9));
        let err =
            |m: Message, l: &ReplyLimits| check_reply("j1", m, &c, 0.1, l).expect_err("refused");
        let other = match good() {
            Message::ProxyReply {
                positions,
                triangles,
                colors,
                iou,
                ..
            } => Message::ProxyReply {
                job: "j2".into(),
                positions,
                triangles,
                colors,
                iou,
            },
            m => m,
        };
        assert!(check_reply("j1", other, &c, 0.1, &limits)
            .expect_err("another job's reply")
            .contains("j2"));
        let mut small = limits;
        small.max_vertices = 2;
        assert!(err(good(), &small).contains("exceed"));
        type Edit = dyn Fn(&mut Vec<[f32; 3]>, &mut Vec<[f32; 3]>);
        let mutate = |f: &Edit| {
            let Message::ProxyReply {
                job,
                mut positions,
                triangles,
                mut colors,
                iou,
            } = good()
            else {
                unreachable!()
            };
            f(&mut positions, &mut colors);
            Message::ProxyReply {
                job,
                positions,
                triangles,
                colors,
                iou,
            }
        };
        let far = mutate(&|p, _| p[0] = [5.0, 0.0, 0.0]);
        assert!(err(far, &limits).contains("from the localized centre"));
        let nan = mutate(&|p, _| p[1][2] = f32::NAN);
        assert!(err(nan, &limits).contains("non-finite"));
        let bright = mutate(&|_, c| c[2] = [1.5, 0.0, 0.0]);
        assert!(err(bright, &limits).contains("colours"));
    }
}
