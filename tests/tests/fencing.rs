//! Fencing: a second server with the id of a live one refuses to start (both would act on
//! every message of its robots); the first keeps serving.

use osvp_tests::{free_loopback_endpoint, test_server_config};

#[test]
fn a_second_server_with_a_live_servers_id_refuses_to_start() {
    let state_a = tempfile::tempdir().expect("tempdir");
    let state_b = tempfile::tempdir().expect("tempdir");
    let endpoint_a = free_loopback_endpoint();
    let endpoint_b = free_loopback_endpoint();
    let a = planner_server::server::start(test_server_config(&endpoint_a, state_a.path()))
        .expect("first server");
    let mut config_b = test_server_config(&endpoint_b, state_b.path());
    config_b.connect = vec![endpoint_a.clone()];
    assert_eq!(config_b.server_id.as_deref(), Some(a.server_id()));
    let refused = planner_server::server::start(config_b.clone());
    let Err(e) = refused else {
        panic!("two live servers with the id {}", a.server_id());
    };
    assert!(e.to_string().contains("already has the id"), "{e}");
    // With its own id it joins.
    config_b.server_id = Some("s2".into());
    let b = planner_server::server::start(config_b).expect("second server, own id");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while !b.status().peers.contains(&a.server_id().to_string()) {
        assert!(std::time::Instant::now() < deadline, "s2 never saw s1");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    assert_eq!(a.status().server, a.server_id());
}
