//! Faults over real Zenoh on loopback, with parties in their own processes (SIGKILLed):
//! a robot killed mid-job, the server killed mid-job and restarted on the same store, a
//! generative worker killed mid-request.

use std::time::{Duration, Instant};

use osvp_tests::{check_dataset, client, query_jobs, wait_until, Node};
use planner_server::server::start;
use protocol::messages::JobStage;
use zenoh::Wait;

const NODE: &str = env!("CARGO_BIN_EXE_osvp_node");

#[test]
fn a_killed_robot_has_its_job_cancelled_and_the_others_finish() {
    let state = tempfile::tempdir().expect("tempdir");
    let out = tempfile::tempdir().expect("tempdir");
    let endpoint = osvp_tests::free_loopback_endpoint();
    let server =
        start(osvp_tests::test_server_config(&endpoint, state.path())).expect("server starts");
    let victim_out = out.path().join("victim");
    let mut victim = Node::robot(
        NODE,
        &endpoint,
        "victim",
        &victim_out,
        &out.path().join("victim.log"),
    );
    let fleet = osvp_tests::test_fleet_config(&endpoint, 1, &out.path().join("fleet"));
    let others = std::thread::spawn(move || sim_agent::fleet::run_fleet(&fleet));
    let job = wait_until(Duration::from_secs(180), "the victim executing", || {
        server
            .jobs()
            .into_iter()
            .find(|j| j.robot == "victim" && j.stage == JobStage::Executing)
            .map(|j| j.job)
    });
    victim.kill();
    let killed = Instant::now();
    // Liveliness: the router sees the dead session's link close; the lease (10 s) bounds it.
    wait_until(
        Duration::from_secs(15),
        "the victim's job cancelled",
        || {
            server
                .jobs()
                .into_iter()
                .find(|j| j.job == job && j.stage == JobStage::Cancelled)
        },
    );
    eprintln!(
        "victim's job cancelled {:.2} s after the kill",
        killed.elapsed().as_secs_f64()
    );
    let results = others.join().expect("fleet thread");
    for r in &results {
        assert_eq!(r.error, None, "{}", r.robot);
    }
    let done = server
        .jobs()
        .iter()
        .filter(|j| j.stage == JobStage::Done)
        .count();
    assert_eq!(done, 1, "the other robot finished: {:?}", server.jobs());
    server.stop();
}

#[test]
fn a_killed_server_restarts_and_every_job_finishes_with_no_capture_lost_or_duplicated() {
    let state = tempfile::tempdir().expect("tempdir");
    let out = tempfile::tempdir().expect("tempdir");
    let endpoint = osvp_tests::free_loopback_endpoint();
    let state_arg = state.path().to_str().expect("utf-8 path").to_string();
    let args = [
        "server",
        "--listen",
        endpoint.as_str(),
        "--state-dir",
        state_arg.as_str(),
    ];
    let mut server = Node::spawn(NODE, &args, &out.path().join("server1.log"));
    let watch = client(&endpoint);
    let status_up = || osvp_tests::server_statuses(&watch).pop();
    wait_until(Duration::from_secs(30), "the server up", status_up);
    let fleet = osvp_tests::test_fleet_config(&endpoint, 2, &out.path().join("fleet"));
    let fleet_out = fleet.out.clone();
    let robots = std::thread::spawn(move || sim_agent::fleet::run_fleet(&fleet));
    wait_until(
        Duration::from_secs(180),
        "a job executing with a capture",
        || {
            query_jobs(&watch)
                .into_iter()
                .find(|j| j.stage == JobStage::Executing && j.captured >= 1)
        },
    );
    server.kill();
    eprintln!("server killed");
    std::thread::sleep(Duration::from_millis(1500));
    let server2 = Node::spawn(NODE, &args, &out.path().join("server2.log"));
    let results = robots.join().expect("fleet thread");
    for r in &results {
        assert_eq!(
            r.error,
            None,
            "{}; server log: {}",
            r.robot,
            server2.log_tail()
        );
        let report = r.report.as_ref().expect("report");
        eprintln!(
            "{}: {} captured, resumed {} times, {} re-uploads",
            r.robot, r.views_captured, report.resumes, report.reuploads
        );
        check_dataset(
            &fleet_out.join(&r.robot),
            "transforms.json",
            r.dataset_frames(),
        );
    }
    assert!(
        results
            .iter()
            .any(|r| r.report.as_ref().is_some_and(|rep| rep.resumes > 0)),
        "some agent rejoined the restarted server"
    );
    let jobs = query_jobs(&watch);
    assert_eq!(jobs.len(), 2, "{jobs:?}");
    for j in &jobs {
        // The server holds exactly the captures the robot took: none lost, none twice.
        let t = osvp_tests::check_done_job(j, &results);
        let r = results
            .iter()
            .find(|r| r.job.as_deref() == Some(j.job.as_str()))
            .expect("the job's robot");
        let local = protocol::dataset::read_transforms(&fleet_out.join(&r.robot)).expect("local");
        let local = local.split_frames(protocol::dataset::Split::Train);
        assert_eq!(t.frames.len(), local.len());
        for (a, b) in t.frames.iter().zip(local) {
            let close = a
                .transform_matrix
                .iter()
                .flatten()
                .zip(b.transform_matrix.iter().flatten())
                .all(|(x, y)| (x - y).abs() < 1e-6);
            assert!(close, "archive = the robot's own captures, in order");
        }
    }
    let _ = watch.close().wait();
    drop(server2);
}

#[test]
fn a_killed_worker_mid_request_falls_back_and_the_job_finishes() {
    let state = tempfile::tempdir().expect("tempdir");
    let out = tempfile::tempdir().expect("tempdir");
    let endpoint = osvp_tests::free_loopback_endpoint();
    let mut config = osvp_tests::test_server_config(&endpoint, state.path());
    config.worker_timeout_ms = 20_000;
    let server = start(config).expect("server starts");
    let world = out.path().join("fleet").join("world");
    let mut worker = Node::spawn(
        NODE,
        &[
            "worker",
            "--connect",
            &endpoint,
            "--id",
            "doomed",
            "--world",
            world.to_str().expect("utf-8 path"),
            "--delay-ms",
            "120000",
        ],
        &out.path().join("worker.log"),
    );
    wait_until(Duration::from_secs(30), "the worker registered", || {
        server
            .status()
            .workers
            .iter()
            .find(|w| w.worker == "doomed")
            .cloned()
    });
    let fleet = osvp_tests::test_fleet_config(&endpoint, 1, &out.path().join("fleet"));
    let robots = std::thread::spawn(move || sim_agent::fleet::run_fleet(&fleet));
    wait_until(Duration::from_secs(120), "a request on the worker", || {
        server
            .status()
            .workers
            .iter()
            .find(|w| w.in_flight > 0)
            .cloned()
    });
    worker.kill();
    let results = robots.join().expect("fleet thread");
    assert_eq!(results[0].error, None, "{}", worker.log_tail());
    let backend = results[0].proxy_backend.clone().unwrap_or_default();
    assert!(
        backend.starts_with("hull (fallback: doomed"),
        "the proxy fell back to hull: {backend}"
    );
    let jobs = server.jobs();
    assert_eq!(jobs.len(), 1);
    assert_eq!(jobs[0].stage, JobStage::Done);
    server.stop();
}
