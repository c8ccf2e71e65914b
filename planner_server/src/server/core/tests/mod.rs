//! The core without Zenoh: a real store in a temporary folder, real rendering of a box on a
//! table for the captures, work run in line (or held back to test what happens meanwhile).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use protocol::messages::{
    self, ErrorKind, JobStage, Message, PosedCapture, RobotDescription, WireImage, WirePose,
};
use protocol::render::{Lighting, Renderer};
use protocol::{Camera, Intrinsics};

use super::{Core, Effect, Event, Work};
use crate::server::store::Store;
use crate::server::ServerConfig;

const SERVER: &str = "s1";

struct Harness {
    core: Core,
    now: Instant,
    _dir: tempfile::TempDir,
    renderer: Renderer,
    intrinsics: Intrinsics,
    /// Messages sent, oldest first.
    sent: Vec<(String, Message)>,
    /// Work not run yet (when `run_work` is off) and other effects.
    held: VecDeque<Effect>,
    run_work: bool,
}

fn config(dir: &std::path::Path) -> ServerConfig {
    let mut c = ServerConfig {
        server_id: Some(SERVER.into()),
        state_dir: dir.to_path_buf(),
        min_job_interval_ms: 0,
        ..ServerConfig::default()
    };
    c.plan.views = 48;
    c.plan.alpha = 1.0;
    c.plan.grid = 24;
    c
}

impl Harness {
    fn new() -> Self {
        Self::with(|_| {})
    }

    fn with(edit: impl FnOnce(&mut ServerConfig)) -> Self {
        let dir = tempfile::tempdir().expect("temp dir");
        let mut c = config(dir.path());
        edit(&mut c);
        let store = Store::open(&c.state_dir).expect("store");
        let now = Instant::now();
        let core = Core::new(SERVER.into(), c, store, 1, now).expect("core");
        // A box on the table in front of the robot (whose base is the world origin).
        let mut object = protocol::shapes::cuboid([0.08, 0.05, 0.12]);
        object.transform(&nalgebra::Similarity3::from_isometry(
            Isometry3::translation(0.5, 0.0, 0.06),
            1.0,
        ));
        let renderer = Renderer::new(vec![(object, true)], [40, 40, 40], Lighting::default());
        let mut h = Self {
            core,
            now,
            _dir: dir,
            renderer,
            intrinsics: Intrinsics::default().scaled_to(160, 120),
            sent: Vec::new(),
            held: VecDeque::new(),
            run_work: true,
        };
        let effects = h.core.start(h.now);
        h.absorb(effects);
        h
    }

    fn feed(&mut self, event: Event) {
        let effects = self.core.handle(event, self.now);
        self.absorb(effects);
    }

    fn absorb(&mut self, effects: Vec<Effect>) {
        for e in effects {
            match e {
                Effect::Send { robot, message } => self.sent.push((robot, *message)),
                Effect::Work(work) if self.run_work => {
                    let done = work.run();
                    self.feed(Event::Done(done));
                }
                other => self.held.push_back(other),
            }
        }
    }

    /// Up to a plan that waits: reachability sent with work held back, the hull proxy run; returns
    /// the job and its plan work (not run).
    fn held_plan(&mut self, robot: &str) -> (String, Box<Work>) {
        let (job, candidates) = self.reach_reference(robot);
        let reach = self.reachability(&job, &candidates);
        self.run_work = false;
        self.send(robot, &reach);
        let Some(Effect::Work(hull)) = self.held.pop_front() else {
            panic!("no proxy work");
        };
        self.feed(Event::Done(hull.run()));
        let Some(Effect::Work(plan)) = self.held.pop_front() else {
            panic!("no plan work");
        };
        assert!(matches!(*plan, Work::Plan { .. }));
        (job, plan)
    }

    /// Runs the work held back, in order.
    fn run_held(&mut self) {
        while let Some(e) = self.held.pop_front() {
            match e {
                Effect::Work(work) => {
                    let done = work.run();
                    self.feed(Event::Done(done));
                }
                other => self.held.push_back(other),
            }
            if !self.held.iter().any(|e| matches!(e, Effect::Work(_))) {
                break;
            }
        }
    }

    fn send(&mut self, robot: &str, message: &Message) {
        let payload = messages::encode(message).expect("encodes");
        self.send_bytes(robot, payload);
    }

    fn send_bytes(&mut self, robot: &str, payload: Vec<u8>) {
        let key = format!("osvp/robot/{robot}/up/{SERVER}");
        self.feed(Event::Uplink { key, payload });
    }

    fn take_sent(&mut self) -> Vec<(String, Message)> {
        std::mem::take(&mut self.sent)
    }

    fn description(&self) -> RobotDescription {
        RobotDescription {
            arm: "ur5e".into(),
            dof: 6,
            world_from_base: WirePose::from(&Isometry3::identity()),
            intrinsics: self.intrinsics,
        }
    }

    fn hello(&self, robot: &str, resume_job: Option<String>) -> Message {
        Message::Hello {
            robot: robot.into(),
            protocol_version: messages::PROTOCOL_VERSION,
            description: self.description(),
            resume_job,
        }
    }

    fn capture(&self, world_from_camera: &Isometry3<f64>) -> PosedCapture {
        let frame = self.renderer.render(&Camera {
            intrinsics: self.intrinsics,
            world_from_camera: *world_from_camera,
        });
        PosedCapture {
            intrinsics: self.intrinsics,
            world_from_camera: WirePose::from(world_from_camera),
            image: WireImage::rgb(&frame.image),
            mask: Some(WireImage::mask(&frame.mask)),
        }
    }

    fn stage(&self, job: &str) -> Option<JobStage> {
        self.core.job(job).map(|j| j.record().stage)
    }

    /// Hello → the job id and carving poses.
    fn start_job(&mut self, robot: &str) -> (String, Vec<Isometry3<f64>>) {
        let hello = self.hello(robot, None);
        self.send(robot, &hello);
        let sent = self.take_sent();
        match sent.as_slice() {
            [(
                r,
                Message::HelloAck {
                    job,
                    stage: JobStage::Localize,
                    carving_poses,
                },
            )] if r == robot => (
                job.clone(),
                carving_poses.iter().filter_map(|p| p.isometry()).collect(),
            ),
            other => panic!("expected a HelloAck, got {other:?}"),
        }
    }

    /// Up to the view space: the candidates.
    fn reach_reference(&mut self, robot: &str) -> (String, Vec<Isometry3<f64>>) {
        let (job, poses) = self.start_job(robot);
        let captures = poses.iter().map(|p| self.capture(p)).collect();
        self.send(
            robot,
            &Message::CarvingCapture {
                job: job.clone(),
                captures,
            },
        );
        let sent = self.take_sent();
        let candidates = match sent.as_slice() {
            [(_, Message::ViewSpace { candidates, .. })] => {
                candidates.iter().filter_map(|p| p.isometry()).collect()
            }
            other => panic!("expected a ViewSpace, got {other:?}"),
        };
        (job, candidates)
    }

    fn reachability(&self, job: &str, candidates: &[Isometry3<f64>]) -> Message {
        let reference_views = vec![0, 7, 14];
        Message::Reachability {
            job: job.into(),
            reachable: vec![true; candidates.len()],
            captures: reference_views
                .iter()
                .map(|&v| self.capture(&candidates[v as usize]))
                .collect(),
            reference_views,
        }
    }

    /// Up to the plan: job, candidates, path.
    fn reach_executing(&mut self, robot: &str) -> (String, Vec<Isometry3<f64>>, Vec<u32>) {
        let (job, candidates) = self.reach_reference(robot);
        let reach = self.reachability(&job, &candidates);
        self.send(robot, &reach);
        let sent = self.take_sent();
        let path = match sent.as_slice() {
            [(_, Message::Plan { path, .. })] => path.clone(),
            other => panic!("expected a Plan, got {other:?}"),
        };
        assert_eq!(self.stage(&job), Some(JobStage::Executing));
        (job, candidates, path)
    }

    fn upload_all(&mut self, robot: &str, job: &str, candidates: &[Isometry3<f64>], path: &[u32]) {
        for (sequence, &view) in path.iter().enumerate() {
            let capture = self.capture(&candidates[view as usize]);
            self.send(
                robot,
                &Message::CaptureUpload {
                    job: job.into(),
                    sequence: sequence as u32,
                    view,
                    capture,
                },
            );
        }
    }

    fn execution_done(&mut self, robot: &str, job: &str, captured: usize) {
        self.send(
            robot,
            &Message::ExecutionDone {
                job: job.into(),
                captured: captured as u32,
                unreachable: Vec::new(),
            },
        );
    }
}

fn error_kinds(sent: &[(String, Message)]) -> Vec<ErrorKind> {
    sent.iter()
        .filter_map(|(_, m)| match m {
            Message::Error { kind, .. } => Some(*kind),
            _ => None,
        })
        .collect()
}

#[test]
fn a_job_runs_from_hello_to_a_durable_done() {
    let mut h = Harness::new();
    let (job, candidates, path) = h.reach_executing("r1");
    h.upload_all("r1", &job, &candidates, &path);
    assert!(
        h.take_sent().is_empty(),
        "uploads are acknowledged only at the end"
    );
    // The archive is held back: no acknowledgement, still executing.
    h.run_work = false;
    h.execution_done("r1", &job, path.len());
    assert!(
        h.take_sent().is_empty(),
        "Done acknowledged before the archive is durable"
    );
    assert_eq!(h.stage(&job), Some(JobStage::Executing));
    h.execution_done("r1", &job, path.len());
    assert!(
        h.take_sent().is_empty(),
        "a repeated ExecutionDone during archiving is answered later"
    );
    h.run_work = true;
    h.run_held();
    let sent = h.take_sent();
    match sent.as_slice() {
        [(
            _,
            Message::JobStatus {
                stage: JobStage::Done,
                received,
                ..
            },
        )] => assert_eq!(received.len(), path.len()),
        other => panic!("expected JobStatus Done, got {other:?}"),
    }
    let record = h.core.job(&job).expect("job").record().clone();
    assert_eq!(record.stage, JobStage::Done);
    let dataset = record.dataset.expect("archived");
    assert!(dataset.join("transforms.json").is_file());
    // The store's record says Done too (committed before the acknowledgement).
    let stored = h
        .core
        .store
        .get_record(&job)
        .expect("store")
        .expect("record");
    assert_eq!(stored.record.stage, JobStage::Done);
}

#[test]
fn references_without_masks_are_planned_but_carving_needs_them() {
    // A camera that gives no masks, with backgrounds only at the carving poses: the agent
    // sends its references unsegmented; the hull proxy carves from the carving views alone.
    let mut h = Harness::new();
    let (job, candidates) = h.reach_reference("r1");
    let mut reach = h.reachability(&job, &candidates);
    if let Message::Reachability { captures, .. } = &mut reach {
        for c in captures.iter_mut() {
            c.mask = None;
        }
    }
    h.send("r1", &reach);
    let sent = h.take_sent();
    assert!(
        matches!(sent.as_slice(), [(_, Message::Plan { .. })]),
        "{sent:?}"
    );
    assert_eq!(h.stage(&job), Some(JobStage::Executing));
    let (job, poses) = h.start_job("r2");
    let captures = poses
        .iter()
        .map(|p| PosedCapture {
            mask: None,
            ..h.capture(p)
        })
        .collect();
    h.send(
        "r2",
        &Message::CarvingCapture {
            job: job.clone(),
            captures,
        },
    );
    let sent = h.take_sent();
    assert_eq!(error_kinds(&sent), vec![ErrorKind::BadMessage], "{sent:?}");
    let Some((_, Message::Error { message, .. })) = sent.first() else {
        panic!("no error");
    };
    assert!(message.contains("without a mask"), "{message}");
}

#[test]
fn an_archive_failure_fails_the_job_with_its_reason() {
    let mut h = Harness::new();
    let (job, candidates, path) = h.reach_executing("r1");
    h.upload_all("r1", &job, &candidates, &path);
    // The archive folder cannot be created: a file stands where the robot's folder goes.
    let datasets = h.core.config.state_dir.join("datasets");
    std::fs::create_dir_all(&datasets).expect("mkdir");
    std::fs::write(datasets.join("r1"), b"not a folder").expect("write");
    h.execution_done("r1", &job, path.len());
    let sent = h.take_sent();
    assert_eq!(error_kinds(&sent), vec![ErrorKind::Internal], "{sent:?}");
    let record = h.core.job(&job).expect("job").record().clone();
    assert_eq!(record.stage, JobStage::Failed);
    assert!(
        record
            .error
            .as_deref()
            .is_some_and(|e| e.contains("archiving")),
        "{:?}",
        record.error
    );
    assert!(!sent.iter().any(|(_, m)| matches!(
        m,
        Message::JobStatus {
            stage: JobStage::Done,
            ..
        }
    )));
}

/// Every message an agent may send, in every stage: what the core does with it.
#[test]
fn every_message_in_every_stage() {
    #[derive(Debug, PartialEq)]
    enum Reaction {
        /// No reply, stage unchanged.
        Ignored,
        /// An error reply of this kind.
        Error(ErrorKind),
        /// The job moves to this stage.
        Stage(JobStage),
    }
    use JobStage::*;
    use Reaction::*;
    #[derive(Clone, Copy, Debug)]
    enum Msg {
        Carving,
        Reach,
        Upload,
        Progress,
        Cancel,
        ServerOnly,
        OtherJob,
    }
    let table: &[(JobStage, Msg, Reaction)] = &[
        (Localize, Msg::Reach, Ignored),
        (Localize, Msg::Upload, Ignored),
        (Localize, Msg::Progress, Ignored),
        (Localize, Msg::Cancel, Stage(Cancelled)),
        (Localize, Msg::ServerOnly, Error(ErrorKind::WrongState)),
        (Localize, Msg::OtherJob, Error(ErrorKind::WrongState)),
        (Reference, Msg::Carving, Ignored),
        (Reference, Msg::Upload, Ignored),
        (Reference, Msg::Cancel, Stage(Cancelled)),
        (Reference, Msg::OtherJob, Error(ErrorKind::WrongState)),
        (Executing, Msg::Carving, Ignored),
        (Executing, Msg::Reach, Ignored),
        (Executing, Msg::Progress, Ignored),
        (Executing, Msg::Cancel, Stage(Cancelled)),
        (Executing, Msg::ServerOnly, Error(ErrorKind::WrongState)),
        (Executing, Msg::OtherJob, Error(ErrorKind::WrongState)),
        (Done, Msg::Carving, Ignored),
        (Done, Msg::Reach, Ignored),
        (Done, Msg::Upload, Ignored),
        (Done, Msg::Cancel, Ignored),
    ];
    for (stage, msg, expected) in table {
        let mut h = Harness::new();
        let (job, candidates, path) = match stage {
            Localize => {
                let (job, _) = h.start_job("r1");
                (job, Vec::new(), Vec::new())
            }
            Reference => {
                let (job, c) = h.reach_reference("r1");
                (job, c, Vec::new())
            }
            Executing | Done => {
                let (job, c, path) = h.reach_executing("r1");
                if *stage == Done {
                    h.upload_all("r1", &job, &c, &path);
                    h.execution_done("r1", &job, path.len());
                    h.take_sent();
                }
                (job, c, path)
            }
            _ => unreachable!(),
        };
        assert_eq!(h.stage(&job), Some(*stage));
        let pose = candidates.first().copied().unwrap_or_else(|| {
            Isometry3::from_parts(
                Translation3::new(0.5, -0.4, 0.3),
                UnitQuaternion::identity(),
            )
        });
        let message = match msg {
            Msg::Carving => Message::CarvingCapture {
                job: job.clone(),
                captures: vec![h.capture(&pose)],
            },
            Msg::Reach => {
                if candidates.is_empty() {
                    Message::Reachability {
                        job: job.clone(),
                        reachable: vec![true; 48],
                        reference_views: vec![0],
                        captures: vec![h.capture(&pose)],
                    }
                } else {
                    h.reachability(&job, &candidates)
                }
            }
            Msg::Upload => Message::CaptureUpload {
                job: job.clone(),
                sequence: 0,
                view: path.first().copied().unwrap_or(0),
                capture: h.capture(&pose),
            },
            Msg::Progress => Message::Progress {
                job: job.clone(),
                captured: 0,
                total: 1,
                unreachable: Vec::new(),
            },
            Msg::Cancel => Message::Cancel {
                job: job.clone(),
                reason: "operator".into(),
            },
            Msg::ServerOnly => Message::Busy { retry_after_ms: 1 },
            Msg::OtherJob => Message::Cancel {
                job: "job-000000-000099.s1".into(),
                reason: "x".into(),
            },
        };
        h.send("r1", &message);
        let sent = h.take_sent();
        let reaction = match (error_kinds(&sent).first(), h.stage(&job)) {
            (Some(kind), _) => Error(*kind),
            (None, Some(s)) if s != *stage => Stage(s),
            (None, _) if sent.is_empty() => Ignored,
            (None, _) => panic!("{stage:?} {msg:?}: unexpected replies {sent:?}"),
        };
        assert_eq!(&reaction, expected, "{stage:?} × {msg:?}");
    }
}

#[test]
fn undecodable_and_wrong_version_bytes_are_answered_and_change_nothing() {
    let mut h = Harness::new();
    let (job, _) = h.start_job("r1");
    h.send_bytes("r1", vec![0xff; 7]);
    let mut bytes = messages::encode(&Message::Cancel {
        job: job.clone(),
        reason: "x".into(),
    })
    .expect("encodes");
    bytes[0] = bytes[0].wrapping_add(1);
    bytes[1] = bytes[1].wrapping_add(1);
    h.send_bytes("r1", bytes);
    let kinds = error_kinds(&h.take_sent());
    assert_eq!(kinds.len(), 2, "{kinds:?}");
    assert_eq!(kinds[0], ErrorKind::BadMessage);
    assert_eq!(h.stage(&job), Some(JobStage::Localize));
}

#[test]
fn images_larger_than_the_declared_camera_are_refused_before_decoding() {
    let mut h = Harness::new();
    let (job, poses) = h.start_job("r1");
    // An image bomb: a tiny payload declaring an 8192² image.
    let bomb = PosedCapture {
        intrinsics: Intrinsics::default().scaled_to(8192, 8192),
        world_from_camera: WirePose::from(&poses[0]),
        image: WireImage {
            width: 8192,
            height: 8192,
            encoding: protocol::messages::ImageEncoding::Png,
            data: vec![0x89, b'P', b'N', b'G'],
        },
        mask: None,
    };
    let captures = vec![bomb.clone(), bomb];
    h.send(
        "r1",
        &Message::CarvingCapture {
            job: job.clone(),
            captures,
        },
    );
    let sent = h.take_sent();
    assert_eq!(error_kinds(&sent), vec![ErrorKind::BadMessage]);
    let Some((_, Message::Error { message, .. })) = sent.first() else {
        panic!("no error");
    };
    assert!(message.contains("declared a 160×120 camera"), "{message}");
    assert_eq!(h.stage(&job), Some(JobStage::Failed));
}

#[test]
fn more_captures_than_the_stage_asks_for_are_refused() {
    let mut h = Harness::new();
    let (job, poses) = h.start_job("r1");
    let captures: Vec<_> = (0..5).map(|_| h.capture(&poses[0])).collect();
    h.send(
        "r1",
        &Message::CarvingCapture {
            job: job.clone(),
            captures,
        },
    );
    let sent = h.take_sent();
    assert_eq!(error_kinds(&sent), vec![ErrorKind::BadMessage], "{sent:?}");
    assert_eq!(h.stage(&job), Some(JobStage::Failed));
    // Nothing of the refused message is kept.
    let counts = h.core.store.counts().expect("counts");
    assert_eq!(counts.inputs, 0);
}

#[test]
fn a_robot_looping_hello_cannot_start_jobs_faster_than_the_interval() {
    let mut h = Harness::with(|c| c.min_job_interval_ms = 5_000);
    let (first, poses) = h.start_job("r1");
    let captures = poses.iter().map(|p| h.capture(p)).collect();
    h.run_work = false;
    h.send(
        "r1",
        &Message::CarvingCapture {
            job: first.clone(),
            captures,
        },
    );
    for _ in 0..50 {
        let hello = h.hello("r1", None);
        h.send("r1", &hello);
    }
    let sent = h.take_sent();
    assert_eq!(sent.len(), 50);
    assert!(
        sent.iter().all(|(_, m)| matches!(m, Message::Busy { .. })),
        "{sent:?}"
    );
    assert_eq!(h.core.jobs.len(), 1, "no job created while rate-limited");
    assert_eq!(h.stage(&first), Some(JobStage::Localize));
    assert_eq!(h.core.status(h.now).rate_limited, 50);
    // After the interval a new job supersedes the first, whose stored inputs are dropped.
    h.now += Duration::from_secs(6);
    let (second, _) = h.start_job("r1");
    assert_ne!(first, second);
    assert_eq!(h.stage(&first), Some(JobStage::Cancelled));
    assert_eq!(h.core.store.counts().expect("counts").inputs, 0);
}

#[test]
fn a_cancelled_jobs_pending_plan_is_skipped() {
    let mut h = Harness::new();
    let (job, plan) = h.held_plan("r1");
    h.send(
        "r1",
        &Message::Cancel {
            job: job.clone(),
            reason: "stop".into(),
        },
    );
    let t = Instant::now();
    let done = plan.run();
    assert!(
        t.elapsed() < Duration::from_millis(50),
        "the abandoned plan ran"
    );
    h.feed(Event::Done(done));
    assert_eq!(h.stage(&job), Some(JobStage::Cancelled));
    assert!(h
        .take_sent()
        .iter()
        .all(|(_, m)| !matches!(m, Message::Plan { .. })));
}

#[test]
fn each_robot_is_planned_with_its_own_camera() {
    let mut h = Harness::new();
    let (_, plan) = h.held_plan("r1");
    let Work::Plan { config, .. } = *plan else {
        panic!("not a plan");
    };
    assert_eq!(
        config.intrinsics, h.intrinsics,
        "planned with the server's camera"
    );
    assert_ne!(config.intrinsics, h.core.config.plan.intrinsics);
}

#[test]
fn job_ids_carry_the_stores_epoch_so_a_lost_disk_never_reuses_one() {
    let mut a = Harness::new();
    let mut b = Harness::new();
    let (ja, _) = a.start_job("r1");
    let (jb, _) = b.start_job("r1");
    assert_ne!(
        ja, jb,
        "two fresh stores with one server id gave the same first job id"
    );
    assert!(ja.ends_with(".s1") && jb.ends_with(".s1"));
}

#[test]
fn finished_jobs_leave_memory_and_the_store_after_their_retention() {
    let mut h = Harness::with(|c| {
        c.retention.finished_grace_ms = 60_000;
        c.retention.records_ms = 0;
        c.retention.compact_after_jobs = 1;
    });
    let (job, candidates, path) = h.reach_executing("r1");
    h.upload_all("r1", &job, &candidates, &path);
    h.execution_done("r1", &job, path.len());
    h.take_sent();
    let counts = h.core.store.counts().expect("counts");
    assert!(counts.captures > 0 && counts.inputs > 0);
    h.now += Duration::from_secs(2);
    h.feed(Event::Tick);
    assert!(h.core.job(&job).is_some(), "kept during the grace");
    h.now += Duration::from_secs(61);
    h.feed(Event::Tick);
    assert!(
        h.core.job(&job).is_none(),
        "still in memory after the grace"
    );
    let status = h.core.status(h.now);
    assert_eq!(status.completed, 1, "the counters keep it");
    assert_eq!(status.jobs_in_memory, 0);
    let counts = h.core.store.counts().expect("counts");
    assert_eq!(
        (counts.records, counts.inputs, counts.captures),
        (0, 0, 0),
        "inputs, captures and (records_ms = 0) the record are deleted"
    );
}

#[test]
fn a_job_without_progress_is_cancelled_after_the_stall_time() {
    let mut h = Harness::with(|c| c.job_stall_ms = 10_000);
    let (job, _) = h.start_job("r1");
    h.now += Duration::from_secs(5);
    h.feed(Event::Tick);
    assert_eq!(h.stage(&job), Some(JobStage::Localize));
    h.now += Duration::from_secs(6);
    h.feed(Event::Tick);
    assert_eq!(h.stage(&job), Some(JobStage::Cancelled));
    let sent = h.take_sent();
    assert!(
        matches!(sent.as_slice(), [(_, Message::Cancel { .. })]),
        "{sent:?}"
    );
}

mod recovery;
mod replan;
