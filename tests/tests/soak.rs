//! Soak: a fleet runs several jobs per robot while faults are injected — a robot process
//! SIGKILLed mid-job, the server SIGKILLed and restarted on its store, the generative worker
//! SIGKILLed (and a new one started), and a fraction of capture uploads dropped. Afterwards
//! every job the server acknowledged is done or cleanly failed/cancelled, every done job's
//! archive holds exactly the captures its robot took, and the server's memory stays flat.
//!
//! Bounded for CI (4 robots × 2 jobs); a longer run:
//! `OSVP_SOAK_ROBOTS=16 OSVP_SOAK_JOBS=3 cargo test --release -p osvp_tests --test soak`.

use std::time::{Duration, Instant};

use osvp_tests::{client, query_jobs, wait_until, Node};
use protocol::messages::JobStage;

const NODE: &str = env!("CARGO_BIN_EXE_osvp_node");

/// The bound on the restarted server's resident-memory growth per job it saw (allocator and
/// warm-up included; 2.6 MiB measured). The exact part of "memory flat" is the server's own
/// count of what it holds: after the run, no capture and no localization (a server that kept
/// them — checked by disabling the release — holds 146 captures and 9 localizations here).
const MAX_GROWTH_MIB_PER_JOB: f64 = 8.0;

fn env_or(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

#[test]
fn a_fleet_survives_kills_restarts_and_drops_without_losing_a_job() {
    let robots = env_or("OSVP_SOAK_ROBOTS", 4);
    let jobs = env_or("OSVP_SOAK_JOBS", 2);
    let state = tempfile::tempdir().expect("tempdir");
    let out = tempfile::tempdir().expect("tempdir");
    let endpoint = osvp_tests::free_loopback_endpoint();
    let state_arg = state.path().to_str().expect("utf-8").to_string();
    let world = out.path().join("world");
    let world_arg = world.to_str().expect("utf-8").to_string();
    // A short resume grace: a recovered job whose robot is gone is cancelled after 3 s.
    let server_args = [
        "server",
        "--listen",
        endpoint.as_str(),
        "--state-dir",
        state_arg.as_str(),
        "--resume-grace-ms",
        "3000",
        // Short retention, so the run shows the store emptying once jobs are over.
        "--finished-grace-ms",
        "5000",
        "--records-ms",
        "5000",
    ];
    let worker_args = [
        "worker",
        "--connect",
        endpoint.as_str(),
        "--id",
        "w1",
        "--world",
        world_arg.as_str(),
        "--delay-ms",
        "300",
    ];
    let log = |name: &str| out.path().join(format!("{name}.log"));
    let mut server = Node::spawn(NODE, &server_args, &log("server1"));
    let mut worker = Node::spawn(NODE, &worker_args, &log("worker1"));
    let watch = client(&endpoint);
    let t = Instant::now();
    // Finished jobs leave the server after their retention: record every job's last state as
    // the run goes, and the largest store file seen.
    let seen = std::sync::Arc::new(std::sync::Mutex::new(SeenJobs::default()));
    let collecting = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let collector = {
        let (seen, collecting, session) = (seen.clone(), collecting.clone(), client(&endpoint));
        std::thread::spawn(move || {
            while collecting.load(std::sync::atomic::Ordering::SeqCst) {
                let jobs = query_jobs(&session);
                let status = osvp_tests::server_statuses(&session).pop();
                if let Ok(mut s) = seen.lock() {
                    for j in jobs {
                        s.jobs.insert(j.job.clone(), j);
                    }
                    if let Some(bytes) = status
                        .as_ref()
                        .and_then(|v| v["store"]["file_bytes"].as_u64())
                    {
                        s.peak_store_bytes = s.peak_store_bytes.max(bytes);
                    }
                }
                std::thread::sleep(Duration::from_millis(300));
            }
            let _ = zenoh::Wait::wait(session.close());
        })
    };

    // The fleet: `robots` in-process agents, `jobs` jobs each, 10 % of uploads dropped.
    let mut fleet = osvp_tests::test_fleet_config(&endpoint, 1, out.path());
    fleet.test_views = 0;
    fleet.upload_drop_rate = 0.1;
    let fleet_threads: Vec<_> = (0..robots)
        .map(|r| {
            let fleet = fleet.clone();
            std::thread::spawn(move || {
                (0..jobs)
                    .map(|k| {
                        let placement = sim_agent::scene::Placement {
                            xy: [0.5 + 0.01 * k as f64, 0.0],
                            rpy: [0.0, 0.0, 0.3 * r as f64],
                            radius: 0.08,
                        };
                        sim_agent::fleet::run_robot(
                            &fleet,
                            &format!("robot{r}"),
                            "generated",
                            placement,
                        )
                    })
                    .collect::<Vec<_>>()
            })
        })
        .collect();
    // A robot process that will be killed mid-job.
    let victim_out = out.path().to_path_buf();
    let mut victim = Node::robot(NODE, &endpoint, "victim", &victim_out, &log("victim"));

    // Fault 1: kill the victim once it executes.
    wait_until(Duration::from_secs(240), "the victim executing", || {
        query_jobs(&watch)
            .into_iter()
            .find(|j| j.robot == "victim" && j.stage == JobStage::Executing)
    });
    victim.kill();
    // Fault 2: kill the server while some job executes with captures, restart it.
    wait_until(
        Duration::from_secs(240),
        "a job executing with captures",
        || {
            query_jobs(&watch)
                .into_iter()
                .find(|j| j.stage == JobStage::Executing && j.captured >= 1)
        },
    );
    server.kill();
    std::thread::sleep(Duration::from_millis(1000));
    let server = Node::spawn(NODE, &server_args, &log("server2"));
    // Fault 3: once the restarted server answers, kill the worker; start a new one later.
    wait_until(
        Duration::from_secs(240),
        "the restarted server answering",
        || query_jobs(&watch).first().cloned(),
    );
    // The restarted server's memory after recovery: the baseline of the flatness check.
    let rss_recovered = wait_until(
        Duration::from_secs(60),
        "the restarted server's RSS",
        || rss_kib(server.pid()),
    );
    std::thread::sleep(Duration::from_millis(500));
    worker.kill();
    std::thread::sleep(Duration::from_millis(2000));
    let worker2 = Node::spawn(NODE, &worker_args, &log("worker2"));

    let results: Vec<_> = fleet_threads
        .into_iter()
        .flat_map(|h| h.join().expect("fleet thread"))
        .collect();
    eprintln!(
        "soak: {} jobs by {robots} robots in {:.1} s",
        results.len(),
        t.elapsed().as_secs_f64()
    );

    // Every robot job finished (they resume through the restart).
    for r in &results {
        assert_eq!(
            r.error,
            None,
            "{}: server log {}",
            r.robot,
            server.log_tail()
        );
    }
    // Every job the server acknowledged ends cleanly (the victim's within the resume grace);
    // done jobs hold exactly their captures.
    let records = wait_until(Duration::from_secs(30), "every job ended", || {
        let records: Vec<_> = seen
            .lock()
            .map(|s| s.jobs.values().cloned().collect())
            .unwrap_or_default();
        records
            .iter()
            .all(|j| {
                matches!(
                    j.stage,
                    JobStage::Done | JobStage::Failed | JobStage::Cancelled
                )
            })
            .then_some(records)
    });
    assert_eq!(records.len(), results.len() + 1, "{records:?}");
    for j in &records {
        if j.robot == "victim" {
            assert_eq!(j.stage, JobStage::Cancelled, "{j:?}");
            continue;
        }
        osvp_tests::check_done_job(j, &results);
    }
    // Memory stays flat: finished jobs hold no images or localization in the server, and its
    // resident memory grew by less than a job's working set per job since the restart.
    let status = wait_until(Duration::from_secs(10), "the server's status", || {
        osvp_tests::server_statuses(&watch).pop()
    });
    assert_eq!(status["held_captures"], 0, "{status}");
    assert_eq!(status["held_localizations"], 0, "{status}");
    let rss_end = rss_kib(server.pid()).expect("server RSS");
    let finished_since = records.len() as f64;
    let growth_mib = (rss_end as f64 - rss_recovered as f64) / 1024.0;
    eprintln!(
        "server RSS after recovery {:.1} MiB, at the end {:.1} MiB ({growth_mib:.1} MiB over {finished_since} jobs)",
        rss_recovered as f64 / 1024.0,
        rss_end as f64 / 1024.0
    );
    assert!(
        growth_mib / finished_since < MAX_GROWTH_MIB_PER_JOB,
        "server RSS grew {growth_mib:.1} MiB over {finished_since} jobs"
    );
    let reuploads: usize = results
        .iter()
        .filter_map(|r| r.report.as_ref().map(|rep| rep.reuploads))
        .sum();
    assert!(
        reuploads > 0,
        "the dropped uploads were recovered by re-upload"
    );
    // Retention: once every job is over and its grace has passed, the store holds nothing of
    // them (inputs, captures, then records) and its file was compacted.
    let end = wait_until(Duration::from_secs(60), "the store emptied", || {
        osvp_tests::server_statuses(&watch).pop().filter(|s| {
            s["jobs_in_memory"] == 0
                && s["store"]["records"] == 0
                && s["store"]["inputs"] == 0
                && s["store"]["captures"] == 0
        })
    });
    collecting.store(false, std::sync::atomic::Ordering::SeqCst);
    collector.join().expect("collector");
    let peak = seen.lock().map(|s| s.peak_store_bytes).unwrap_or_default();
    let final_bytes = end["store"]["file_bytes"].as_u64().unwrap_or(u64::MAX);
    eprintln!("store file: peak {peak} bytes, at the end {final_bytes} bytes");
    assert!(
        final_bytes < peak,
        "the store file did not shrink after its jobs left: peak {peak}, end {final_bytes}"
    );
    assert_eq!(
        end["completed"].as_u64(),
        Some(results.len() as u64),
        "the counters keep the jobs that left: {end}"
    );
    drop(worker2);
    let _ = zenoh::Wait::wait(watch.close());
    drop(server);
}

#[derive(Default)]
struct SeenJobs {
    jobs: std::collections::BTreeMap<String, protocol::monitoring::JobRecord>,
    peak_store_bytes: u64,
}
