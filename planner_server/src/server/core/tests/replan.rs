//! Re-plans after views fail during execution, without Zenoh.

use protocol::messages::{JobStage, Message};

use super::Harness;
use crate::server::core::{Effect, Event, Work, WorkDone};

fn replan_request(job: &str, revision: u32, attempted: u32, failed: Vec<u32>) -> Message {
    Message::ReplanRequest {
        job: job.into(),
        revision,
        attempted,
        failed,
    }
}

#[test]
fn failed_views_are_replanned_with_them_excluded_and_the_captures_fixed() {
    let mut h = Harness::new();
    let (job, candidates, path) = h.reach_executing("r1");
    assert!(path.len() >= 3, "a plan long enough to fail in: {path:?}");
    // The first view captured, the second failed.
    let capture = h.capture(&candidates[path[0] as usize]);
    h.send(
        "r1",
        &Message::CaptureUpload {
            job: job.clone(),
            sequence: 0,
            view: path[0],
            capture,
        },
    );
    h.run_work = false;
    let request = replan_request(&job, 0, 2, vec![path[1]]);
    h.send("r1", &request);
    let Some(Effect::Work(work)) = h.held.pop_front() else {
        panic!("no re-plan work: {:?}", h.take_sent());
    };
    let Work::Plan { config, .. } = &*work else {
        panic!("not a plan");
    };
    let allowed = config.allowed.as_ref().expect("a reachability mask");
    assert!(!allowed[path[1] as usize], "the failed view is excluded");
    assert!(allowed[path[0] as usize]);
    for fixed in [0, 7, 14, path[0]] {
        assert!(
            config.fixed_views.contains(&(fixed as usize)),
            "view {fixed} is captured: fixed in {:?}",
            config.fixed_views
        );
    }
    assert_eq!(
        config.start_view,
        Some(path[0] as usize),
        "from where the arm stands"
    );
    // The same request again while it is being solved is not solved twice.
    h.send("r1", &request);
    assert!(h.held.iter().all(|e| !matches!(e, Effect::Work(_))));
    assert!(h.take_sent().is_empty());

    let first_report = h
        .core
        .job(&job)
        .and_then(|j| j.record().plan.clone())
        .expect("the first plan's report");
    let covering_runs = h.core.status(h.now).latency["covering"].count;
    let done = work.run();
    let replan_report = match &done {
        WorkDone::Planned {
            result: Some(Ok((_, _, report))),
            ..
        } => (**report).clone(),
        _ => panic!("the re-plan failed"),
    };
    assert_ne!(replan_report, first_report);
    h.feed(Event::Done(done));
    // The record and the status describe the plan the robot follows now.
    assert_eq!(
        h.core.job(&job).and_then(|j| j.record().plan.clone()),
        Some(replan_report),
        "the record keeps the first plan's report"
    );
    assert_eq!(
        h.core.status(h.now).latency["covering"].count,
        covering_runs + 1
    );
    let sent = h.take_sent();
    let (new_path, poses) = match sent.as_slice() {
        [(
            r,
            Message::Replanned {
                revision: 1,
                path,
                poses,
                ..
            },
        )] if r == "r1" => (path.clone(), poses.clone()),
        other => panic!("expected revision 1, got {other:?}"),
    };
    assert_eq!(
        new_path[..2],
        path[..2],
        "the attempted views keep their places"
    );
    let rest = &new_path[2..];
    assert!(
        !rest.contains(&path[1]),
        "the failed view is not planned again"
    );
    for v in [0, 7, 14, path[0]] {
        assert!(
            !rest.contains(&v),
            "captured view {v} visited again: {new_path:?}"
        );
    }
    let mut unique = rest.to_vec();
    unique.sort_unstable();
    unique.dedup();
    assert_eq!(unique.len(), rest.len(), "no view twice: {rest:?}");
    for (&v, pose) in new_path.iter().zip(&poses) {
        let pose = pose.isometry().expect("pose");
        let candidate = &candidates[v as usize];
        assert!((pose.translation.vector - candidate.translation.vector).norm() < 1e-9);
    }
    let record = h.core.job(&job).expect("job").record().clone();
    assert_eq!(record.replans, 1);
    assert_eq!(record.unreachable, vec![path[1]]);
    assert_eq!(record.planned_views, new_path.len());

    // Replayed after a resume, the request gets the revision the server holds.
    h.send("r1", &request);
    let sent = h.take_sent();
    assert!(
        matches!(sent.as_slice(), [(_, Message::Replanned { revision: 1, path: p, .. })] if *p == new_path),
        "{sent:?}"
    );
    // A resuming agent gets the latest revision.
    let hello = h.hello("r1", Some(job.clone()));
    h.send("r1", &hello);
    let sent = h.take_sent();
    assert!(
        sent.iter().any(
            |(_, m)| matches!(m, Message::Replanned { revision: 1, path: p, .. } if *p == new_path)
        ),
        "{sent:?}"
    );
    // A request naming a view it did not attempt is refused.
    let other = (0..candidates.len() as u32)
        .find(|v| !path[..2].contains(v))
        .expect("a view not attempted");
    h.send("r1", &replan_request(&job, 1, 2, vec![other]));
    let sent = h.take_sent();
    assert!(
        matches!(sent.as_slice(), [(_, Message::Error { .. })]),
        "{sent:?}"
    );

    // The new remainder's captures are accepted (sequence = position in the path) and the job
    // finishes.
    h.run_work = true;
    for (sequence, &view) in new_path.iter().enumerate().skip(2) {
        let capture = h.capture(&candidates[view as usize]);
        h.send(
            "r1",
            &Message::CaptureUpload {
                job: job.clone(),
                sequence: sequence as u32,
                view,
                capture,
            },
        );
    }
    assert!(
        super::error_kinds(&h.take_sent()).is_empty(),
        "uploads of the re-planned path refused"
    );
    h.run_work = false;
    h.send(
        "r1",
        &Message::ExecutionDone {
            job: job.clone(),
            captured: new_path.len() as u32 - 1,
            unreachable: vec![path[1]],
        },
    );
    // The agent's journal replays its answered request on every resume: while the archive is
    // written, and once the job is Done, that is no error (the agent would fail the job).
    h.send("r1", &request);
    assert!(
        super::error_kinds(&h.take_sent()).is_empty(),
        "a replayed re-plan request refused while archiving"
    );
    h.run_held();
    assert_eq!(h.stage(&job), Some(JobStage::Done));
    h.take_sent();
    h.send("r1", &request);
    assert!(
        super::error_kinds(&h.take_sent()).is_empty(),
        "a replayed re-plan request refused once Done"
    );
    let record = h.core.job(&job).expect("job").record().clone();
    assert_eq!(record.captured, new_path.len() - 1);
    let dataset = record.dataset.expect("archived");
    let transforms: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dataset.join("transforms.json")).expect("transforms.json"),
    )
    .expect("json");
    let frames = transforms["frames"].as_array().expect("frames").len();
    assert_eq!(frames, 3 + new_path.len() - 1, "references + captures");
}
