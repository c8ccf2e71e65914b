//! TLS on loopback (Zenoh's `transport_tls`) together with user/password authentication and
//! the access rules: the server listens only on `tls/localhost:PORT` with a certificate signed
//! by a test CA. A client that does not trust that CA, trusts another one, or speaks plain TCP
//! to the port cannot connect; a robot and a worker holding the CA and their passwords run a
//! whole job.

use std::path::{Path, PathBuf};
use std::time::Duration;

use osvp_tests::check_dataset;
use planner_server::server::access::{AccessConfig, TlsConfig};
use planner_server::server::start;
use protocol::messages::JobStage;
use robot_agent::agent::{client_config_as, with_tls_root_ca};
use zenoh::Wait;

/// A CA and a certificate for `localhost` signed by it; returns (CA, certificate, key) paths.
fn certificates(dir: &Path, name: &str) -> (PathBuf, PathBuf, PathBuf) {
    let mut ca_params = rcgen::CertificateParams::new(Vec::<String>::new()).expect("CA params");
    ca_params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    ca_params
        .distinguished_name
        .push(rcgen::DnType::CommonName, format!("osvp test CA {name}"));
    let ca_key = rcgen::KeyPair::generate().expect("CA key");
    let ca = ca_params.self_signed(&ca_key).expect("CA certificate");
    let params =
        rcgen::CertificateParams::new(vec!["localhost".to_string()]).expect("server params");
    let key = rcgen::KeyPair::generate().expect("server key");
    let cert = params.signed_by(&key, &ca, &ca_key).expect("signed");
    let paths = (
        dir.join(format!("{name}-ca.pem")),
        dir.join(format!("{name}-server.pem")),
        dir.join(format!("{name}-server-key.pem")),
    );
    std::fs::write(&paths.0, ca.pem()).expect("write CA");
    std::fs::write(&paths.1, cert.pem()).expect("write certificate");
    std::fs::write(&paths.2, key.serialize_pem()).expect("write key");
    paths
}

fn opens(config: zenoh::Config) -> bool {
    match zenoh::open(config).wait() {
        Ok(session) => {
            let _ = session.close().wait();
            true
        }
        Err(_) => false,
    }
}

#[test]
fn only_clients_trusting_the_servers_certificate_connect_and_a_job_runs_over_tls() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (ca, certificate, private_key) = certificates(dir.path(), "site");
    let (other_ca, _, _) = certificates(dir.path(), "other");
    let users = dir.path().join("users.txt");
    std::fs::write(&users, "robot0:pw-zero\nw1:pw-worker\nmon:pw-mon\n").expect("users");
    let port = osvp_tests::free_loopback_endpoint()
        .rsplit(':')
        .next()
        .expect("port")
        .to_string();
    let endpoint = format!("tls/localhost:{port}");
    let mut config = osvp_tests::test_server_config(&endpoint, &dir.path().join("server"));
    config.tls = Some(TlsConfig {
        certificate,
        private_key,
        root_ca: None,
    });
    config.access = Some(AccessConfig {
        users_file: users,
        robots: vec!["robot0".into()],
        workers: vec!["w1".into()],
        monitors: vec!["mon".into()],
        ..AccessConfig::default()
    });
    let server = start(config).expect("server starts");
    let connect = vec![endpoint.clone()];
    let as_monitor = || client_config_as(&connect, Some(("mon", "pw-mon"))).expect("config");

    // Refused: no CA (WebPKI roots do not know the test CA), another CA, plain TCP.
    assert!(!opens(as_monitor()), "a client without the CA connects");
    let other = with_tls_root_ca(as_monitor(), &other_ca).expect("config");
    assert!(!opens(other), "a client trusting another CA connects");
    let plain = client_config_as(&[format!("tcp/localhost:{port}")], Some(("mon", "pw-mon")))
        .expect("config");
    assert!(!opens(plain), "plain TCP to the TLS port connects");
    assert!(
        with_tls_root_ca(as_monitor(), &dir.path().join("missing.pem")).is_err(),
        "a missing CA file is a configuration error"
    );
    // Accepted: the CA and the monitor's password; monitoring answers over TLS.
    let trusted = with_tls_root_ca(as_monitor(), &ca).expect("config");
    let monitor = zenoh::open(trusted)
        .wait()
        .expect("a trusting client connects");
    let status = protocol::keys::server_status(osvp_tests::SERVER).expect("key");
    let replies = monitor
        .get(status)
        .timeout(Duration::from_secs(5))
        .wait()
        .expect("query");
    let reply = replies.recv().expect("a status reply");
    assert!(reply.result().is_ok());

    // A whole job over TLS: the worker and the robot authenticate and trust the CA.
    let out = dir.path().join("fleet");
    let mut worker =
        sim_agent::diffusion_worker::WorkerConfig::new(connect.clone(), "w1", out.join("world"));
    worker.password = Some("pw-worker".into());
    worker.tls_root_ca = Some(ca.clone());
    let worker = sim_agent::diffusion_worker::start_worker(worker).expect("worker starts");
    let mut fleet = osvp_tests::test_fleet_config(&endpoint, 1, &out);
    fleet.passwords.insert("robot0".into(), "pw-zero".into());
    fleet.tls_root_ca = Some(ca);
    let results = sim_agent::fleet::run_fleet(&fleet);
    assert_eq!(results[0].error, None);
    check_dataset(
        &out.join("robot0"),
        "transforms.json",
        results[0].dataset_frames(),
    );
    let jobs = server.jobs();
    assert_eq!(jobs.len(), 1);
    assert_eq!(jobs[0].stage, JobStage::Done);
    assert!(
        jobs[0]
            .proxy_backend
            .as_deref()
            .is_some_and(|b| b.starts_with("worker:w1")),
        "the worker served over TLS: {:?}",
        jobs[0].proxy_backend
    );
    worker.stop();
    let _ = monitor.close().wait();
    server.stop();
}
