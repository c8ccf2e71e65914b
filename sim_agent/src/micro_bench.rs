//! `sim_agent bench`: the simulated world's own timings (rasteriser, IK, reachability, motion
//! planning), medians over repeats. Part of the `sim_agent` binary.

use std::time::Instant;

use anyhow::{Context, Result};
use nalgebra::Point3;
use protocol::numeric::median;
use protocol::{Camera, Intrinsics};
use sim_agent::render::{Lighting, Renderer};
use sim_agent::workcell::{Workcell, WorkcellConfig};

/// A part of `sim_agent bench`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum BenchPart {
    /// The rasteriser.
    Render,
    /// Inverse kinematics.
    Ik,
    /// Reachability of the view space.
    Reachability,
    /// View-to-view motion planning.
    Motion,
}

/// A textured UV sphere of about 10 000 triangles (the renderer's benchmark object): one 512²
/// texture wrapped once around it, as a scanned object's atlas would be.
fn benchmark_object() -> protocol::Mesh {
    let mut mesh = protocol::shapes::uv_sphere(Point3::origin(), 1.0, 100, 50, [1.0; 3]);
    mesh.tex_coords = mesh
        .positions
        .iter()
        .map(|p| {
            let u = (p.y.atan2(p.x) / std::f64::consts::TAU + 0.5) as f32;
            let v = (p.z.clamp(-1.0, 1.0).acos() / std::f64::consts::PI) as f32;
            [u, 1.0 - v]
        })
        .collect();
    let texture = protocol::shapes::checker_texture(512, 16, [220, 60, 40], [40, 80, 200]);
    for m in &mut mesh.materials {
        m.texture = Some(std::sync::Arc::new(texture.clone()));
    }
    mesh
}

pub(crate) fn bench(repeats: usize, only: &[BenchPart]) -> Result<()> {
    let wanted = |part: BenchPart| only.is_empty() || only.contains(&part);
    if wanted(BenchPart::Render) {
        bench_render(repeats);
    }
    if wanted(BenchPart::Ik) {
        bench_ik(repeats)?;
    }
    if wanted(BenchPart::Reachability) || wanted(BenchPart::Motion) {
        bench_reachability_and_motion(repeats)?;
    }
    Ok(())
}

fn bench_render(repeats: usize) {
    // One core, 640 × 480, the object filling a typical view (radius 1 seen from 3).
    let eye = Point3::new(2.2, -1.6, 1.2);
    let mut objects = vec![("textured sphere".to_string(), benchmark_object())];
    if let Ok((mesh, up)) = sim_agent::scene::load_object("soccerball") {
        if let Ok(scene) = sim_agent::scene::Scene::free(&mesh, up, 1.0) {
            objects.push(("soccerball".to_string(), scene.object));
        }
    }
    for (name, mesh) in objects {
        let triangles = mesh.triangles.len();
        let renderer = Renderer::new(vec![(mesh, true)], [0, 0, 0], Lighting::default());
        let camera = Camera {
            intrinsics: Intrinsics::default(),
            world_from_camera: protocol::geometry::look_at(&eye, &Point3::origin(), None),
        };
        let mut times = Vec::new();
        for _ in 0..repeats * 6 {
            let t = Instant::now();
            let frame = renderer.render(&camera);
            times.push(t.elapsed().as_secs_f64() * 1e3);
            std::hint::black_box(frame);
        }
        println!(
            "render: 640x480, {name}, {triangles} textured triangles: median {:.2} ms/frame over {} frames (one core)",
            median(&times),
            times.len()
        );
    }
}

fn bench_ik(repeats: usize) -> Result<()> {
    // IK: closed form (UR5) per pose.
    let chain = robot_agent::chain::Chain::ur5();
    let options = robot_agent::ik::IkOptions::default();
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
    let poses: Vec<_> = (0..2000)
        .map(|_| {
            let q: Vec<f64> = (0..6)
                .map(|_| rand::Rng::random_range(&mut rng, -3.1..3.1))
                .collect();
            chain.fk(&q)
        })
        .collect();
    let mut per_pose = Vec::new();
    for _ in 0..repeats {
        let t = Instant::now();
        for p in &poses {
            std::hint::black_box(robot_agent::ik::solve(&chain, p, &[0.0; 6], &options));
        }
        per_pose.push(t.elapsed().as_secs_f64() * 1e6 / poses.len() as f64);
    }
    println!(
        "ik: UR5 closed form, all solutions: median {:.1} µs/pose",
        median(&per_pose)
    );
    let xarm = protocol::assets::assets_dir().join(protocol::assets::XARM6_URDF);
    if xarm.is_file() {
        let chain = robot_agent::urdf::chain_from_urdf(
            &xarm,
            &robot_agent::urdf::UrdfOptions {
                base_link: Some("link_base".into()),
                tip_link: Some("link6".into()),
                ..Default::default()
            },
        )?;
        let mut per_pose = Vec::new();
        let mut solved = 0usize;
        let mut total = 0usize;
        for _ in 0..repeats {
            let t = Instant::now();
            for _ in 0..500 {
                let q: Vec<f64> = chain
                    .joints
                    .iter()
                    .map(|j| rand::Rng::random_range(&mut rng, j.lower.max(-3.1)..j.upper.min(3.1)))
                    .collect();
                let seed: Vec<f64> = q
                    .iter()
                    .map(|v| v + rand::Rng::random_range(&mut rng, -0.3..0.3))
                    .collect();
                let sols = robot_agent::ik::solve(&chain, &chain.fk(&q), &seed, &options);
                solved += usize::from(!sols.is_empty());
                total += 1;
            }
            per_pose.push(t.elapsed().as_secs_f64() * 1e6 / 500.0);
        }
        println!(
            "ik: xArm6 numeric (seed within 0.3 rad): median {:.0} µs/pose, solved {solved}/{total}",
            median(&per_pose)
        );
    }
    Ok(())
}

fn bench_reachability_and_motion(repeats: usize) -> Result<()> {
    // Reachability and motion at the realistic layout.
    let cell = Workcell::new(WorkcellConfig::ur5_default("generated"))?;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let mut times = Vec::new();
    let mut reach = None;
    for _ in 0..repeats {
        let r = pool.install(|| cell.reachability());
        times.push(r.elapsed.as_secs_f64() * 1e3);
        reach = Some(r);
    }
    let reach = reach.context("no reachability run")?;
    println!(
        "reachability: UR5, object radius 0.1 m at 0.5 m, 144 views: {} reachable, median {:.1} ms (one core)",
        reach.count(),
        median(&times)
    );
    // Visit the reachable views in index order from home, choosing at each the IK solution
    // nearest the current joints, as the agent does.
    let targets: Vec<_> = cell
        .view_space
        .views
        .iter()
        .zip(&reach.views)
        .filter(|(_, r)| r.joints.is_some())
        .map(|(v, _)| v.world_from_camera)
        .collect();
    let planner = robot_agent::motion::MotionPlanner::new(
        &cell.checker,
        robot_agent::motion::MotionConfig::default(),
        Some((cell.view_space.center, cell.safety_radius)),
    );
    let mut plan_ms = Vec::new();
    let mut methods = std::collections::BTreeMap::new();
    let mut failures = 0;
    let mut current = cell.arm.home.clone();
    let (mut joint_total, mut cartesian_total, mut duration_total) = (0.0, 0.0, 0.0);
    let mut rest_total = 0.0;
    let mut solve_ms = Vec::new();
    for target in &targets {
        let t = Instant::now();
        match planner.plan_to_camera_pose(&current, target) {
            Ok((goal, m)) => {
                *methods.entry(format!("{:?}", m.method)).or_insert(0usize) += 1;
                joint_total += m.joint_length;
                cartesian_total += m.cartesian_length;
                duration_total += m.duration;
                rest_total += m.timing.rest_to_rest_s;
                solve_ms.extend(m.timing.solve.map(|s| s.solve_s * 1e3));
                current = goal;
            }
            Err(e) => {
                failures += 1;
                eprintln!("motion failed: {e}");
            }
        }
        plan_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    println!(
        "motion totals over {} views: joint {joint_total:.1} rad, camera {cartesian_total:.2} m, duration {duration_total:.1} s (rest-to-rest per segment {rest_total:.1} s)",
        targets.len()
    );
    println!(
        "time-optimal timing: cone program on {} motions, solve median {:.2} ms",
        solve_ms.len(),
        if solve_ms.is_empty() {
            0.0
        } else {
            median(&solve_ms)
        }
    );
    println!(
        "motion: {} view-to-view motions: median {:.2} ms, methods {methods:?}, failures {failures}",
        plan_ms.len(),
        median(&plan_ms)
    );
    Ok(())
}
