//! Restart, handover and peers, without Zenoh.

use std::time::Instant;

use nalgebra::Isometry3;
use protocol::messages::{
    self, HandedPlan, HandedReachability, JobStage, Message, RobotDescription, WirePose,
};
use protocol::monitoring::AgentStatus;
use protocol::Intrinsics;

use super::{Harness, SERVER};
use crate::server::core::{Core, Effect, Elsewhere, Event};
use crate::server::store::Store;

#[test]
fn a_peer_with_other_planning_settings_is_reported() {
    let mut h = Harness::new();
    h.feed(Event::PeerToken {
        server: "s2".into(),
        present: true,
    });
    assert!(h
        .held
        .iter()
        .any(|e| matches!(e, Effect::QueryPeerStatus { server } if server == "s2")));
    let mine = h.core.status(h.now).plan_settings;
    h.feed(Event::PeerSettings {
        server: "s2".into(),
        plan_settings: mine.clone(),
    });
    assert!(h.core.status(h.now).mismatched_peers.is_empty());
    let mut other = h.core.config.clone();
    other.plan.alpha = 6.0;
    let theirs = crate::server::core::plan_settings_hash(&other);
    assert_ne!(theirs, mine);
    h.feed(Event::PeerSettings {
        server: "s2".into(),
        plan_settings: theirs,
    });
    assert_eq!(
        h.core.status(h.now).mismatched_peers,
        vec!["s2".to_string()]
    );
}

#[test]
fn an_executing_job_is_recovered_and_resumed_after_a_restart() {
    let mut h = Harness::new();
    let (job, candidates, path) = h.reach_executing("r1");
    h.upload_all("r1", &job, &candidates, &path[..1]);
    // The record carries what the planner reported: β, both gaps, the point counts, the
    // stage times; the status counts it as unproven only with a gap or an uncertified β.
    let report = h
        .core
        .job(&job)
        .and_then(|j| j.record().plan.clone())
        .expect("plan report in the job record");
    assert!(report.beta >= 0.0 && report.covering_gap >= 0.0 && report.path_gap >= 0.0);
    assert!(report.constrained_points > 0 && report.surface_points >= report.constrained_points);
    assert!(
        report.timings_ms.covering > 0.0 && report.timings_ms.total >= report.timings_ms.covering
    );
    let unproven = report.covering_gap > 0.0 || report.path_gap > 0.0 || !report.beta_certified;
    assert_eq!(h.core.status(h.now).unproven_plans, usize::from(unproven));
    let config = h.core.config.clone();
    // The server dies (the store is closed) and starts again on the same folder.
    let Harness { core, .. } = h;
    drop(core);
    let store = Store::open(&config.state_dir).expect("store");
    let now = Instant::now();
    let mut core = Core::new(SERVER.into(), config, store, 1, now).expect("core");
    let j = core.job(&job).expect("recovered");
    assert_eq!(j.record().stage, JobStage::Executing);
    assert_eq!(
        j.record().plan.as_ref(),
        Some(&report),
        "the report survives a restart"
    );
    assert!(j.awaiting_robot);
    let hello = Message::Hello {
        robot: "r1".into(),
        protocol_version: messages::PROTOCOL_VERSION,
        description: RobotDescription {
            arm: "ur5e".into(),
            dof: 6,
            world_from_base: WirePose::from(&Isometry3::identity()),
            intrinsics: Intrinsics::default().scaled_to(160, 120),
        },
        resume_job: Some(job.clone()),
    };
    let effects = core.handle(
        Event::Uplink {
            key: format!("osvp/robot/r1/up/{SERVER}"),
            payload: messages::encode(&hello).expect("encodes"),
        },
        now,
    );
    let sent: Vec<&Message> = effects
        .iter()
        .filter_map(|e| match e {
            Effect::Send { message, .. } => Some(&**message),
            _ => None,
        })
        .collect();
    assert!(matches!(
        sent[0],
        Message::HelloAck {
            stage: JobStage::Executing,
            ..
        }
    ));
    assert!(matches!(sent[1], Message::Plan { path: p, .. } if *p == path));
    assert!(matches!(sent[2], Message::JobStatus { received, .. } if *received == vec![0]));
}

#[test]
fn a_handed_over_job_is_rebuilt_from_the_journal_and_answered_like_a_resume() {
    let mut h = Harness::new();
    let (_, poses) = h.start_job("r9");
    h.take_sent();
    let carving: Vec<_> = poses.iter().map(|p| h.capture(p)).collect();
    let handover = Message::Handover {
        robot: "r1".into(),
        description: h.description(),
        job: "job-abcdef-000007.s2".into(),
        carving,
        reachability: None,
        plan: None,
    };
    h.send("r1", &handover);
    let sent = h.take_sent();
    assert!(
        matches!(
            sent.as_slice(),
            [
                (
                    _,
                    Message::HelloAck {
                        stage: JobStage::Reference,
                        ..
                    }
                ),
                (_, Message::ViewSpace { .. })
            ]
        ),
        "{sent:?}"
    );
    assert_eq!(h.core.status(h.now).adopted, 1);
}

/// A job as a server with `h`'s settings took it to its plan: what its robot hands over.
fn journal_of_a_planned_job(
    h: &mut Harness,
    robot: &str,
) -> (
    String,
    Vec<messages::PosedCapture>,
    HandedReachability,
    HandedPlan,
) {
    let (job, poses) = h.start_job(robot);
    let carving: Vec<_> = poses.iter().map(|p| h.capture(p)).collect();
    h.send(
        robot,
        &Message::CarvingCapture {
            job: job.clone(),
            captures: carving.clone(),
        },
    );
    let candidates: Vec<Isometry3<f64>> = match h.take_sent().as_slice() {
        [(_, Message::ViewSpace { candidates, .. })] => {
            candidates.iter().filter_map(|p| p.isometry()).collect()
        }
        other => panic!("expected a ViewSpace, got {other:?}"),
    };
    let reach = h.reachability(&job, &candidates);
    h.send(robot, &reach);
    let Message::Reachability {
        reachable,
        reference_views,
        captures,
        ..
    } = reach
    else {
        unreachable!()
    };
    let plan = match h.take_sent().as_slice() {
        [(
            _,
            Message::Plan {
                path,
                poses,
                movement_cost,
                ..
            },
        )] => HandedPlan {
            path: path.clone(),
            poses: poses.clone(),
            movement_cost: *movement_cost,
        },
        other => panic!("expected a Plan, got {other:?}"),
    };
    let reachability = HandedReachability {
        reachable,
        reference_views,
        captures,
    };
    (job, carving, reachability, plan)
}

fn handover(
    h: &Harness,
    job: &str,
    carving: &[messages::PosedCapture],
    reachability: Option<HandedReachability>,
    plan: Option<HandedPlan>,
) -> Message {
    Message::Handover {
        robot: "r1".into(),
        description: h.description(),
        job: job.into(),
        carving: carving.to_vec(),
        reachability,
        plan,
    }
}

fn stages_sent(sent: &[(String, Message)]) -> Vec<&'static str> {
    sent.iter()
        .map(|(_, m)| match m {
            Message::ViewSpace { .. } => "view space",
            Message::HelloAck { .. } => "hello ack",
            Message::Plan { .. } => "plan",
            Message::JobStatus { .. } => "job status",
            Message::Error { .. } => "error",
            _ => "other",
        })
        .collect()
}

#[test]
fn a_handover_between_servers_with_one_set_of_settings_keeps_the_plan() {
    let mut a = Harness::new();
    let (job, carving, reach, plan) = journal_of_a_planned_job(&mut a, "r1");
    let mut b = Harness::new();
    let message = handover(&b, &job, &carving, Some(reach.clone()), Some(plan.clone()));
    b.send("r1", &message);
    let sent = b.take_sent();
    assert_eq!(
        stages_sent(&sent),
        ["hello ack", "plan", "job status"],
        "{sent:?}"
    );
    assert_eq!(b.stage(&job), Some(JobStage::Executing));
    // Without the plan (handed over while it was being made) the reachability is kept too.
    let mut c = Harness::new();
    let message = handover(&c, &job, &carving, Some(reach), None);
    c.send("r1", &message);
    assert_ne!(c.stage(&job), Some(JobStage::Reference));
    let status = c.core.status(c.now);
    assert_eq!((status.adopted, status.replanned), (1, 0));
}

#[test]
fn a_handover_from_a_server_with_other_settings_starts_over_from_this_servers_view_space() {
    let mut a = Harness::new();
    let (job, carving, reach, plan) = journal_of_a_planned_job(&mut a, "r1");
    // Another view count: the plan's views are not this server's candidates.
    let mut b = Harness::with(|c| c.plan.views = 60);
    let message = handover(&b, &job, &carving, Some(reach.clone()), Some(plan));
    b.send("r1", &message);
    let sent = b.take_sent();
    // The view space goes before the acknowledgement: the agent replays its journal on that.
    assert_eq!(
        stages_sent(&sent),
        ["view space", "hello ack", "view space"],
        "{sent:?}"
    );
    assert!(matches!(
        &sent[0].1,
        Message::ViewSpace { candidates, .. } if candidates.len() == 60
    ));
    assert!(matches!(
        &sent[1].1,
        Message::HelloAck {
            stage: JobStage::Reference,
            ..
        }
    ));
    assert_eq!(b.stage(&job), Some(JobStage::Reference));
    let status = b.core.status(b.now);
    assert_eq!((status.adopted, status.replanned), (1, 1));
    assert_eq!(status.store.inputs, 1, "only the carving is kept");
    let record = b.core.job(&job).expect("job").record().clone();
    assert!(
        record
            .handover
            .as_deref()
            .is_some_and(|h| h.contains("re-planned")),
        "{record:?}"
    );
    // A replay of the old reachability (48 flags) is not a failure: the agent is sent this
    // server's view space again.
    let stale = Message::Reachability {
        job: job.clone(),
        reachable: reach.reachable.clone(),
        reference_views: reach.reference_views.clone(),
        captures: reach.captures.clone(),
    };
    b.send("r1", &stale);
    assert_eq!(stages_sent(&b.take_sent()), ["view space"]);
    assert_eq!(b.stage(&job), Some(JobStage::Reference));
    // Its reachability over this server's candidates is planned.
    let candidates: Vec<Isometry3<f64>> = match &sent[0].1 {
        Message::ViewSpace { candidates, .. } => {
            candidates.iter().filter_map(|p| p.isometry()).collect()
        }
        _ => unreachable!(),
    };
    let fresh = b.reachability(&job, &candidates);
    b.send("r1", &fresh);
    let sent = b.take_sent();
    assert!(
        matches!(sent.as_slice(), [(_, Message::Plan { path, .. })] if path.iter().all(|&v| v < 60)),
        "{sent:?}"
    );
    assert_eq!(b.stage(&job), Some(JobStage::Executing));
}

#[test]
fn a_handover_whose_references_are_not_this_servers_candidates_starts_over() {
    let mut a = Harness::new();
    let (job, carving, reach, _) = journal_of_a_planned_job(&mut a, "r1");
    // Same view count, other radius: the flags line up but the poses do not.
    let mut b = Harness::with(|c| c.plan.radius_factor *= 1.3);
    let message = handover(&b, &job, &carving, Some(reach), None);
    b.send("r1", &message);
    let sent = b.take_sent();
    assert_eq!(
        stages_sent(&sent),
        ["view space", "hello ack", "view space"],
        "{sent:?}"
    );
    assert_eq!(b.core.status(b.now).replanned, 1);
}

#[test]
fn a_job_its_robot_moved_elsewhere_during_a_partition_ends_here_when_the_servers_meet() {
    let mut h = Harness::new();
    let (job, _, _) = h.reach_executing("r1");
    let (other, _) = h.start_job("r2");
    h.take_sent();
    h.held.clear();
    // s2 comes back into view: both active jobs are checked with it.
    h.feed(Event::PeerToken {
        server: "s2".into(),
        present: true,
    });
    let asked = h.held.iter().find_map(|e| match e {
        Effect::ReconcileWithPeer { server, jobs } if server == "s2" => Some(jobs.clone()),
        _ => None,
    });
    let mut asked = asked.expect("no reconciliation with the peer");
    asked.sort();
    assert_eq!(
        asked,
        vec![
            (job.clone(), "r1".to_string()),
            (other.clone(), "r2".to_string())
        ]
    );
    // r1 says it works on its job with s2.
    h.feed(Event::HeldElsewhere {
        job: job.clone(),
        robot: AgentStatus {
            robot: "r1".into(),
            job: Some(job.clone()),
            server: Some("s2".into()),
            phase: "executing".into(),
            ..AgentStatus::default()
        },
    });
    assert_eq!(h.stage(&job), Some(JobStage::HandedOver));
    assert_eq!(h.stage(&other), Some(JobStage::Localize));
    assert!(
        h.take_sent().is_empty(),
        "the robot is not told: it is s2's"
    );
    let status = h.core.status(h.now);
    assert_eq!((status.active_jobs, status.handed_over), (1, 1));
    // The robot's uploads to this server are refused from now on; a resume is told to hand
    // the job over again.
    let hello = h.hello("r1", Some(job.clone()));
    h.send("r1", &hello);
    assert!(h.take_sent().iter().any(|(_, m)| matches!(
        m,
        Message::Error { job: Some(j), .. } if *j == job
    )));
}

#[test]
fn a_job_handed_over_before_its_reachability_gets_this_servers_view_space_for_it() {
    let mut a = Harness::new();
    let (job, carving, reach, _) = journal_of_a_planned_job(&mut a, "r1");
    let mut b = Harness::with(|c| c.plan.views = 60);
    // Handed over with the carving only: the agent measures reachability over A's view space.
    let message = handover(&b, &job, &carving, None, None);
    b.send("r1", &message);
    assert_eq!(stages_sent(&b.take_sent()), ["hello ack", "view space"]);
    let stale = Message::Reachability {
        job: job.clone(),
        reachable: reach.reachable,
        reference_views: reach.reference_views,
        captures: reach.captures,
    };
    b.send("r1", &stale);
    assert_eq!(stages_sent(&b.take_sent()), ["view space"]);
    assert_eq!(b.stage(&job), Some(JobStage::Reference));
}

/// A server restarted on the store of one that had a job executing: the core, the job (waiting
/// for its robot), the start time and the store's folder (kept for the core's life).
fn restarted_with_an_executing_job() -> (Core, String, Instant, tempfile::TempDir) {
    let mut h = Harness::new();
    let (job, _, _) = h.reach_executing("r1");
    let config = h.core.config.clone();
    let Harness { core, _dir, .. } = h;
    drop(core);
    let store = Store::open(&config.state_dir).expect("store");
    let now = Instant::now();
    let core = Core::new(SERVER.into(), config, store, 1, now).expect("core");
    (core, job, now, _dir)
}

/// The jobs of each peer-joined ask among `effects`.
fn peer_asks(effects: &[Effect]) -> Vec<Vec<String>> {
    effects
        .iter()
        .filter_map(|e| match e {
            Effect::FindJobsElsewhere {
                purpose: Elsewhere::PeerJoined,
                jobs,
            } => Some(jobs.clone()),
            _ => None,
        })
        .collect()
}

#[test]
fn a_recovered_job_a_peer_holds_is_asked_about_again_when_the_first_ask_misses_it() {
    // Restarted: the job waits for its robot, which meanwhile moved it to s2.
    let (mut core, job, mut now, _dir) = restarted_with_an_executing_job();
    let effects = core.handle(
        Event::PeerToken {
            server: "s2".into(),
            present: true,
        },
        now,
    );
    assert_eq!(peer_asks(&effects), vec![vec![job.clone()]]);
    // Unanswered, nothing is asked again before the pending time.
    now += std::time::Duration::from_secs(2);
    assert!(peer_asks(&core.handle(Event::Tick, now)).is_empty());
    // s2's routes trail its token: the first ask finds nothing.
    let effects = core.handle(
        Event::JobsElsewhere {
            purpose: Elsewhere::PeerJoined,
            asked: vec![job.clone()],
            found: Vec::new(),
        },
        now,
    );
    assert!(peer_asks(&effects).is_empty());
    assert_eq!(
        core.job(&job).map(|j| j.record().stage),
        Some(JobStage::Executing)
    );
    // A second later the job is asked about again, and this time s2 answers.
    now += std::time::Duration::from_millis(1_100);
    let effects = core.handle(Event::Tick, now);
    assert_eq!(peer_asks(&effects), vec![vec![job.clone()]]);
    let effects = core.handle(
        Event::JobsElsewhere {
            purpose: Elsewhere::PeerJoined,
            asked: vec![job.clone()],
            found: vec![(job.clone(), "s2".into())],
        },
        now,
    );
    assert!(peer_asks(&effects).is_empty());
    assert_eq!(
        core.job(&job).map(|j| j.record().stage),
        Some(JobStage::HandedOver)
    );
    // Settled: no more asks.
    now += std::time::Duration::from_secs(5);
    assert!(peer_asks(&core.handle(Event::Tick, now)).is_empty());
}

#[test]
fn a_peer_joined_ask_is_made_a_bounded_number_of_times() {
    let (mut core, job, mut now, _dir) = restarted_with_an_executing_job();
    let mut asked = 0;
    let mut effects = core.handle(
        Event::PeerToken {
            server: "s2".into(),
            present: true,
        },
        now,
    );
    for _ in 0..20 {
        let made = peer_asks(&effects).len();
        asked += made;
        if made > 0 {
            // Nobody holds it (its robot never came back anywhere).
            let _ = core.handle(
                Event::JobsElsewhere {
                    purpose: Elsewhere::PeerJoined,
                    asked: vec![job.clone()],
                    found: Vec::new(),
                },
                now,
            );
        }
        now += std::time::Duration::from_millis(1_100);
        effects = core.handle(Event::Tick, now);
    }
    assert_eq!(asked, 4, "the job was asked about {asked} times");
}
