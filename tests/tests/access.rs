//! Access control over real Zenoh on loopback: parties authenticate with user/password and the
//! router's rules give each robot only its own keys. Robot r2 impersonating r1 (publishing on
//! r1's uplink, reading r1's downlink, faking r1's liveliness or the server's monitoring) is
//! refused and nothing of r1's changes; a wrong password cannot connect at all.

use std::time::Duration;

use osvp_tests::{hello_bytes, SERVER};
use planner_server::server::access::AccessConfig;
use planner_server::server::start;
use protocol::keys;
use protocol::messages::{self, JobStage, Message};
use robot_agent::agent::{client_config_as, open_client_with};
use zenoh::Wait;

fn open_as(endpoint: &str, user: &str, password: &str) -> zenoh::Session {
    let config = client_config_as(&[endpoint.to_string()], Some((user, password))).expect("config");
    open_client_with(config, Duration::from_secs(10)).expect("authenticated session")
}

#[test]
fn robot_r2_impersonating_r1_is_refused_and_nothing_of_r1_changes() {
    let state = tempfile::tempdir().expect("tempdir");
    let users = state.path().join("users.txt");
    std::fs::write(
        &users,
        "r1:pw-one\nr2:pw-two\nmon:pw-mon\nrobot0:pw-zero\nw1:pw-worker\n",
    )
    .expect("users");
    let endpoint = osvp_tests::free_loopback_endpoint();
    let mut config = osvp_tests::test_server_config(&endpoint, &state.path().join("server"));
    config.access = Some(AccessConfig {
        users_file: users,
        robots: vec!["r1".into(), "r2".into(), "robot0".into()],
        workers: vec!["w1".into()],
        monitors: vec!["mon".into()],
        ..AccessConfig::default()
    });
    let server = start(config).expect("server starts");
    let r1 = open_as(&endpoint, "r1", "pw-one");
    let r2 = open_as(&endpoint, "r2", "pw-two");
    let mon = open_as(&endpoint, "mon", "pw-mon");

    // r1 works as usual.
    let r1_down = r1
        .declare_subscriber(keys::robot_downlink("r1", SERVER).expect("key"))
        .wait()
        .expect("subscriber");
    // r2 tries to read r1's downlink, to fake r1's token and the server's status.
    let spy = r2
        .declare_subscriber(keys::robot_downlink("r1", SERVER).expect("key"))
        .wait()
        .expect("declaring is local; the router drops it");
    let fake_token = r2
        .liveliness()
        .declare_token(keys::agent_liveliness("r1").expect("key"))
        .wait()
        .expect("token");
    let fake_status = r2
        .declare_queryable(keys::server_status(SERVER).expect("key"))
        .callback(|q| {
            let _ = q
                .reply(keys::server_status(SERVER).expect("key"), "{\"fake\":true}")
                .wait();
        })
        .wait()
        .expect("queryable");
    std::thread::sleep(Duration::from_millis(500));
    r1.put(
        keys::robot_uplink("r1", SERVER).expect("key"),
        hello_bytes("r1"),
    )
    .wait()
    .expect("put");
    let ack = r1_down
        .recv_timeout(Duration::from_secs(10))
        .expect("channel")
        .expect("r1 gets its ack");
    let job = match messages::decode(&ack.payload().to_bytes()).expect("decodes") {
        Message::HelloAck { job, .. } => job,
        other => panic!("expected an ack, got {other:?}"),
    };

    // r2 acts as r1: a new hello (would supersede r1's job), a cancel, garbage.
    let r1_up = keys::robot_uplink("r1", SERVER).expect("key");
    r2.put(&r1_up, hello_bytes("r1"))
        .wait()
        .expect("put is local");
    let cancel = messages::encode(&Message::Cancel {
        job: job.clone(),
        reason: "impersonation".into(),
    })
    .expect("encodes");
    r2.put(&r1_up, cancel).wait().expect("put is local");
    r2.put(&r1_up, vec![0xff; 16]).wait().expect("put is local");
    std::thread::sleep(Duration::from_millis(800));

    // r2's token for r1 never reached the server (r1 itself declared none): the router's rules
    // refused it, so r1 does not look alive through r2.
    let r1_entry = server
        .status()
        .robots
        .into_iter()
        .find(|r| r.robot == "r1")
        .expect("r1 is in the status");
    assert!(
        !r1_entry.alive,
        "r2's liveliness token for r1 reached the server: {r1_entry:?}"
    );
    let jobs = server.jobs();
    assert_eq!(jobs.len(), 1, "no job was created or superseded: {jobs:?}");
    assert_eq!(jobs[0].job, job);
    assert_eq!(jobs[0].stage, JobStage::Localize, "{jobs:?}");
    assert_eq!(jobs[0].error, None);
    // Nothing of r1's reached r2, while r1 still hears from the server.
    r1.put(&r1_up, vec![0xff; 8]).wait().expect("put");
    let reply = r1_down
        .recv_timeout(Duration::from_secs(10))
        .expect("channel")
        .expect("r1 gets the error reply to its bad message");
    assert!(matches!(
        messages::decode(&reply.payload().to_bytes()),
        Ok(Message::Error { .. })
    ));
    assert!(
        r1_down.try_recv().expect("channel").is_none(),
        "no reply to r2's attempts"
    );
    assert!(
        spy.try_recv().expect("channel").is_none(),
        "r2 read nothing of r1's downlink"
    );
    // Monitoring answers only from the server; r2's fake queryable never declared.
    let replies = mon
        .get(keys::server_status(SERVER).expect("key"))
        .timeout(Duration::from_secs(3))
        .wait()
        .expect("query");
    let mut bodies = Vec::new();
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            bodies.push(String::from_utf8_lossy(&sample.payload().to_bytes()).to_string());
        }
    }
    assert_eq!(bodies.len(), 1, "{bodies:?}");
    assert!(!bodies[0].contains("fake"), "{bodies:?}");
    drop(fake_token);
    drop(fake_status);

    // r2 is still a robot in its own right.
    let r2_down = r2
        .declare_subscriber(keys::robot_downlink("r2", SERVER).expect("key"))
        .wait()
        .expect("subscriber");
    std::thread::sleep(Duration::from_millis(300));
    r2.put(
        keys::robot_uplink("r2", SERVER).expect("key"),
        hello_bytes("r2"),
    )
    .wait()
    .expect("put");
    let ack = r2_down
        .recv_timeout(Duration::from_secs(10))
        .expect("channel")
        .expect("r2 gets its own ack");
    assert!(matches!(
        messages::decode(&ack.payload().to_bytes()),
        Ok(Message::HelloAck { .. })
    ));

    // A wrong password does not connect.
    let wrong =
        client_config_as(std::slice::from_ref(&endpoint), Some(("r1", "guess"))).expect("config");
    assert!(
        zenoh::open(wrong).wait().is_err(),
        "a wrong password is refused"
    );

    // A whole job under the same rules: a simulated arm authenticated as robot0 and a worker
    // authenticated as w1 (their rules are enough for every step).
    let out = tempfile::tempdir().expect("tempdir");
    let mut worker = sim_agent::diffusion_worker::WorkerConfig::new(
        vec![endpoint.clone()],
        "w1",
        out.path().join("world"),
    );
    worker.delay = Duration::from_millis(50);
    worker.password = Some("pw-worker".into());
    let worker = sim_agent::diffusion_worker::start_worker(worker).expect("worker");
    let mut fleet = osvp_tests::test_fleet_config(&endpoint, 1, out.path());
    fleet.test_views = 0;
    fleet.passwords.insert("robot0".into(), "pw-zero".into());
    let results = sim_agent::fleet::run_fleet(&fleet);
    assert_eq!(results[0].error, None);
    assert_eq!(results[0].proxy_backend.as_deref(), Some("worker:w1"));
    assert!(
        results[0].stage_ms.is_some(),
        "robot0 may read its job record"
    );
    worker.stop();
    // Monitoring tells a robot only about its own jobs: r2 (whose job is open) reads its own
    // record, nothing of robot0's and no server status; the monitor reads everything.
    let answered = |session: &zenoh::Session, key: String| -> Vec<String> {
        let replies = session
            .get(key)
            .timeout(Duration::from_secs(2))
            .wait()
            .expect("query");
        std::iter::from_fn(|| replies.recv().ok())
            .filter_map(|r| r.result().ok().map(|s| s.key_expr().as_str().to_string()))
            .collect()
    };
    let r2_sees = answered(&r2, keys::all_server_jobs());
    assert!(
        r2_sees.is_empty(),
        "a wildcard over every robot's jobs answered r2: {r2_sees:?}"
    );
    let r2_own = answered(&r2, keys::robot_jobs_on_any_server("r2").expect("key"));
    assert_eq!(r2_own.len(), 1, "r2 reads its own job: {r2_own:?}");
    let robot0 = answered(&r2, keys::robot_jobs_on_any_server("robot0").expect("key"));
    assert!(robot0.is_empty(), "r2 read robot0's job: {robot0:?}");
    let status = answered(&r2, keys::server_status(SERVER).expect("key"));
    assert!(status.is_empty(), "r2 read the server status");
    let all = answered(&mon, keys::all_server_jobs());
    assert!(all.len() >= 2, "the monitor reads every job: {all:?}");

    drop((r1_down, spy, r2_down));
    for s in [r1, r2, mon] {
        let _ = s.close().wait();
    }
    server.stop();
}
