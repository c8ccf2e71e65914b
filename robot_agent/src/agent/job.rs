//! One job's steps: carving, reachability and references, execution, confirmation. The robot's
//! steps run on the calling thread (a driver may block on its hardware); every wait for the
//! server runs on the agent's tokio runtime ([`super::link`]).

use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use nalgebra::{Isometry3, Point3, Vector3};
use protocol::keys;
use protocol::messages::{
    self, ErrorKind, HandedPlan, JobStage, Message, RobotDescription, WirePose,
};
use tokio::runtime::Runtime;
use zenoh::Wait;

use super::link::{Link, ViewSpace, Waited};
use super::MotionRecord;
use super::{posed, reference_axes, zerr, AgentConfig, AgentError, AgentReport, AgentStatus};
use crate::collision::{CollisionChecker, Environment, SafetyVolume};
use crate::motion::MotionPlanner;
use crate::reachability::reachability;
use crate::reference_views::reference_views;
use crate::robot::{Capture, Robot};

/// What one pass from the view space to the server's acknowledgement produced.
struct Executed {
    path: Vec<u32>,
    movement_cost: f64,
    /// The reference captures, then the plan's.
    captures: Vec<Capture>,
    references: usize,
    unreachable: Vec<u32>,
    path_replans: u32,
    reuploads: usize,
    center: Point3<f64>,
    size: f64,
    axes: [Vector3<f64>; 3],
    planning_s: f64,
    execution_s: f64,
}

pub(super) fn run_job_inner(
    session: &zenoh::Session,
    config: &AgentConfig,
    robot: &mut dyn Robot,
    status: Arc<Mutex<AgentStatus>>,
) -> Result<AgentReport, AgentError> {
    let started = Instant::now();
    // One worker thread: zenoh's runtime refuses tokio's current-thread scheduler.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name(format!("agent-{}", config.robot))
        .enable_all()
        .build()
        .map_err(|e| AgentError::Zenoh(format!("the agent's runtime: {e}")))?;
    let cfg_err = |e: protocol::keys::InvalidId| AgentError::Config(e.to_string());
    let downlinks_key = keys::robot_downlinks(&config.robot).map_err(cfg_err)?;
    let alive_key = keys::agent_liveliness(&config.robot).map_err(cfg_err)?;
    let _token = session
        .liveliness()
        .declare_token(alive_key)
        .wait()
        .map_err(zerr)?;
    let arm = robot.arm().clone();
    let home = robot
        .joints()
        .map_err(|e| AgentError::Robot(e.to_string()))?;
    let intrinsics = robot
        .capture()
        .map_err(|e| AgentError::Robot(e.to_string()))?
        .camera
        .intrinsics;
    let description = RobotDescription {
        arm: arm.chain.name.clone(),
        dof: arm.dof() as u32,
        world_from_base: WirePose::from(&arm.world_from_base),
        intrinsics,
    };
    let mut link = Link {
        session,
        robot: config.robot.clone(),
        description: description.clone(),
        downlink: session
            .declare_subscriber(downlinks_key)
            .wait()
            .map_err(zerr)?,
        servers_alive: session
            .liveliness()
            .declare_subscriber(keys::all_servers_liveliness())
            .history(true)
            .wait()
            .map_err(zerr)?,
        live: BTreeSet::new(),
        server: None,
        lost_at: None,
        failover: config.failover_after,
        timeout: config.reply_timeout,
        resync: config.resync_interval,
        hello: Message::Hello {
            robot: config.robot.clone(),
            protocol_version: messages::PROTOCOL_VERSION,
            description,
            resume_job: None,
        },
        job: None,
        journal: Vec::new(),
        plan: None,
        view_space: None,
        joins: 0,
        last_probe: Instant::now(),
        last_heard: Instant::now(),
        retry_at: None,
        status,
        hook: config.on_progress.clone(),
        stop: config.stop.clone(),
        finishing: false,
    };
    link.update(|s| s.phase = "waiting for the server".into());
    rt.block_on(link.wait_for_server())?;
    link.update(|s| s.phase = "hello".into());
    rt.block_on(link.send(&link.hello))?;
    let hello_ack = rt.block_on(link.wait_for("hello ack", |m| match m {
        Message::HelloAck {
            job, carving_poses, ..
        } => Some((job, carving_poses)),
        _ => None,
    }))?;
    let Waited::Got((job, carving_poses)) = hello_ack else {
        return Err(AgentError::Config("a view space before the job".into()));
    };
    link.job = Some(job.clone());
    link.update(|s| {
        s.job = Some(job.clone());
        s.phase = "carving".into();
    });
    // The agent reads the downlink between steps; a cancel during a motion must reach the
    // driver at once (it cancels the goal in flight).
    let watched_job = job.clone();
    let stop = config.stop.clone();
    let _cancel_watch = session
        .declare_subscriber(keys::robot_downlinks(&config.robot).map_err(cfg_err)?)
        .callback(move |sample| {
            if let Ok(Message::Cancel { job, .. }) = messages::decode(&sample.payload().to_bytes())
            {
                if job == watched_job {
                    stop.cancel_motion();
                }
            }
        })
        .wait()
        .map_err(zerr)?;
    let fail = |link: &Link<'_>, e: AgentError| -> AgentError {
        let _ = rt.block_on(link.send(&Message::Error {
            job: Some(job.clone()),
            kind: ErrorKind::Execution,
            message: e.to_string(),
        }));
        e
    };

    // Carving: the object is not known yet; keep the arm out of the whole carving region by
    // treating the view targets' surroundings conservatively (table + region box below the
    // poses' common target).
    let carving_env = Environment {
        table: Some(config.cell.table),
        object: carving_keep_out(&carving_poses),
        fixtures: config.cell.fixtures.clone(),
    };
    let checker = CollisionChecker::new(arm.clone(), &carving_env)
        .map_err(|e| fail(&link, AgentError::Robot(e.to_string())))?;
    let planner = MotionPlanner::new(&checker, config.motion.clone(), None);
    let mut carving = Vec::new();
    let mut carving_captures = Vec::new();
    let mut motions = Vec::new();
    for pose in &carving_poses {
        let target = pose
            .isometry()
            .ok_or_else(|| fail(&link, AgentError::Config("bad carving pose".into())))?;
        let capture = move_and_capture(robot, config, &planner, &target, &mut motions)
            .map_err(|e| fail(&link, e))?
            .map_err(|failure| {
                fail(
                    &link,
                    AgentError::Robot(format!("a carving view failed: {failure}")),
                )
            })?;
        carving.push(posed(&capture));
        carving_captures.push(capture);
    }
    rt.block_on(link.send_journaled(Message::CarvingCapture {
        job: job.clone(),
        captures: carving,
    }))?;
    link.update(|s| s.phase = "waiting for the view space".into());

    let first = rt.block_on(link.wait_for("view space", |m| match m {
        Message::ViewSpace {
            center,
            size,
            candidates,
            reference_count,
            ..
        } => Some(ViewSpace {
            center: Point3::from(center),
            size,
            candidates,
            reference_count,
        }),
        _ => None,
    }))?;
    let mut view_space = match first {
        Waited::Got(v) | Waited::NewViewSpace(v) => v,
    };
    link.view_space = Some(view_space.clone());
    // A job whose server hands it on to one with other planning settings starts over here.
    let executed = loop {
        let pass = execute_view_space(
            &rt,
            &mut link,
            config,
            robot,
            &job,
            &view_space,
            &carving_captures,
            &home,
            &mut motions,
            started,
        );
        match pass {
            Ok(Waited::Got(executed)) => break executed,
            Ok(Waited::NewViewSpace(next)) => {
                link.start_over(next.clone());
                view_space = next;
            }
            Err(e) => {
                // The server's own errors and cancels need no answer.
                if !matches!(e, AgentError::Server { .. }) {
                    let _ = rt.block_on(link.send(&Message::Error {
                        job: Some(job.clone()),
                        kind: ErrorKind::Execution,
                        message: e.to_string(),
                    }));
                }
                return Err(e);
            }
        }
    };
    if let (Some(out), Some(first)) = (&config.out, executed.captures.first()) {
        let frames: Vec<protocol::dataset::DatasetFrame> = executed
            .captures
            .iter()
            .map(|c| protocol::dataset::DatasetFrame {
                image: c.image.clone(),
                mask: c.mask.clone(),
                world_from_camera: c.camera.world_from_camera,
            })
            .collect();
        let info = protocol::dataset::DatasetInfo {
            units: "m".into(),
            camera_convention:
                "transform_matrix = camera-to-world, OpenGL camera axes; not re-centred".into(),
            object_center: Some(executed.center.coords.into()),
            object_radius: Some(executed.size),
            source: format!("osvp agent {} job {job}", config.robot),
        };
        protocol::dataset::write_dataset(out, &first.camera.intrinsics, &frames, info, &|_| Ok(()))
            .map_err(|e| AgentError::Robot(e.to_string()))?;
    }
    let (resumes, handovers, replans) = link
        .status
        .lock()
        .map_or((0, 0, 0), |s| (s.resumes, s.handovers, s.replans));
    let server = link.server.clone().unwrap_or_default();
    Ok(AgentReport {
        robot: config.robot.clone(),
        job,
        planned: executed.path.len(),
        captured: executed.captures.len() - executed.references,
        references: executed.references,
        unreachable: executed.unreachable,
        movement_cost: executed.movement_cost,
        planning_s: executed.planning_s,
        execution_s: executed.execution_s,
        resumes,
        server,
        handovers,
        replans,
        path_replans: executed.path_replans,
        reuploads: executed.reuploads,
        motions,
        reference_axes: executed.axes.map(|a| [a.x, a.y, a.z]),
        captures: executed.captures,
    })
}

/// Reachability and references in `view_space`, the plan, its execution and the server's
/// acknowledgement of every capture; ends early with the next view space when the server
/// sends another one. Server errors and cancels are errors (the caller tells the server of
/// the agent's own).
#[allow(clippy::too_many_arguments)]
fn execute_view_space(
    rt: &Runtime,
    link: &mut Link<'_>,
    config: &AgentConfig,
    robot: &mut dyn Robot,
    job: &str,
    view_space: &ViewSpace,
    carving_captures: &[Capture],
    home: &[f64],
    motions: &mut Vec<MotionRecord>,
    started: Instant,
) -> Result<Waited<Executed>, AgentError> {
    link.update(|s| s.phase = "reachability and references".into());
    let arm = robot.arm().clone();
    let (center, size) = (view_space.center, view_space.size);
    let candidates: Vec<Isometry3<f64>> = view_space
        .candidates
        .iter()
        .filter_map(WirePose::isometry)
        .collect();
    let safety = size * config.safety_margin;
    let env = Environment {
        table: Some(config.cell.table),
        object: Some(SafetyVolume::Sphere {
            center,
            radius: safety,
        }),
        fixtures: config.cell.fixtures.clone(),
    };
    let checker = CollisionChecker::new(arm, &env).map_err(|e| AgentError::Robot(e.to_string()))?;
    let planner = MotionPlanner::new(&checker, config.motion.clone(), Some((center, safety)));
    let current = robot
        .joints()
        .map_err(|e| AgentError::Robot(e.to_string()))?;
    let reach = reachability(&checker, &candidates, &current, config.motion.margin);
    let mask = reach.mask();
    let directions: Vec<Vector3<f64>> = candidates
        .iter()
        .map(|p| Point3::from(p.translation.vector) - center)
        .collect();
    let axes = reference_axes(carving_captures, &center, size, config.cell.table.top_z);
    let mut refs = Vec::new();
    let mut ref_views = Vec::new();
    let mut ref_captures = Vec::new();
    let count = view_space.reference_count as usize;
    for index in reference_views(&directions, &mask, &axes, count) {
        if let Ok(capture) = move_and_capture(robot, config, &planner, &candidates[index], motions)?
        {
            refs.push(posed(&capture));
            ref_views.push(index as u32);
            ref_captures.push(capture);
        }
    }
    rt.block_on(link.send_journaled(Message::Reachability {
        job: job.to_string(),
        reachable: mask,
        reference_views: ref_views,
        captures: refs,
    }))?;
    link.update(|s| s.phase = "waiting for the plan".into());

    let plan = rt.block_on(link.wait_for("plan", |m| match m {
        Message::Plan {
            path,
            poses,
            movement_cost,
            ..
        } => Some((path, poses, movement_cost)),
        _ => None,
    }))?;
    let (mut path, mut poses, mut movement_cost) = match plan {
        Waited::Got(p) => p,
        Waited::NewViewSpace(v) => return Ok(Waited::NewViewSpace(v)),
    };
    link.plan = Some(HandedPlan {
        path: path.clone(),
        poses: poses.clone(),
        movement_cost,
    });
    let planning_s = started.elapsed().as_secs_f64();
    link.update(|s| {
        s.phase = "executing".into();
        s.total = path.len();
    });
    let t_exec = Instant::now();
    let mut captures = Vec::new();
    let mut uploads: BTreeMap<u32, Message> = BTreeMap::new();
    let mut unreachable = Vec::new();
    let mut revision = 0;
    let mut failed_in_a_row = 0;
    // A re-plan replaces the path after the views attempted, so `next` is the position in
    // the path in every revision (and a capture's sequence).
    let mut next = 0;
    while next < path.len() {
        let (sequence, view) = (next, path[next]);
        let outcome = match poses[next].isometry() {
            Some(target) => move_and_capture(robot, config, &planner, &target, motions)?,
            None => Err(ViewFailure::Unreachable(
                "the view's pose is invalid".into(),
            )),
        };
        next += 1;
        let failed = match outcome {
            Ok(capture) => {
                failed_in_a_row = 0;
                let upload = Message::CaptureUpload {
                    job: job.to_string(),
                    sequence: sequence as u32,
                    view,
                    capture: posed(&capture),
                };
                if !dropped(job, sequence, config.upload_drop_rate) {
                    rt.block_on(link.send(&upload))?;
                }
                uploads.insert(sequence as u32, upload);
                captures.push(capture);
                false
            }
            Err(failure) => {
                tracing::info!("{}: view {view} failed: {failure}", config.robot);
                if let ViewFailure::Motion(why) = &failure {
                    failed_in_a_row += 1;
                    if failed_in_a_row >= config.max_failed_motions.max(1) {
                        return Err(AgentError::Robot(format!(
                            "{failed_in_a_row} motions failed in a row, the last: {why}"
                        )));
                    }
                }
                unreachable.push(view);
                true
            }
        };
        rt.block_on(link.send(&Message::Progress {
            job: job.to_string(),
            captured: captures.len() as u32,
            total: path.len() as u32,
            unreachable: unreachable.clone(),
        }))?;
        let (n, u) = (captures.len(), unreachable.len());
        link.update(|s| {
            s.captured = n;
            s.unreachable = u;
        });
        // Execution is local; a server restart or handover meanwhile is dealt with here.
        if let Some(next) = rt.block_on(link.between_steps())? {
            return Ok(Waited::NewViewSpace(next));
        }
        if failed && config.replan {
            link.update(|s| s.phase = "re-planning".into());
            rt.block_on(link.send_replan_request(Message::ReplanRequest {
                job: job.to_string(),
                revision,
                attempted: next as u32,
                failed: unreachable.clone(),
            }))?;
            let replanned = rt.block_on(link.wait_for("the re-plan", |m| match m {
                Message::Replanned {
                    job: j,
                    revision: r,
                    path,
                    poses,
                    movement_cost,
                } if j == job && r > revision => Some((r, path, poses, movement_cost)),
                _ => None,
            }))?;
            let (r, new_path, new_poses, cost) = match replanned {
                Waited::Got(p) => p,
                Waited::NewViewSpace(v) => return Ok(Waited::NewViewSpace(v)),
            };
            if new_path.len() < next || new_path[..next] != path[..next] {
                return Err(AgentError::Server {
                    kind: ErrorKind::BadMessage,
                    message: format!("re-plan {r} changes the {next} views already attempted"),
                });
            }
            (path, poses, movement_cost, revision) = (new_path, new_poses, cost, r);
            link.plan = Some(HandedPlan {
                path: path.clone(),
                poses: poses.clone(),
                movement_cost,
            });
            let total = path.len();
            link.update(|s| {
                s.phase = "executing".into();
                s.total = total;
            });
        }
    }
    link.finishing = true;
    link.update(|s| s.phase = "confirming uploads".into());
    // Until the server has stored every capture: it lists what it holds, the rest goes again.
    let mut reuploads = 0;
    // Re-sent to the server the agent talks to since it last (re)joined: a reply to an earlier
    // `ExecutionDone` (still queued) must not make them go twice; a resume or handover clears
    // it, since that server may have lost them.
    let mut resent = BTreeSet::new();
    let mut joined = link.joins;
    let done = Message::ExecutionDone {
        job: job.to_string(),
        captured: captures.len() as u32,
        unreachable: unreachable.clone(),
    };
    if let Some(next) = rt.block_on(link.between_steps())? {
        return Ok(Waited::NewViewSpace(next));
    }
    // Journaled once: a restarted server that missed it gets it again on resume.
    rt.block_on(link.send_journaled(done.clone()))?;
    for round in 0.. {
        if round > 0 {
            rt.block_on(link.send(&done))?;
        }
        let status = rt.block_on(link.wait_for(
            "acknowledgement of the captures",
            |m| match m {
                Message::JobStatus {
                    job: j,
                    stage,
                    received,
                } if j == job => Some((stage, received)),
                _ => None,
            },
        ))?;
        let (stage, received) = match status {
            Waited::Got(s) => s,
            Waited::NewViewSpace(v) => return Ok(Waited::NewViewSpace(v)),
        };
        match stage {
            JobStage::Done => break,
            // Each round answers one queued or fresh status; a server that still lacks
            // captures after this many got them re-sent is faulty.
            JobStage::Executing if round < 32 => {
                if link.joins != joined {
                    joined = link.joins;
                    resent.clear();
                }
                let received: BTreeSet<u32> = received.into_iter().collect();
                for (sequence, upload) in &uploads {
                    if !received.contains(sequence) && resent.insert(*sequence) {
                        rt.block_on(link.send(upload))?;
                        reuploads += 1;
                    }
                }
            }
            other => {
                return Err(AgentError::Server {
                    kind: ErrorKind::WrongState,
                    message: format!("the server holds the job as {other:?} after execution"),
                })
            }
        }
    }
    // Park at home (best effort) so the next job starts from a known configuration.
    if let Ok(current) = robot.joints() {
        if let Ok(motion) = planner.plan(&current, home) {
            if robot.execute(&motion.trajectory).is_ok() {
                motions.push(MotionRecord::of(&motion));
            }
        }
    }
    let references = ref_captures.len();
    ref_captures.extend(captures);
    Ok(Waited::Got(Executed {
        path,
        movement_cost,
        captures: ref_captures,
        references,
        unreachable,
        path_replans: revision,
        reuploads,
        center,
        size,
        axes,
        planning_s,
        execution_s: t_exec.elapsed().as_secs_f64(),
    }))
}

/// Whether the fault injector drops this upload: a fixed hash of (job, sequence) against the
/// rate, so a run is reproducible.
fn dropped(job: &str, sequence: usize, rate: f64) -> bool {
    if rate <= 0.0 {
        return false;
    }
    let key: Vec<u8> = job.bytes().chain(sequence.to_le_bytes()).collect();
    let h = protocol::numeric::fnv1a_64(&key);
    (h % 10_000) as f64 / 10_000.0 < rate
}

/// A keep-out sphere around the carving poses' common target (the region centre), while the
/// object's place is unknown: radius 60 % of the distance to the nearest pose.
fn carving_keep_out(poses: &[WirePose]) -> Option<SafetyVolume> {
    let isos: Vec<Isometry3<f64>> = poses.iter().filter_map(WirePose::isometry).collect();
    let first = isos.first()?;
    // Target: along the first camera's optical axis, at the point closest to the others' axes
    // (for one pose: 0.45 m ahead).
    let axis = |p: &Isometry3<f64>| {
        (
            Point3::from(p.translation.vector),
            p.rotation * Vector3::z(),
        )
    };
    let (o, d) = axis(first);
    let mut t_best = 0.45;
    if let Some(second) = isos.get(1) {
        let (o2, d2) = axis(second);
        let w = o - o2;
        let (a, b, c, dd, e) = (d.dot(&d), d.dot(&d2), d2.dot(&d2), d.dot(&w), d2.dot(&w));
        let den = a * c - b * b;
        if den.abs() > 1e-9 {
            t_best = (b * e - c * dd) / den;
        }
    }
    let target = o + d * t_best;
    let nearest = isos
        .iter()
        .map(|p| (Point3::from(p.translation.vector) - target).norm())
        .fold(f64::MAX, f64::min);
    Some(SafetyVolume::Sphere {
        center: target,
        radius: 0.6 * nearest,
    })
}

/// Why a view of the plan was not captured.
#[derive(Debug)]
enum ViewFailure {
    /// No collision-free motion reaches it.
    Unreachable(String),
    /// The motion was planned but its execution failed (the arm stopped, the controller
    /// refused the goal, ...).
    Motion(String),
}

impl std::fmt::Display for ViewFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ViewFailure::Unreachable(why) => write!(f, "unreachable: {why}"),
            ViewFailure::Motion(why) => write!(f, "the motion failed: {why}"),
        }
    }
}

/// Moves to the camera pose (IK nearest the current joints, collision-free motion) and
/// captures; the view fails when no collision-free motion reaches it or the motion fails (the
/// next motion starts from wherever the arm stopped: its joints are read again).
fn move_and_capture(
    robot: &mut dyn Robot,
    config: &AgentConfig,
    planner: &MotionPlanner<'_>,
    world_from_camera: &Isometry3<f64>,
    motions: &mut Vec<MotionRecord>,
) -> Result<Result<Capture, ViewFailure>, AgentError> {
    if config.stop.stop_requested() {
        return Err(AgentError::Cancelled(
            "the agent is stopping (the step in progress was finished)".into(),
        ));
    }
    let current = robot
        .joints()
        .map_err(|e| AgentError::Robot(e.to_string()))?;
    let motion = match planner.plan_to_camera_pose(&current, world_from_camera) {
        Ok((_, motion)) => motion,
        Err(e) => return Ok(Err(ViewFailure::Unreachable(e.to_string()))),
    };
    if let Err(e) = robot.execute(&motion.trajectory) {
        if config.stop.stop_requested() || config.stop.aborted() {
            return Err(AgentError::Cancelled(format!(
                "the motion in flight was cancelled: {e}"
            )));
        }
        return Ok(Err(ViewFailure::Motion(e.to_string())));
    }
    motions.push(MotionRecord::of(&motion));
    let mut capture = robot
        .capture()
        .map_err(|e| AgentError::Robot(e.to_string()))?;
    if capture.mask.is_none() {
        if let Some(backgrounds) = &config.backgrounds {
            match backgrounds.mask_for(&capture, &config.segmentation) {
                Some(mask) => {
                    capture.mask = Some(mask.map_err(|e| AgentError::Robot(e.to_string()))?)
                }
                None => tracing::debug!("no background image at this pose: capture without mask"),
            }
        }
    }
    Ok(Ok(capture))
}
