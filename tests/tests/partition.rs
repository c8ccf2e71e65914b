//! A partition: server A is cut off (the one router joining it to server B and the robot is
//! SIGKILLed) while its robot executes. The robot hands its job over to B, but A, whose robot
//! loss grace outlasts the partition, still holds the job active. When the router comes back
//! and the servers meet again, A asks B and the robot, and drops its stale copy: the job ends
//! done on B and handed over on A, active on one server only.

use std::time::{Duration, Instant};

use osvp_tests::{client, wait_until, Node};
use protocol::keys;
use protocol::messages::JobStage;
use protocol::monitoring::JobRecord;
use zenoh::Wait;

const NODE: &str = env!("CARGO_BIN_EXE_osvp_node");

/// Two server ids under which `robot` starts its job on the first.
fn ids_for(robot: &str) -> (String, String) {
    for k in 0.. {
        let (a, b) = (format!("a{k}"), format!("b{k}"));
        if protocol::placement::server_for(robot, [a.as_str(), b.as_str()]) == Some(a.as_str()) {
            return (a, b);
        }
    }
    unreachable!("some ids place the robot on the first")
}

/// One server's record of a job, if that server answers.
fn record_on(session: &zenoh::Session, server: &str, robot: &str, job: &str) -> Option<JobRecord> {
    let key = keys::server_job(server, robot, job).ok()?;
    let replies = session
        .get(key)
        .timeout(Duration::from_secs(2))
        .wait()
        .ok()?;
    let reply = replies.recv().ok()?;
    let sample = reply.result().ok()?;
    serde_json::from_slice(&sample.payload().to_bytes()).ok()
}

#[test]
fn after_a_partition_heals_the_job_is_active_on_one_server_only() {
    let robot = "robot0";
    let (id_a, id_b) = ids_for(robot);
    let dir = tempfile::tempdir().expect("tempdir");
    let (ep_a, ep_r, ep_b) = (
        osvp_tests::free_loopback_endpoint(),
        osvp_tests::free_loopback_endpoint(),
        osvp_tests::free_loopback_endpoint(),
    );
    let state_a = dir.path().join("a").to_str().expect("utf-8").to_string();
    let state_b = dir.path().join("b").to_str().expect("utf-8").to_string();
    // A keeps a job whose robot it cannot see for longer than the partition lasts.
    let server_a = Node::spawn(
        NODE,
        &[
            "server",
            "--server-id",
            &id_a,
            "--listen",
            &ep_a,
            "--state-dir",
            &state_a,
            "--robot-loss-ms",
            "600000",
        ],
        &dir.path().join("a.log"),
    );
    let both = format!("{ep_a},{ep_b}");
    let relay_args = [
        "relay",
        "--listen",
        ep_r.as_str(),
        "--connect",
        both.as_str(),
    ];
    let mut relay = Node::spawn(NODE, &relay_args, &dir.path().join("relay1.log"));
    let server_b = Node::spawn(
        NODE,
        &[
            "server",
            "--server-id",
            &id_b,
            "--listen",
            &ep_b,
            "--state-dir",
            &state_b,
        ],
        &dir.path().join("b.log"),
    );
    let watch = client(&ep_b);
    // Each sees the other's liveliness token (the robot places its job by the tokens).
    wait_until(
        Duration::from_secs(30),
        "the servers seeing each other",
        || {
            let statuses = osvp_tests::server_statuses(&watch);
            let peered = statuses
                .iter()
                .filter(|v| v["peers"].as_array().is_some_and(|p| !p.is_empty()))
                .count();
            (peered == 2).then_some(())
        },
    );

    // The robot reaches A through the relay; without it, B directly.
    let mut fleet = osvp_tests::test_fleet_config(&ep_r, 1, &dir.path().join("fleet"));
    fleet.connect = vec![ep_r.clone(), ep_b.clone()];
    let run = std::thread::spawn(move || sim_agent::fleet::run_fleet(&fleet));
    let job = osvp_tests::wait_executing_on(&watch, &id_a, &run);
    let Some(job) = job else {
        let results = run.join().expect("fleet thread");
        let ended: Vec<_> = results
            .iter()
            .map(|r| (&r.job, &r.state, &r.error))
            .collect();
        panic!(
            "the robot ended before A's job executed: {ended:?}; A: {}; B: {}",
            server_a.log_tail(),
            server_b.log_tail()
        );
    };
    relay.kill();
    eprintln!("relay killed: {id_a} is cut off with {job}");
    wait_until(Duration::from_secs(60), "the job handed over to B", || {
        record_on(&watch, &id_b, robot, &job)
            .filter(|r| r.stage != JobStage::HandedOver)
            .map(drop)
    });
    let _relay = Node::spawn(NODE, &relay_args, &dir.path().join("relay2.log"));
    eprintln!("relay back: the servers meet again");
    let deadline = Instant::now() + Duration::from_secs(60);
    let on_a = loop {
        let record = record_on(&watch, &id_a, robot, &job);
        if let Some(r) = record.clone().filter(|r| r.stage == JobStage::HandedOver) {
            break r;
        }
        assert!(
            Instant::now() < deadline,
            "A kept its copy of the job after the servers met again: {record:?}; A: {}",
            server_a.log_tail()
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(
        on_a.handover
            .as_deref()
            .is_some_and(|h| h.contains("met again")),
        "{on_a:?}"
    );

    let results = run.join().expect("fleet thread");
    assert_eq!(results.len(), 1);
    let r = &results[0];
    assert_eq!(r.error, None, "B: {}", server_b.log_tail());
    let report = r.report.as_ref().expect("report");
    assert_eq!(report.server, id_b, "the job finished on B");
    assert!(report.handovers >= 1);
    let on_b = record_on(&watch, &id_b, robot, &job).expect("B's record");
    assert_eq!(on_b.stage, JobStage::Done);
    let on_a = record_on(&watch, &id_a, robot, &job).expect("A's record");
    assert_eq!(
        on_a.stage,
        JobStage::HandedOver,
        "A never took the job back"
    );
    let _ = watch.close().wait();
}
