//! Views failing during execution, over real Zenoh on loopback: the simulated arm stops three
//! of its motions halfway (as a real arm's protective stop does), each failed view makes the
//! agent ask for a re-plan, and the server sends the rest of the path re-solved without the
//! failed views. The job finishes; the failed views are neither captured nor planned again;
//! the dataset and the server's archive hold exactly the captures and pass the pose check.

use planner_server::server::start;
use protocol::messages::JobStage;

#[test]
fn views_that_fail_mid_execution_are_replanned_and_the_job_finishes() {
    let state = tempfile::tempdir().expect("tempdir");
    let out = tempfile::tempdir().expect("tempdir");
    let endpoint = osvp_tests::free_loopback_endpoint();
    let server =
        start(osvp_tests::test_server_config(&endpoint, state.path())).expect("server starts");
    let mut fleet = osvp_tests::test_fleet_config(&endpoint, 1, out.path());
    // Motions 0–1 go to the carving views, 2–4 to the references; the plan's start at 5. Its
    // 2nd, 4th and 5th motions fail (the last two in a row).
    fleet.failing_motions = vec![6, 8, 9];
    let results = sim_agent::fleet::run_fleet(&fleet);
    let [r] = results.as_slice() else {
        panic!("one robot: {results:?}");
    };
    assert_eq!(r.error, None, "{r:?}");
    // The three failed motions, and any view found unreachable on the way.
    assert!(r.views_unreachable >= 3, "the three failed views: {r:?}");
    assert_eq!(
        r.path_replans as usize, r.views_unreachable,
        "one re-plan per failed view"
    );
    assert_eq!(r.views_captured + r.views_unreachable, r.views_planned);
    let report = r.report.as_ref().expect("report");
    let mut seen = std::collections::BTreeSet::new();
    for capture in &report.captures {
        let p = capture.camera.world_from_camera.translation.vector;
        let key = [p.x, p.y, p.z].map(|c| (c * 1e6).round() as i64);
        assert!(seen.insert(key), "a view captured twice");
    }
    let dir = out.path().join(&r.robot);
    osvp_tests::check_dataset(&dir, "transforms.json", r.dataset_frames());

    let jobs = server.jobs();
    let [job] = jobs.as_slice() else {
        panic!("one job: {jobs:?}");
    };
    assert_eq!(job.stage, JobStage::Done);
    assert_eq!(job.replans, r.path_replans, "{job:?}");
    assert_eq!(job.unreachable.len(), r.views_unreachable, "{job:?}");
    assert_eq!(job.planned_views, r.views_planned);
    osvp_tests::check_done_job(job, &results);
    eprintln!(
        "{}: {} planned, {} captured, {} failed, {} re-plans",
        r.robot, r.views_planned, r.views_captured, r.views_unreachable, r.path_replans
    );
}
