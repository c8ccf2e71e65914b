//! End to end over real Zenoh on loopback: a planning server and three simulated UR5 agents,
//! each in its own session, each completing a job; every dataset passes the pose check.

use std::time::Duration;

use nalgebra::{Matrix4, Vector4};
use planner_server::server::{start, ServerConfig};
use protocol::messages::JobStage;

#[test]
fn three_robots_complete_their_jobs() {
    let state = tempfile::tempdir().expect("tempdir");
    let out = tempfile::tempdir().expect("tempdir");
    let endpoint = osvp_tests::free_loopback_endpoint();
    let mut config = ServerConfig {
        listen: vec![endpoint.clone()],
        state_dir: state.path().to_path_buf(),
        ..ServerConfig::default()
    };
    // Bounded test: fewer candidates and a coarser surface set than the defaults.
    config.plan.views = 64;
    config.plan.samples = 100_000;
    config.plan.grid = 40;
    config.plan.min_views = 8;
    let server = start(config).expect("server starts");
    std::thread::sleep(Duration::from_millis(300));
    let fleet = sim_agent::fleet::FleetConfig {
        connect: vec![endpoint],
        robots: 3,
        objects: vec!["generated".into()],
        seed: 3,
        out: out.path().to_path_buf(),
        image_size: (200, 150),
    };
    let results = sim_agent::fleet::run_fleet(&fleet);
    assert_eq!(results.len(), 3);
    for r in &results {
        let report = r
            .report
            .as_ref()
            .unwrap_or_else(|e| panic!("{}: {e}", r.robot));
        assert!(report.planned >= 3, "{}: {} views", r.robot, report.planned);
        assert_eq!(report.captured + report.unreachable.len(), report.planned);
        check_dataset(&out.path().join(&r.robot), report.captured);
        eprintln!(
            "{}: {} planned, {} captured, {} unreachable, movement {:.2} m, planning {:.1} s, execution {:.1} s",
            r.robot,
            report.planned,
            report.captured,
            report.unreachable.len(),
            report.movement_cost,
            report.planning_s,
            report.execution_s
        );
    }
    // The server saw every job through and archived the captures.
    std::thread::sleep(Duration::from_millis(300));
    let jobs = server.jobs();
    assert_eq!(jobs.len(), 3);
    for j in &jobs {
        eprintln!("{}: {:?}", j.job, j.times);
        assert_eq!(j.stage, JobStage::Done, "{j:?}");
        assert_eq!(j.captured, j.planned_views - j.unreachable.len());
        let archive = j.dataset.as_ref().expect("archived");
        assert!(archive.join("transforms.json").is_file());
    }
    server.stop();
}

fn check_dataset(dir: &std::path::Path, frames: usize) {
    let t = protocol::dataset::read_transforms(dir).expect("transforms.json");
    assert_eq!(t.frames.len(), frames);
    let mesh = protocol::mesh_io::load_mesh(&dir.join("object.obj")).expect("object.obj");
    let (mut inside, mut total) = (0usize, 0usize);
    for frame in &t.frames {
        let m = frame.transform_matrix;
        let w2c = Matrix4::from_fn(|r, c| m[r][c])
            .try_inverse()
            .expect("invertible");
        let mask = image_mask(dir, frame.mask_path.as_deref().expect("mask"));
        for p in mesh.positions.iter().step_by(7) {
            let q = w2c * Vector4::new(p.x, p.y, p.z, 1.0);
            let (x, y, z) = (q.x, -q.y, -q.z);
            if z <= 0.0 {
                continue;
            }
            let (u, v) = (t.fl_x * x / z + t.cx, t.fl_y * y / z + t.cy);
            if u < 0.0 || v < 0.0 || u >= f64::from(t.w) || v >= f64::from(t.h) {
                continue;
            }
            total += 1;
            let (i, j) = (u as i64, v as i64);
            let hit = (-1..=1).any(|dy| {
                (-1..=1).any(|dx| {
                    let (a, b) = (i + dx, j + dy);
                    a >= 0
                        && b >= 0
                        && (a as u32) < t.w
                        && (b as u32) < t.h
                        && mask[(b as usize) * t.w as usize + a as usize]
                })
            });
            inside += usize::from(hit);
        }
    }
    assert!(total > 0);
    assert_eq!(
        inside, total,
        "every object vertex projects into its frame's mask"
    );
}

fn image_mask(dir: &std::path::Path, rel: &str) -> Vec<bool> {
    let img =
        protocol::mesh_io::load_texture(&dir.join(rel), &protocol::mesh_io::LoadLimits::default())
            .expect("mask png");
    img.rgb.chunks_exact(3).map(|c| c[0] > 0).collect()
}
