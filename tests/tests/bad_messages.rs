//! Malformed, truncated, wrong-version and oversized messages on a robot's uplink get an error
//! reply on its downlink, and the server keeps serving: a valid hello still gets its ack.

use std::time::Duration;

use osvp_tests::hello;
use planner_server::server::{start, ServerConfig};
use protocol::keys;
use protocol::messages::{self, ErrorKind, Message};
use zenoh::Wait;

#[test]
fn bad_messages_get_error_replies_and_the_server_keeps_serving() {
    let state = tempfile::tempdir().expect("tempdir");
    let endpoint = osvp_tests::free_loopback_endpoint();
    let server = start(ServerConfig {
        server_id: Some(osvp_tests::SERVER.into()),
        listen: vec![endpoint.clone()],
        state_dir: state.path().to_path_buf(),
        ..ServerConfig::default()
    })
    .expect("server starts");
    let session =
        zenoh::open(robot_agent::agent::client_config(&[endpoint]).expect("client config"))
            .wait()
            .expect("client session");
    let robot = "probe";
    let down = session
        .declare_subscriber(keys::robot_downlink(robot, osvp_tests::SERVER).expect("key"))
        .wait()
        .expect("subscriber");
    std::thread::sleep(Duration::from_millis(300));
    let up = keys::robot_uplink(robot, osvp_tests::SERVER).expect("key");
    let hello = hello(robot);
    let valid = messages::encode(&hello).expect("encodes");
    let mut trailing = valid.clone();
    trailing.extend_from_slice(&[1, 2, 3]);
    let wrong_version =
        postcard::to_stdvec(&(messages::PROTOCOL_VERSION + 7, &hello)).expect("encodes");
    let cases: Vec<(Vec<u8>, ErrorKind)> = vec![
        (vec![0xff; 5], ErrorKind::BadMessage),
        (valid[..valid.len() / 2].to_vec(), ErrorKind::BadMessage),
        (trailing, ErrorKind::BadMessage),
        (wrong_version, ErrorKind::UnsupportedVersion),
        (
            vec![0u8; messages::MAX_MESSAGE_BYTES + 10],
            ErrorKind::BadMessage,
        ),
    ];
    for (bytes, expected) in cases {
        session
            .put(&up, bytes)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .expect("put");
        let sample = down
            .recv_timeout(Duration::from_secs(10))
            .expect("channel")
            .expect("an error reply");
        match messages::decode(&sample.payload().to_bytes()).expect("reply decodes") {
            Message::Error { kind, .. } => assert_eq!(kind, expected),
            other => panic!("expected an error, got {other:?}"),
        }
    }
    session.put(&up, valid).wait().expect("put");
    let sample = down
        .recv_timeout(Duration::from_secs(10))
        .expect("channel")
        .expect("an ack");
    assert!(matches!(
        messages::decode(&sample.payload().to_bytes()),
        Ok(Message::HelloAck { .. })
    ));
    drop(down);
    let _ = session.close().wait();
    server.stop();
}

/// At `max_active_jobs`, a hello from another robot is answered "busy, retry after"; the
/// accepted job is untouched.
#[test]
fn a_full_server_answers_busy_and_keeps_the_accepted_job() {
    let state = tempfile::tempdir().expect("tempdir");
    let endpoint = osvp_tests::free_loopback_endpoint();
    let mut config = osvp_tests::test_server_config(&endpoint, state.path());
    config.max_active_jobs = 1;
    let server = start(config).expect("server starts");
    let session = osvp_tests::client(&endpoint);
    let mut replies = Vec::new();
    for robot in ["first", "second"] {
        let down = session
            .declare_subscriber(keys::robot_downlink(robot, osvp_tests::SERVER).expect("key"))
            .wait()
            .expect("subscriber");
        std::thread::sleep(Duration::from_millis(200));
        let bytes = messages::encode(&hello(robot)).expect("encodes");
        session
            .put(
                keys::robot_uplink(robot, osvp_tests::SERVER).expect("key"),
                bytes,
            )
            .wait()
            .expect("put");
        let sample = down
            .recv_timeout(Duration::from_secs(10))
            .expect("channel")
            .expect("a reply");
        replies.push(messages::decode(&sample.payload().to_bytes()).expect("decodes"));
    }
    assert!(
        matches!(replies[0], Message::HelloAck { .. }),
        "{:?}",
        replies[0]
    );
    assert!(
        matches!(replies[1], Message::Busy { retry_after_ms } if retry_after_ms > 0),
        "{:?}",
        replies[1]
    );
    let jobs = server.jobs();
    assert_eq!(jobs.len(), 1);
    assert_eq!(jobs[0].robot, "first");
    // The monitoring snapshot is refreshed before the core's effects go out, so the status
    // read right after the reply already counts it.
    assert_eq!(server.status().busy_replies, 1);
    let _ = session.close().wait();
    server.stop();
}
