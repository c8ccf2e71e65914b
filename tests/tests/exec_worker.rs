//! The exec worker end to end over real Zenoh on loopback: the planning server, the product's
//! `planner_server worker --exec` binary in its own process running a real command per
//! request, and simulated arms.
//! - Every job of a fleet completes with the proxy built by the command (a stand-in model that
//!   returns the true object in a random canonical pose, so every proxy is registered), and the
//!   job records say `worker:<id>` and the IoU.
//! - A robot that dies while its proxy is being built has its job cancelled, and the
//!   cancellation reaches the worker: the command is killed.
//! - A worker that stops reporting progress (frozen with SIGSTOP) is given up after the stall
//!   timeout, counted in the status, and the job finishes on the fallback.

use std::path::Path;
use std::time::{Duration, Instant};

use osvp_tests::{wait_until, Node};
use planner_server::server::start;
use protocol::messages::JobStage;

const NODE: &str = env!("CARGO_BIN_EXE_osvp_node");

fn exec_worker(endpoint: &str, id: &str, slots: &str, script: &str, dir: &Path) -> Node {
    let work = dir.join(format!("{id}-work"));
    let bin = osvp_tests::workspace_binary("planner_server");
    Node::spawn(
        bin.to_str().expect("utf-8 path"),
        &[
            "worker",
            "--connect",
            endpoint,
            "--id",
            id,
            "--slots",
            slots,
            "--heartbeat",
            "300ms",
            "--exec",
            script,
            "--work-dir",
            work.to_str().expect("utf-8 path"),
        ],
        &dir.join(format!("{id}.log")),
    )
}

/// Waits until the server lists the worker `id` (its token and slots arrived).
fn wait_for_worker(server: &planner_server::server::ServerHandle, id: &str) {
    wait_until(Duration::from_secs(30), "the worker registered", || {
        server
            .status()
            .workers
            .iter()
            .find(|w| w.worker == id)
            .cloned()
    });
}

fn process_alive(pid: &str) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| !stat.contains(") Z "))
}

#[test]
fn an_exec_worker_builds_every_proxy_of_a_fleet() {
    let state = tempfile::tempdir().expect("tempdir");
    let out = tempfile::tempdir().expect("tempdir");
    let endpoint = osvp_tests::free_loopback_endpoint();
    let server =
        start(osvp_tests::test_server_config(&endpoint, state.path())).expect("server starts");
    let fleet_out = out.path().join("fleet");
    let world = fleet_out.join("world");
    let script = format!(
        "echo progress 0.05; sleep 1; exec '{NODE}' canonical-model --world '{}'",
        world.display()
    );
    let worker = exec_worker(&endpoint, "gpu0", "2", &script, out.path());
    wait_until(
        Duration::from_secs(30),
        "the worker and its 2 slots",
        || {
            server
                .status()
                .workers
                .iter()
                .find(|w| w.worker == "gpu0" && w.slots == 2)
                .cloned()
        },
    );
    let fleet = osvp_tests::test_fleet_config(&endpoint, 2, &fleet_out);
    let t = Instant::now();
    let results = sim_agent::fleet::run_fleet(&fleet);
    let wall = t.elapsed().as_secs_f64();
    assert_eq!(results.len(), 2);
    for r in &results {
        assert_eq!(r.error, None, "{}: {}", r.robot, worker.log_tail());
        assert_eq!(
            r.proxy_backend.as_deref(),
            Some("worker:gpu0"),
            "{}",
            r.robot
        );
    }
    let jobs = server.jobs();
    assert_eq!(jobs.len(), 2);
    for j in &jobs {
        assert_eq!(j.stage, JobStage::Done, "{j:?}");
        assert_eq!(j.proxy_backend.as_deref(), Some("worker:gpu0"));
        assert!(j.proxy_attempts.is_empty(), "{:?}", j.proxy_attempts);
        let iou = j.proxy_iou.expect("the IoU in the job record");
        assert!(iou >= 0.9, "{}: registered IoU {iou}", j.job);
        eprintln!(
            "{} ({}): proxy by {} with IoU {iou:.3} in {:.1} s, job {:.1} s",
            j.job,
            j.robot,
            j.proxy_backend.as_deref().unwrap_or(""),
            j.times.proxy_ms / 1e3,
            j.times.total_ms / 1e3
        );
    }
    eprintln!("fleet of 2 with the exec worker: {wall:.1} s");
    let status = server.status();
    assert_eq!(status.completed, 2);
    let w = status
        .workers
        .iter()
        .find(|w| w.worker == "gpu0")
        .expect("the worker");
    assert_eq!((w.succeeded, w.failed, w.in_flight), (2, 0, 0));
    assert_eq!(w.backend.as_deref(), Some("exec"));
    server.stop();
}

#[test]
fn a_cancelled_job_kills_the_workers_command() {
    let state = tempfile::tempdir().expect("tempdir");
    let out = tempfile::tempdir().expect("tempdir");
    let endpoint = osvp_tests::free_loopback_endpoint();
    let server =
        start(osvp_tests::test_server_config(&endpoint, state.path())).expect("server starts");
    let pids = out.path().join("pids");
    std::fs::create_dir_all(&pids).expect("pids dir");
    // A slow model: records its process and a background child, then runs for minutes.
    let script = format!(
        "sleep 120 & echo $! > '{p}/child'; echo $$ > '{p}/main'; echo progress 0.1; wait",
        p = pids.display()
    );
    let _worker = exec_worker(&endpoint, "gpu0", "1", &script, out.path());
    wait_for_worker(&server, "gpu0");
    let fleet_out = out.path().join("fleet");
    let mut robot = Node::robot(
        NODE,
        &endpoint,
        "r1",
        &fleet_out,
        &out.path().join("robot.log"),
    );
    let job = wait_until(Duration::from_secs(120), "the command running", || {
        let status = server.status();
        let w = status.workers.iter().find(|w| w.worker == "gpu0")?;
        let running = w.jobs.first()?;
        (running.progress >= 0.1 && pids.join("child").exists()).then(|| running.job.clone())
    });
    let main = std::fs::read_to_string(pids.join("main")).expect("main pid");
    let child = std::fs::read_to_string(pids.join("child")).expect("child pid");
    assert!(process_alive(main.trim()) && process_alive(child.trim()));
    robot.kill();
    wait_until(Duration::from_secs(20), "the job cancelled", || {
        server
            .jobs()
            .into_iter()
            .find(|j| j.job == job && j.stage == JobStage::Cancelled)
    });
    wait_until(Duration::from_secs(10), "the command killed", || {
        (!process_alive(main.trim()) && !process_alive(child.trim())).then_some(())
    });
    wait_until(Duration::from_secs(10), "the worker free again", || {
        let status = server.status();
        let w = status.workers.iter().find(|w| w.worker == "gpu0")?;
        (w.in_flight == 0 && w.jobs.is_empty()).then_some(())
    });
    server.stop();
}

#[test]
fn a_frozen_worker_is_given_up_after_the_stall_timeout() {
    let state = tempfile::tempdir().expect("tempdir");
    let out = tempfile::tempdir().expect("tempdir");
    let endpoint = osvp_tests::free_loopback_endpoint();
    let mut config = osvp_tests::test_server_config(&endpoint, state.path());
    config.worker_stall_timeout_ms = 3_000;
    let server = start(config).expect("server starts");
    let pids = out.path().join("pids");
    std::fs::create_dir_all(&pids).expect("pids dir");
    let script = format!(
        "echo $$ > '{p}/main'; echo progress 0.1; sleep 60",
        p = pids.display()
    );
    let worker = exec_worker(&endpoint, "gpu0", "1", &script, out.path());
    wait_for_worker(&server, "gpu0");
    let fleet = osvp_tests::test_fleet_config(&endpoint, 1, &out.path().join("fleet"));
    let robots = std::thread::spawn(move || sim_agent::fleet::run_fleet(&fleet));
    wait_until(Duration::from_secs(120), "the command running", || {
        pids.join("main").exists().then_some(())
    });
    // Frozen: the process and its session stay (the token too), but nothing is reported.
    let stopped = std::process::Command::new("kill")
        .args(["-STOP", &worker.pid().to_string()])
        .status()
        .expect("kill -STOP");
    assert!(stopped.success());
    wait_until(Duration::from_secs(30), "the stall noticed", || {
        (server.status().proxy_retries.stalled == 1).then_some(())
    });
    // Thawed before its link lease runs out, it gets the server's cancellation.
    let _ = std::process::Command::new("kill")
        .args(["-CONT", &worker.pid().to_string()])
        .status();
    let results = robots.join().expect("fleet thread");
    assert_eq!(results[0].error, None);
    let backend = results[0].proxy_backend.clone().unwrap_or_default();
    assert!(
        backend.starts_with("hull (fallback: gpu0: no progress"),
        "{backend}"
    );
    let jobs = server.jobs();
    assert_eq!(jobs[0].stage, JobStage::Done);
    assert_eq!(
        jobs[0].proxy_attempts.len(),
        1,
        "{:?}",
        jobs[0].proxy_attempts
    );
    assert!(jobs[0].proxy_attempts[0].contains("Stalled"));
    assert_eq!(server.status().proxy_retries.stalled, 1);
    let main = std::fs::read_to_string(pids.join("main")).expect("main pid");
    // The worker was told to cancel; once it runs again the command is killed.
    wait_until(Duration::from_secs(15), "the command killed", || {
        (!process_alive(main.trim())).then_some(())
    });
    server.stop();
}
