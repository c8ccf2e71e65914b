//! Two planning servers joined into one Zenoh network share the robots (rendezvous hashing
//! over their liveliness tokens); one is SIGKILLed while its robots execute, they hand their
//! jobs over to the survivor and finish with no capture lost or duplicated; restarted, the
//! killed server marks those jobs handed over instead of resuming them. One generative worker,
//! connected to the survivor's router, serves both servers.

use std::time::Duration;

use osvp_tests::{check_dataset, client, query_jobs, wait_until, Node};
use protocol::messages::JobStage;
use zenoh::Wait;

const NODE: &str = env!("CARGO_BIN_EXE_osvp_node");

/// Two server ids under which the fleet's robots split over both servers (robots are named
/// `robot0..`), the first one holding at least one.
fn split_ids(robots: usize) -> (String, String) {
    for k in 0.. {
        let (a, b) = (format!("a{k}"), format!("b{k}"));
        let on_a = (0..robots)
            .filter(|r| {
                protocol::placement::server_for(&format!("robot{r}"), [a.as_str(), b.as_str()])
                    == Some(a.as_str())
            })
            .count();
        if on_a > 0 && on_a < robots {
            return (a, b);
        }
    }
    unreachable!("some ids split the robots")
}

fn server_args<'a>(
    id: &'a str,
    listen: &'a str,
    state: &'a str,
    connect: Option<&'a str>,
) -> Vec<&'a str> {
    let mut args = vec![
        "server",
        "--server-id",
        id,
        "--listen",
        listen,
        "--state-dir",
        state,
        // Robots connected through the killed router reconnect to the survivor meanwhile.
        "--robot-loss-ms",
        "8000",
        "--resume-grace-ms",
        "1500",
    ];
    if let Some(c) = connect {
        args.extend(["--connect", c]);
    }
    args
}

#[test]
fn a_killed_servers_robots_move_to_the_survivor_and_finish() {
    let robots = 4;
    let (id_a, id_b) = split_ids(robots);
    let dir = tempfile::tempdir().expect("tempdir");
    let (ep_a, ep_b) = (
        osvp_tests::free_loopback_endpoint(),
        osvp_tests::free_loopback_endpoint(),
    );
    let state_a = dir.path().join("a").to_str().expect("utf-8").to_string();
    let state_b = dir.path().join("b").to_str().expect("utf-8").to_string();
    let args_a = server_args(&id_a, &ep_a, &state_a, None);
    let mut server_a = Node::spawn(NODE, &args_a, &dir.path().join("a1.log"));
    let server_b = Node::spawn(
        NODE,
        &server_args(&id_b, &ep_b, &state_b, Some(&ep_a)),
        &dir.path().join("b.log"),
    );
    let watch = client(&ep_b);
    let servers_up = || (osvp_tests::server_statuses(&watch).len() == 2).then_some(());
    wait_until(
        Duration::from_secs(30),
        "both servers answering",
        servers_up,
    );
    let world = dir.path().join("fleet").join("world");
    let mut worker =
        sim_agent::diffusion_worker::WorkerConfig::new(vec![ep_b.clone()], "w1", world);
    worker.delay = Duration::from_millis(100);
    let worker = sim_agent::diffusion_worker::start_worker(worker).expect("worker starts");
    // Both servers see the worker, A through B's router.
    let both_see_it = || {
        let seeing = osvp_tests::server_statuses(&watch)
            .into_iter()
            .filter(|v| {
                v["workers"]
                    .as_array()
                    .is_some_and(|w| w.iter().any(|w| w["worker"] == "w1"))
            })
            .count();
        (seeing == 2).then_some(())
    };
    wait_until(
        Duration::from_secs(30),
        "both servers seeing the worker",
        both_see_it,
    );

    // Every robot connects through A first: A's death also moves their sessions. When every
    // job of a run lands on B, nothing of A is tested, and the fleet runs again.
    // The worker reads the objects of the fleet's world under this folder.
    let fleet_out = dir.path().join("fleet");
    let (run, _, _) = osvp_tests::run_until_executing_on(
        &watch,
        &id_a,
        3,
        |_| {
            let mut fleet = osvp_tests::test_fleet_config(&ep_a, robots, &fleet_out);
            fleet.connect = vec![ep_a.clone(), ep_b.clone()];
            // The arms move at a fifth of their speed, so A is killed while its jobs execute.
            fleet.motion_pace = 0.2;
            std::thread::spawn(move || sim_agent::fleet::run_fleet(&fleet))
        },
        |results| {
            let ended: Vec<_> = results
                .iter()
                .map(|r| (&r.robot, &r.job, &r.state, &r.error))
                .collect();
            format!(
                "{ended:?}; A: {}; B: {}",
                server_a.log_tail(),
                server_b.log_tail()
            )
        },
    );
    let suffix_a = format!(".{id_a}");
    let on_a: Vec<String> = query_jobs(&watch)
        .into_iter()
        .filter(|j| j.job.ends_with(&suffix_a) && j.stage != JobStage::Done)
        .map(|j| j.job)
        .collect();
    server_a.kill();
    eprintln!("server {id_a} killed; its unfinished jobs: {on_a:?}");
    let results = run.join().expect("fleet thread");
    for r in &results {
        assert_eq!(r.error, None, "{}; B: {}", r.robot, server_b.log_tail());
        check_dataset(
            &fleet_out.join(&r.robot),
            "transforms.json",
            r.dataset_frames(),
        );
    }
    let moved: Vec<_> = results
        .iter()
        .filter(|r| r.job.as_ref().is_some_and(|j| on_a.contains(j)))
        .collect();
    assert!(!moved.is_empty());
    for r in &moved {
        let report = r.report.as_ref().expect("report");
        assert_eq!(report.server, id_b, "{} finished on the survivor", r.robot);
        assert!(report.handovers >= 1, "{} handed its job over", r.robot);
        eprintln!(
            "{}: {} captured, {} re-uploads after the handover",
            r.robot, r.views_captured, report.reuploads
        );
    }

    // A restarts on its store: the jobs its robots moved are marked handed over, not resumed.
    let _server_a = Node::spawn(NODE, &args_a, &dir.path().join("a2.log"));
    let jobs = wait_until(
        Duration::from_secs(60),
        "the restarted server marking the moved jobs",
        || {
            let jobs = query_jobs(&watch);
            let marked = on_a.iter().all(|job| {
                jobs.iter()
                    .any(|j| &j.job == job && j.stage == JobStage::HandedOver)
            });
            marked.then_some(jobs)
        },
    );
    // Every robot's job is done exactly once, holding exactly the robot's captures.
    for r in &results {
        let job = r.job.as_deref().expect("job id");
        let done: Vec<_> = jobs
            .iter()
            .filter(|j| j.job == job && j.stage == JobStage::Done)
            .collect();
        assert_eq!(done.len(), 1, "{job}: {jobs:?}");
        osvp_tests::check_done_job(done[0], &results);
        // Jobs planned where they finished used the worker, whichever router it is on.
        if done[0].handover.is_none() {
            let backend = done[0].proxy_backend.as_deref().unwrap_or_default();
            assert!(backend.starts_with("worker:w1"), "{job}: {backend}");
        }
    }
    worker.stop();
    let _ = watch.close().wait();
    drop(server_b);
}

/// Servers of one site should share their planning settings; where they do not, a job handed
/// over starts over from the survivor's view space instead of failing.
#[test]
fn a_job_handed_to_a_server_with_other_settings_starts_over_there_and_finishes() {
    let (id_a, id_b) = split_ids(2);
    let robot = (0..2)
        .map(|r| format!("robot{r}"))
        .find(|r| {
            protocol::placement::server_for(r, [id_a.as_str(), id_b.as_str()])
                == Some(id_a.as_str())
        })
        .expect("a robot on A");
    let dir = tempfile::tempdir().expect("tempdir");
    let (ep_a, ep_b) = (
        osvp_tests::free_loopback_endpoint(),
        osvp_tests::free_loopback_endpoint(),
    );
    let state_a = dir.path().join("a").to_str().expect("utf-8").to_string();
    let state_b = dir.path().join("b").to_str().expect("utf-8").to_string();
    let mut server_a = Node::spawn(
        NODE,
        &server_args(&id_a, &ep_a, &state_a, None),
        &dir.path().join("a.log"),
    );
    let mut args_b = server_args(&id_b, &ep_b, &state_b, Some(&ep_a));
    args_b.extend(["--views", "80"]);
    let server_b = Node::spawn(NODE, &args_b, &dir.path().join("b.log"));
    let watch = client(&ep_b);
    let mismatch_seen = || {
        osvp_tests::server_statuses(&watch)
            .into_iter()
            .any(|v| {
                v["mismatched_peers"]
                    .as_array()
                    .is_some_and(|p| !p.is_empty())
            })
            .then_some(())
    };
    wait_until(
        Duration::from_secs(30),
        "the servers noticing their settings differ",
        mismatch_seen,
    );
    let endpoints = format!("{ep_a},{ep_b}");
    // When the job lands on B (see the test above), nothing is handed over: the robot runs
    // again, each run into its own folder.
    let fleet_out = |attempt: usize| dir.path().join(format!("fleet{attempt}"));
    let (run, job, attempt) = osvp_tests::run_until_executing_on(
        &watch,
        &id_a,
        3,
        |attempt| {
            let (out, robot, endpoints) = (fleet_out(attempt), robot.clone(), endpoints.clone());
            std::thread::spawn(move || osvp_tests::run_generated_robot(&endpoints, &robot, &out))
        },
        |summary| {
            format!(
                "{:?} {} {:?}; A: {}; B: {}",
                summary.job,
                summary.state,
                summary.error,
                server_a.log_tail(),
                server_b.log_tail()
            )
        },
    );
    server_a.kill();
    let summary = run.join().expect("robot thread");
    assert_eq!(summary.error, None, "B: {}", server_b.log_tail());
    let report = summary.report.as_ref().expect("report");
    assert_eq!(report.server, id_b);
    assert!(report.replans >= 1, "the job started over on B: {report:?}");
    check_dataset(
        &fleet_out(attempt).join(&robot),
        "transforms.json",
        summary.dataset_frames(),
    );
    let done = wait_until(Duration::from_secs(30), "the job done on B", || {
        query_jobs(&watch)
            .into_iter()
            .find(|j| j.job == job && j.stage == JobStage::Done)
    });
    assert!(
        done.handover
            .as_deref()
            .is_some_and(|h| h.contains("re-planned")),
        "{done:?}"
    );
    assert!(done.planned_views > 0 && done.captured == summary.views_captured);
    let _ = watch.close().wait();
}
