//! End to end over real Zenoh on loopback: a planning server, a simulated generative worker and
//! three simulated UR5 agents, each in its own session, each completing a job; every dataset
//! (captured views and held-out test views) passes the pose check, and the proxies came from
//! the remote worker.

use std::time::Duration;

use planner_server::server::start;
use protocol::messages::JobStage;
use sim_agent::diffusion_worker::{start_worker, WorkerConfig};

#[test]
fn three_robots_complete_their_jobs() {
    let state = tempfile::tempdir().expect("tempdir");
    let out = tempfile::tempdir().expect("tempdir");
    let endpoint = osvp_tests::free_loopback_endpoint();
    let server =
        start(osvp_tests::test_server_config(&endpoint, state.path())).expect("server starts");
    let mut worker = WorkerConfig::new(vec![endpoint.clone()], "w1", out.path().join("world"));
    worker.delay = Duration::from_millis(50);
    let worker = start_worker(worker).expect("worker starts");
    let fleet = osvp_tests::test_fleet_config(&endpoint, 3, out.path());
    let results = sim_agent::fleet::run_fleet(&fleet);
    assert_eq!(results.len(), 3);
    for r in &results {
        assert_eq!(r.error, None, "{}", r.robot);
        assert!(
            r.views_planned >= 3,
            "{}: {} views",
            r.robot,
            r.views_planned
        );
        assert_eq!(r.views_captured + r.views_unreachable, r.views_planned);
        let dir = out.path().join(&r.robot);
        osvp_tests::check_dataset(&dir, "transforms.json", r.dataset_frames());
        osvp_tests::check_dataset(&dir, "transforms_test.json", fleet.test_views);
        // One file for nerfstudio: the captures train, the held-out views are its test split,
        // seeded by points carved from the captures.
        let t = protocol::dataset::read_transforms(&dir).expect("transforms.json");
        assert_eq!(t.frames.len(), r.dataset_frames() + fleet.test_views);
        let test = t.split_frames(protocol::dataset::Split::Test);
        assert_eq!(test.len(), fleet.test_views);
        assert_eq!(r.test_views, fleet.test_views);
        let ply = t.ply_file_path.as_deref().expect("seed points");
        let seeds = protocol::point_cloud::read_ply_points(&dir.join(ply)).expect("ply");
        assert_eq!(seeds.len(), r.seed_points);
        assert!(
            r.seed_points > 1000,
            "{}: {} seed points",
            r.robot,
            r.seed_points
        );
        assert_eq!(r.proxy_backend.as_deref(), Some("worker:w1"), "{}", r.robot);
        let stages = r.stage_ms.as_ref().expect("stage times from the server");
        assert!(stages.localize_ms > 0.0 && stages.plan_ms > 0.0 && stages.total_ms > 0.0);
        eprintln!(
            "{}: {} planned, {} captured, {} unreachable, movement {:.2} m, stages {stages:?}",
            r.robot, r.views_planned, r.views_captured, r.views_unreachable, r.movement_cost
        );
    }
    // The server saw every job through and archived the captures.
    let jobs = server.jobs();
    assert_eq!(jobs.len(), 3);
    for j in &jobs {
        assert_eq!(j.stage, JobStage::Done, "{j:?}");
        assert_eq!(j.captured, j.planned_views - j.unreachable.len());
        let archive = j.dataset.as_ref().expect("archived");
        let t = protocol::dataset::read_transforms(archive).expect("archive");
        assert_eq!(t.frames.len(), j.references + j.captured);
        // The planner's figures travel with the job record.
        let plan = j.plan.as_ref().expect("plan report in the job record");
        assert!(plan.constrained_points > 0 && plan.surface_points >= plan.constrained_points);
        assert!(plan.covering_gap >= 0.0 && plan.path_gap >= 0.0);
        assert_eq!(plan.surface_clipped_samples, 0, "{}", j.job);
        assert!(plan.timings_ms.covering > 0.0 && plan.timings_ms.total > 0.0);
    }
    let status = server.status();
    assert_eq!(status.completed, 3);
    assert_eq!(status.latency["job"].count, 3);
    assert!(status.latency["job"].p99_ms >= status.latency["job"].p50_ms);
    // One covering per job and one per re-plan after failed views.
    let replans: usize = jobs.iter().map(|j| j.replans as usize).sum();
    assert_eq!(status.latency["covering"].count, 3 + replans);
    // The planning tail: each solve's covering plus path, no shorter than its covering.
    let tail = &status.latency["covering_path"];
    assert_eq!(tail.count, 3 + replans);
    assert!(tail.max_ms >= status.latency["covering"].max_ms);
    assert_eq!(
        status.unproven_plans,
        jobs.iter()
            .filter_map(|j| j.plan.as_ref())
            .filter(|p| p.covering_gap > 0.0 || p.path_gap > 0.0 || !p.beta_certified)
            .count()
    );
    worker.stop();
    server.stop();
}
