//! One job as the server core holds it, and the pure functions that build one: from a new
//! hello, from the store after a restart, or from a robot's journal after a handover.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use std::time::Instant;

use nalgebra::{Isometry3, Point3};
use protocol::messages::{self, JobStage, Message, PosedCapture, WirePose};
use protocol::monitoring::JobRecord;
use protocol::Camera;

use crate::localization::{localize, CarvingConfig, CarvingRegion, Localization, Silhouette};
use crate::plan::PlanConfig;
use crate::proxy::PosedImage;
use crate::server::store::{self, LoadedJob, StoredCapture, StoredRecord};
use crate::view_space::ViewSpace;

/// Whether a stage is final.
pub fn terminal(stage: JobStage) -> bool {
    matches!(
        stage,
        JobStage::Done | JobStage::Failed | JobStage::Cancelled | JobStage::HandedOver
    )
}

/// A job's state in the core.
pub struct Job {
    pub(crate) stored: StoredRecord,
    pub(crate) region: CarvingRegion,
    pub(crate) allowed: Vec<bool>,
    pub(crate) reference_views: Vec<u32>,
    pub(crate) carving: Vec<Silhouette>,
    pub(crate) references: Vec<PosedCapture>,
    pub(crate) localization: Option<Arc<Localization>>,
    pub(crate) candidates: Vec<Isometry3<f64>>,
    /// The plan as sent (path, poses, cost).
    pub(crate) plan: Option<(Vec<u32>, Vec<WirePose>, f64)>,
    /// The plan's revision (0: the first plan; each re-plan after failed views adds one).
    pub(crate) revision: u32,
    /// A re-plan being solved: the views of the path attempted when it was asked for.
    pub(crate) replanning: Option<u32>,
    /// The proxy the plan was made on, kept while the job executes for re-plans (a job
    /// recovered from the store or adopted in a handover has none: its re-plans keep the path).
    pub(crate) proxy: Option<Arc<protocol::Mesh>>,
    pub(crate) captures: BTreeMap<u32, StoredCapture>,
    /// Sequences of the stored captures (kept after `captures` is released).
    pub(crate) sequences: BTreeSet<u32>,
    /// When this process started the job (or recovered it).
    pub(crate) started: Instant,
    /// The last time the job moved on (a stage change, a stored capture, a worker's progress):
    /// the stall timeout counts from here.
    pub(crate) last_progress: Instant,
    pub(crate) plan_sent: Option<Instant>,
    pub(crate) proxy_failed_workers: Vec<String>,
    pub(crate) proxy_note: Option<String>,
    /// Recovered from the store and not yet rejoined by its robot.
    pub(crate) awaiting_robot: bool,
    /// Cancelled because its robot did not come back after a restart (it may have moved the
    /// job to a server this one had not rejoined yet: a peer that joins is asked).
    pub(crate) cancelled_on_recovery: bool,
    /// The archive is being written (the job becomes Done once it is durable).
    pub(crate) archiving: bool,
    /// When the sweep first saw the job finished (its retention counts from here).
    pub(crate) finished_at: Option<Instant>,
    /// Uploads being decoded and checked (stored once they pass).
    pub(crate) checking: BTreeSet<u32>,
    /// An `ExecutionDone` that arrived while uploads were being checked.
    pub(crate) done_request: Option<(u32, Vec<u32>)>,
    /// Set when the job ends: work still running for it stops at its next check.
    pub(crate) abandoned: Arc<std::sync::atomic::AtomicBool>,
}

impl Job {
    /// What monitoring shows.
    pub fn record(&self) -> &JobRecord {
        &self.stored.record
    }
    pub(crate) fn record_mut(&mut self) -> &mut JobRecord {
        &mut self.stored.record
    }

    /// Back to the view space: what the agent measured and was sent over another server's
    /// candidates (reachability, references, plan, captures) no longer applies.
    pub(crate) fn start_over_from_view_space(&mut self, why: &str) {
        self.allowed = Vec::new();
        self.reference_views = Vec::new();
        self.references = Vec::new();
        self.plan = None;
        self.revision = 0;
        self.replanning = None;
        self.proxy = None;
        self.plan_sent = None;
        self.captures = BTreeMap::new();
        self.sequences = BTreeSet::new();
        let record = self.record_mut();
        record.stage = JobStage::Reference;
        record.planned_views = 0;
        record.captured = 0;
        record.references = 0;
        record.unreachable = Vec::new();
        let note = format!("re-planned here: {why}");
        record.handover = Some(match record.handover.take() {
            Some(h) => format!("{h}; {note}"),
            None => note,
        });
    }

    /// Drops what only an unfinished job needs (images, localization): a finished job lives on
    /// in the store and its dataset archive, so a long-running server's memory stays flat.
    pub(crate) fn release(&mut self) {
        self.abandoned
            .store(true, std::sync::atomic::Ordering::SeqCst);
        self.captures = BTreeMap::new();
        self.carving = Vec::new();
        self.references = Vec::new();
        self.localization = None;
        self.candidates = Vec::new();
        self.allowed = Vec::new();
        self.plan = None;
        self.proxy = None;
    }
}

/// A fresh job around a stored record.
pub fn new_job(stored: StoredRecord, region: CarvingRegion, now: Instant) -> Job {
    Job {
        stored,
        region,
        allowed: Vec::new(),
        reference_views: Vec::new(),
        carving: Vec::new(),
        references: Vec::new(),
        localization: None,
        candidates: Vec::new(),
        plan: None,
        revision: 0,
        replanning: None,
        proxy: None,
        captures: BTreeMap::new(),
        sequences: BTreeSet::new(),
        started: now,
        last_progress: now,
        plan_sent: None,
        proxy_failed_workers: Vec::new(),
        proxy_note: None,
        awaiting_robot: false,
        cancelled_on_recovery: false,
        archiving: false,
        finished_at: None,
        checking: BTreeSet::new(),
        done_request: None,
        abandoned: Arc::default(),
    }
}

/// A capture as the pipeline takes it (decoded image, and mask if any: a reference capture
/// may come without one, a carving capture may not, see [`silhouettes`]).
pub fn capture_to_posed(c: &PosedCapture) -> Result<PosedImage, String> {
    let world_from_camera = c
        .world_from_camera
        .isometry()
        .ok_or("invalid capture pose")?;
    let image = c.image.to_rgb()?;
    let mask = c.mask.as_ref().map(|m| m.to_mask()).transpose()?;
    Ok(PosedImage {
        camera: Camera {
            intrinsics: c.intrinsics,
            world_from_camera,
        },
        image,
        mask,
    })
}

/// The carving silhouettes of some captures (each needs its mask: carving is where the
/// object's place comes from).
pub fn silhouettes(captures: &[PosedCapture]) -> Result<Vec<Silhouette>, String> {
    captures
        .iter()
        .map(|c| {
            let p = capture_to_posed(c)?;
            Ok(Silhouette {
                camera: p.camera,
                mask: p
                    .mask
                    .ok_or("carving capture without a mask (segment the image first)")?,
            })
        })
        .collect()
}

/// Localization and the view space around it.
pub fn localize_job(
    carving: &[Silhouette],
    region: &CarvingRegion,
    plan: &PlanConfig,
) -> Result<Box<(Localization, ViewSpace)>, String> {
    let loc = localize(carving, region, &CarvingConfig::default()).map_err(|e| e.to_string())?;
    let vs = ViewSpace::hemisphere(loc.center, plan.radius_factor * loc.size, plan.views)
        .map_err(|e| e.to_string())?;
    Ok(Box::new((loc, vs)))
}

/// Rebuilds one stored job: its inputs decoded, localization recomputed where later stages need
/// it; returns a problem when the stored data cannot be used.
pub fn recover_job(
    loaded: LoadedJob,
    region: Option<CarvingRegion>,
    plan: &PlanConfig,
    now: Instant,
) -> (Job, Option<String>) {
    let region = region.unwrap_or(CarvingRegion {
        min: Point3::origin(),
        max: Point3::new(1.0, 1.0, 1.0),
    });
    let mut job = new_job(loaded.record, region, now);
    job.captures = loaded.captures.into_iter().collect();
    job.sequences = loaded.sequences.into_iter().collect();
    job.stored.record.captured = job.sequences.len();
    if terminal(job.record().stage) {
        return (job, None);
    }
    job.awaiting_robot = true;
    for (name, bytes) in &loaded.inputs {
        let message = match messages::decode(bytes) {
            Ok(m) => m,
            Err(e) => return (job, Some(format!("stored {name}: {e}"))),
        };
        match message {
            Message::CarvingCapture { captures, .. } => match silhouettes(&captures) {
                Ok(s) => job.carving = s,
                Err(e) => return (job, Some(format!("stored carving: {e}"))),
            },
            Message::Reachability {
                reachable,
                reference_views,
                captures,
                ..
            } => {
                let mut allowed = reachable;
                for &v in &reference_views {
                    if let Some(a) = allowed.get_mut(v as usize) {
                        *a = true;
                    }
                }
                job.allowed = allowed;
                job.reference_views = reference_views;
                job.stored.record.references = captures.len();
                job.references = captures;
            }
            Message::Plan {
                path,
                poses,
                movement_cost,
                ..
            } => job.plan = Some((path, poses, movement_cost)),
            Message::Replanned {
                path,
                poses,
                movement_cost,
                revision,
                ..
            } => {
                job.plan = Some((path, poses, movement_cost));
                job.revision = revision;
            }
            _ => return (job, Some(format!("stored {name} is not an input"))),
        }
    }
    if job.carving.is_empty() {
        // Still waiting for the carving captures: the agent re-sends them when it resumes.
        job.stored.record.stage = JobStage::Localize;
        return (job, None);
    }
    match localize_job(&job.carving, &region, plan) {
        Ok(boxed) => {
            let (loc, vs) = *boxed;
            job.candidates = vs.views.iter().map(|v| v.world_from_camera).collect();
            job.localization = Some(Arc::new(loc));
        }
        Err(e) => return (job, Some(format!("localization: {e}"))),
    }
    let stage = job.record().stage;
    job.stored.record.stage = match stage {
        JobStage::Localize | JobStage::Reference => JobStage::Reference,
        JobStage::Executing if job.plan.is_some() => JobStage::Executing,
        _ if !job.references.is_empty() || !job.reference_views.is_empty() => JobStage::Proxy,
        _ => JobStage::Reference,
    };
    if job.record().stage == JobStage::Executing {
        job.plan_sent = Some(now);
    }
    (job, None)
}

/// What an agent hands over with a job (see [`Message::Handover`]).
pub struct Journal {
    pub(crate) carving: Vec<PosedCapture>,
    pub(crate) reachability: Option<messages::HandedReachability>,
    pub(crate) plan: Option<messages::HandedPlan>,
}

impl Journal {
    /// The stage the job is in, and its inputs as the store keeps them (encoded messages).
    pub fn inputs(self, job: &str) -> Result<(JobStage, store::Inputs), String> {
        let stage = if self.plan.is_some() {
            JobStage::Executing
        } else if self.reachability.is_some() {
            JobStage::Proxy
        } else {
            JobStage::Localize
        };
        let mut inputs = Vec::new();
        let mut add = |name: &str, m: Message| -> Result<(), String> {
            inputs.push((
                name.to_string(),
                messages::encode(&m).map_err(|e| e.to_string())?,
            ));
            Ok(())
        };
        if !self.carving.is_empty() {
            let captures = self.carving;
            add(
                "carving",
                Message::CarvingCapture {
                    job: job.into(),
                    captures,
                },
            )?;
        }
        if let Some(r) = self.reachability {
            add(
                "reachability",
                Message::Reachability {
                    job: job.into(),
                    reachable: r.reachable,
                    reference_views: r.reference_views,
                    captures: r.captures,
                },
            )?;
        }
        if let Some(p) = self.plan {
            add(
                "plan",
                Message::Plan {
                    job: job.into(),
                    path: p.path,
                    poses: p.poses,
                    movement_cost: p.movement_cost,
                },
            )?;
        }
        Ok((stage, inputs))
    }
}

/// How far a reference capture may sit from its candidate pose and still be a capture of it
/// (the arm's accuracy, well below the spacing of candidates).
const REFERENCE_POSE_TOLERANCE_M: f64 = 0.01;
const REFERENCE_TURN_TOLERANCE_RAD: f64 = 0.05;

/// Whether a handed-over job's reachability and plan are over this server's candidates: they
/// are not when the server that made them has other planning settings (view count, radius,
/// carving region). Returns what differs.
pub fn check_handed_view_space(job: &Job) -> Option<String> {
    if job.plan.is_some() {
        return check_handed_plan(job);
    }
    if job.allowed.is_empty() && job.reference_views.is_empty() {
        return None;
    }
    reachability_mismatch(
        &job.candidates,
        job.allowed.len(),
        &job.reference_views,
        &job.references,
    )
}

/// Whether a reachability (its flag count, reference views and their captures) was measured
/// over these candidates.
pub fn reachability_mismatch(
    candidates: &[Isometry3<f64>],
    flags: usize,
    reference_views: &[u32],
    references: &[PosedCapture],
) -> Option<String> {
    if flags != candidates.len() {
        return Some(format!(
            "the reachability has {flags} flags for {} candidates here: the servers' planning \
             settings differ",
            candidates.len()
        ));
    }
    for (&view, capture) in reference_views.iter().zip(references) {
        let Some(candidate) = candidates.get(view as usize) else {
            return Some(format!("reference view {view} is not a candidate here"));
        };
        let Some(pose) = capture.world_from_camera.isometry() else {
            return Some(format!("reference view {view} has an invalid pose"));
        };
        let moved = (pose.translation.vector - candidate.translation.vector).norm();
        let turned = pose.rotation.angle_to(&candidate.rotation);
        if moved > REFERENCE_POSE_TOLERANCE_M || turned > REFERENCE_TURN_TOLERANCE_RAD {
            return Some(format!(
                "reference view {view} was taken {moved:.3} m, {turned:.3} rad from candidate \
                 {view} here: the servers' planning settings differ"
            ));
        }
    }
    None
}

/// Whether a handed-over plan is a plan of this job's candidates (same localization and view
/// space as the server that made it).
fn check_handed_plan(job: &Job) -> Option<String> {
    let (path, poses, _) = job.plan.as_ref()?;
    for (i, (&view, pose)) in path.iter().zip(poses).enumerate() {
        let Some(candidate) = job.candidates.get(view as usize) else {
            return Some(format!("plan view {view} is not a candidate"));
        };
        let Some(pose) = pose.isometry() else {
            return Some(format!("plan pose {i} is invalid"));
        };
        let moved = (pose.translation.vector - candidate.translation.vector).norm();
        let turned = pose.rotation.angle_to(&candidate.rotation);
        if moved > 1e-6 || turned > 1e-6 {
            return Some(format!(
                "plan pose {i} is not candidate {view} here ({moved:.2e} m, {turned:.2e} rad \
                 off): the servers' planning settings differ"
            ));
        }
    }
    None
}
