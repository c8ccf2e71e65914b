//! The simulated fleet: N simulated arms, each in its own work cell with its own object at a
//! random placement, each running one job against a planning server over Zenoh.
//!
//! Output per robot: the dataset `{out}/{robot}/` ([`protocol::dataset`]): `transforms.json`
//! lists the captured plan views (the training split) and evenly spread held-out views for
//! novel-view evaluation (nerfstudio's `test_filenames`), `points3D.ply` seed points carved from
//! the captured views' masks, `object.obj` the true object (world frame);
//! `{out}/world/{robot}/object.obj` is the simulated world that the simulated generative worker
//! reads.

use std::path::{Path, PathBuf};
use std::time::Duration;

use nalgebra::{Point3, Vector3};
use planner_server::localization::CarvingRegion;
use planner_server::view_space::ViewSpace;
use protocol::dataset::{DatasetFrame, DatasetInfo, DatasetParts, SeedPoints};
use protocol::monitoring::{JobRecord, StageTimes};
use rand::SeedableRng;
use robot_agent::agent::{open_client_with, run_job, AgentReport, ProgressHook};
use robot_agent::arm::PoseConfig;
use robot_agent::config::{LoadedRobot, RobotConfig, SimDriverConfig};
use robot_agent::StopSignal;
use serde::Serialize;
use zenoh::Wait;

use crate::free_camera::render_frames;
use crate::scene::Placement;
use crate::seed_points::{PosedView, SEED_POINT_COUNT};
use crate::sim_driver::{sim_arm, sim_workcell};
use crate::workcell::Workcell;

/// Fleet options.
#[derive(Clone, Debug)]
pub struct FleetConfig {
    /// Zenoh endpoints of the server.
    pub connect: Vec<String>,
    /// Number of robots.
    pub robots: usize,
    /// Objects, assigned round-robin.
    pub objects: Vec<String>,
    /// Seed of the placements.
    pub seed: u64,
    /// Output folder.
    pub out: PathBuf,
    /// Camera image size.
    pub image_size: (u32, u32),
    /// Held-out test views per robot (0: none).
    pub test_views: usize,
    /// How long an agent waits for each server reply.
    pub reply_timeout: Duration,
    /// Progress of every agent.
    pub on_progress: Option<ProgressHook>,
    /// Passwords by robot id, for a server with access control (each robot authenticates as
    /// its own id).
    pub passwords: std::collections::HashMap<String, String>,
    /// Fault injection: fraction of capture uploads not sent the first time (soak tests).
    pub upload_drop_rate: f64,
    /// Root CA (PEM) of the servers' TLS certificates, for `tls/` endpoints.
    pub tls_root_ca: Option<PathBuf>,
    /// Fault injection: these motions of every arm (0 = its first) stop halfway with a
    /// fault, so the views they go to fail and the plan is re-planned.
    pub failing_motions: Vec<usize>,
    /// Wall-clock seconds per simulated second of motion (0: at once; tests that act while
    /// arms move use a fraction).
    pub motion_pace: f64,
    /// Nice value of the robots' threads ([`crate::world_priority`]): the simulated arms yield
    /// the CPU to a server on the same machine, as real arms on their own machines do. `None`
    /// leaves them at the caller's priority.
    pub world_nice: Option<i32>,
}

impl FleetConfig {
    /// Defaults: 640×480, 100 test views, 300 s reply timeout.
    pub fn new(connect: Vec<String>, robots: usize, objects: Vec<String>, out: PathBuf) -> Self {
        Self {
            connect,
            robots,
            objects,
            seed: 1,
            out,
            image_size: (640, 480),
            test_views: 100,
            reply_timeout: Duration::from_secs(300),
            on_progress: None,
            passwords: std::collections::HashMap::new(),
            upload_drop_rate: 0.0,
            tls_root_ca: None,
            failing_motions: Vec::new(),
            motion_pace: 0.0,
            world_nice: None,
        }
    }
}

/// One robot's outcome (an entry of `summary.json`).
#[derive(Clone, Debug, Serialize)]
pub struct RobotSummary {
    /// Robot id.
    pub robot: String,
    /// Object.
    pub object: String,
    /// Job id.
    pub job: Option<String>,
    /// `done` or `failed`.
    pub state: String,
    /// Views in the plan.
    pub views_planned: usize,
    /// Plan views captured.
    pub views_captured: usize,
    /// Reference captures (views of the plan the path does not visit again); the dataset
    /// holds them before the captured plan views.
    pub views_referenced: usize,
    /// Views found unreachable or whose motion failed.
    pub views_unreachable: usize,
    /// Revisions of the plan after views failed during execution.
    pub path_replans: u32,
    /// Movement cost of the plan (m).
    pub movement_cost: f64,
    /// Agent: seconds from hello to the plan.
    pub planning_s: f64,
    /// Agent: seconds of execution.
    pub execution_s: f64,
    /// The arm's time in motion over the job (s, Σ of the executed trajectories' durations).
    pub motion_s: f64,
    /// The same paths timed rest-to-rest per segment (s), the timing before the cone program.
    pub motion_rest_to_rest_s: f64,
    /// Cone-program solve time of each motion it timed (ms).
    pub timing_solve_ms: Vec<f64>,
    /// Server: time per stage (ms), from `osvp/server/{server}/jobs/{job}`.
    pub stage_ms: Option<StageTimes>,
    /// Server: what built the proxy.
    pub proxy_backend: Option<String>,
    /// Held-out test views written.
    pub test_views: usize,
    /// Seed points written (`points3D.ply`; 0 when the carving found none).
    pub seed_points: usize,
    /// The error, for a failed robot.
    pub error: Option<String>,
    /// The agent's report (not in the JSON).
    #[serde(skip)]
    pub report: Option<AgentReport>,
}

impl RobotSummary {
    /// Frames of the robot's dataset (training split): reference captures and plan captures.
    pub fn dataset_frames(&self) -> usize {
        self.views_referenced + self.views_captured
    }
}

/// Runs the fleet to completion (one thread and one Zenoh session per robot).
pub fn run_fleet(config: &FleetConfig) -> Vec<RobotSummary> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(config.seed);
    let cells: Vec<(String, String, Placement)> = (0..config.robots)
        .map(|i| {
            let object = config.objects[i % config.objects.len().max(1)].clone();
            let placement = Placement::random(&mut rng, [0.5, 0.0], 0.04, (0.07, 0.1));
            (format!("robot{i}"), object, placement)
        })
        .collect();
    std::thread::scope(|scope| {
        let handles: Vec<_> = cells
            .into_iter()
            .map(|(robot, object, placement)| {
                let name = robot.clone();
                (
                    name,
                    scope.spawn(move || {
                        if let Some(nice) = config.world_nice {
                            if let Err(e) = crate::world_priority::lower_this_thread(nice) {
                                tracing::warn!(robot, "the simulated arm keeps its priority: {e}");
                            }
                        }
                        run_robot(config, &robot, &object, placement)
                    }),
                )
            })
            .collect();
        handles
            .into_iter()
            .map(|(robot, h)| {
                h.join().unwrap_or_else(|_| {
                    failed(&robot, "?", None, "the robot thread panicked".into())
                })
            })
            .collect()
    })
}

fn failed(robot: &str, object: &str, job: Option<String>, error: String) -> RobotSummary {
    RobotSummary {
        robot: robot.into(),
        object: object.into(),
        job,
        state: "failed".into(),
        views_planned: 0,
        views_captured: 0,
        views_referenced: 0,
        views_unreachable: 0,
        path_replans: 0,
        movement_cost: 0.0,
        planning_s: 0.0,
        execution_s: 0.0,
        motion_s: 0.0,
        motion_rest_to_rest_s: 0.0,
        timing_solve_ms: Vec::new(),
        stage_ms: None,
        proxy_backend: None,
        test_views: 0,
        seed_points: 0,
        error: Some(error),
        report: None,
    }
}

/// Runs one simulated robot's job (its own work cell and Zenoh session).
pub fn run_robot(
    config: &FleetConfig,
    robot: &str,
    object: &str,
    placement: Placement,
) -> RobotSummary {
    match run_robot_inner(config, robot, object, placement) {
        Ok(s) => s,
        Err(e) => failed(robot, object, None, e),
    }
}

/// The folder under the fleet's `out` holding each robot's simulated object
/// (`{out}/world/{robot}/object.obj`), which the simulated generative worker reads.
pub const WORLD_DIR: &str = "world";

/// The `robot.toml` of one simulated fleet robot: the same config types a real arm's file
/// fills (sim and real differ by `driver` only), as a file in `config.out` holds it (its
/// relative paths resolve against that folder).
pub fn robot_config(
    config: &FleetConfig,
    robot: &str,
    object: &str,
    placement: &Placement,
) -> RobotConfig {
    let intrinsics =
        protocol::Intrinsics::default().scaled_to(config.image_size.0, config.image_size.1);
    let mut robot_config = RobotConfig::sim(robot, PoseConfig::identity(), &intrinsics);
    robot_config.server.connect = config.connect.clone();
    // The file's relative paths resolve against `config.out` (its folder: see
    // `loaded_robot`), so the fleet's own paths are given relative to it, and a CA path
    // from the command line (relative to the working directory) is made absolute.
    robot_config.server.tls_root_ca = config
        .tls_root_ca
        .as_ref()
        .map(|p| std::path::absolute(p).unwrap_or_else(|_| p.clone()));
    robot_config.server.reply_timeout_s = config.reply_timeout.as_secs_f64();
    robot_config.agent.dataset_dir = Some(PathBuf::from(robot));
    robot_config.agent.jobs = 1;
    robot_config.sim = Some(SimDriverConfig {
        object: object.into(),
        object_xy: placement.xy,
        object_rpy: placement.rpy,
        object_radius: placement.radius,
        world_dir: Some(Path::new(WORLD_DIR).join(robot)),
        masks: true,
    });
    robot_config
}

/// [`robot_config`] built as a file in `config.out` would be: its relative paths resolved
/// against that folder.
fn loaded_robot(
    config: &FleetConfig,
    robot: &str,
    object: &str,
    placement: &Placement,
) -> Result<LoadedRobot, String> {
    robot_config(config, robot, object, placement)
        .build(&config.out)
        .map_err(|e| e.to_string())
}

fn run_robot_inner(
    config: &FleetConfig,
    robot: &str,
    object: &str,
    placement: Placement,
) -> Result<RobotSummary, String> {
    let loaded = loaded_robot(config, robot, object, &placement)?;
    let cell = sim_workcell(&loaded).map_err(|e| e.to_string())?;
    if let Some(world) = loaded
        .config
        .sim
        .as_ref()
        .and_then(|s| s.world_dir.as_ref())
    {
        std::fs::create_dir_all(world).map_err(|e| format!("{}: {e}", world.display()))?;
        write_object(world, &cell.scene.object)?;
    }
    let intrinsics = loaded.intrinsics;
    let mut arm = sim_arm(&cell, &loaded);
    arm.failing_motions = config.failing_motions.iter().copied().collect();
    arm.pace = config.motion_pace;
    let credentials = config
        .passwords
        .get(robot)
        .map(|password| (robot.to_string(), password.clone()));
    let session = loaded
        .server_client_config(&[], credentials)
        .and_then(|c| open_client_with(c, config.reply_timeout))
        .map_err(|e| e.to_string())?;
    let mut agent = loaded.agent_config(StopSignal::default());
    let dir = agent
        .out
        .clone()
        .ok_or_else(|| format!("{robot}: the fleet's config has no dataset folder"))?;
    agent.on_progress = config.on_progress.clone();
    agent.upload_drop_rate = config.upload_drop_rate;
    let result = run_job(&session, &agent, &mut arm);
    let report = match result {
        Ok(r) => r,
        Err(e) => {
            let _ = session.close().wait();
            return Ok(failed(robot, object, None, e.to_string()));
        }
    };
    let server = job_record(&session, &report.server, robot, &report.job);
    let _ = session.close().wait();
    let (test_views, seed_points) =
        write_robot_dataset(&cell, &intrinsics, &dir, &report, config.test_views)?;
    Ok(RobotSummary {
        robot: robot.into(),
        object: object.into(),
        job: Some(report.job.clone()),
        state: "done".into(),
        views_planned: report.planned,
        views_captured: report.captured,
        views_referenced: report.references,
        views_unreachable: report.unreachable.len(),
        path_replans: report.path_replans,
        movement_cost: report.movement_cost,
        planning_s: report.planning_s,
        execution_s: report.execution_s,
        motion_s: report.motions.iter().map(|m| m.duration_s).sum(),
        motion_rest_to_rest_s: report.motions.iter().map(|m| m.rest_to_rest_s).sum(),
        timing_solve_ms: report
            .motions
            .iter()
            .filter_map(|m| m.solve_s.map(|s| s * 1e3))
            .collect(),
        stage_ms: server.as_ref().map(|r| r.times.clone()),
        proxy_backend: server.and_then(|r| r.proxy_backend),
        test_views,
        seed_points,
        error: None,
        report: Some(report),
    })
}

/// The record of a job on the server that finished it (monitoring query), if it answers.
fn job_record(session: &zenoh::Session, server: &str, robot: &str, job: &str) -> Option<JobRecord> {
    let key = protocol::keys::server_job(server, robot, job).ok()?;
    let replies = session
        .get(key)
        .timeout(Duration::from_secs(5))
        .wait()
        .ok()?;
    let reply = replies.recv().ok()?;
    let sample = reply.result().ok()?;
    serde_json::from_slice(&sample.payload().to_bytes()).ok()
}

/// Rewrites the robot's dataset `dir` whole: the captured plan views as the training split,
/// `count` evenly spread hemisphere views of the true object (3 × its radius away) held out,
/// seed points carved from the captures' masks and the true object; returns the numbers of
/// held-out views and seed points written.
fn write_robot_dataset(
    cell: &Workcell,
    intrinsics: &protocol::Intrinsics,
    dir: &Path,
    report: &AgentReport,
    count: usize,
) -> Result<(usize, usize), String> {
    let (center, radius): (Point3<f64>, f64) = cell.scene.object_center_and_radius();
    let held_out = if count == 0 {
        Vec::new()
    } else {
        let views =
            ViewSpace::hemisphere(center, 3.0 * radius, count).map_err(|e| e.to_string())?;
        let poses: Vec<_> = views.views.iter().map(|v| v.world_from_camera).collect();
        render_frames(&cell.scene.renderer(), &poses, intrinsics, &|| {})
    };
    let train: Vec<DatasetFrame> = report
        .captures
        .iter()
        .map(|c| DatasetFrame {
            image: c.image.clone(),
            mask: c.mask.clone(),
            world_from_camera: c.camera.world_from_camera,
        })
        .collect();
    // The agent's own file holds what the server localized; the seeds are carved there.
    let agent_info = protocol::dataset::read_transforms(dir)
        .ok()
        .and_then(|t| t.osvp);
    let info = DatasetInfo {
        source: format!(
            "{}; held out: {count} hemisphere views at 3 × the true radius",
            agent_info
                .as_ref()
                .map_or("osvp sim_agent fleet", |i| i.source.as_str())
        ),
        ..agent_info.clone().unwrap_or_else(|| DatasetInfo {
            units: "m".into(),
            camera_convention:
                "transform_matrix = camera-to-world, OpenGL camera axes; not re-centred".into(),
            object_center: None,
            object_radius: None,
            source: String::new(),
        })
    };
    let seeds = match (info.object_center, info.object_radius) {
        (Some(c), Some(r)) => carved_seeds(report, Point3::from(c), r),
        _ => Err("the agent's dataset names no object centre and size".to_string()),
    };
    let seeds = seeds.unwrap_or_else(|e| {
        tracing::warn!("{}: no seed points: {e}", dir.display());
        Vec::new()
    });
    let seed_points = (!seeds.is_empty()).then_some(SeedPoints {
        points: &seeds,
        source: "carved from the captured views' masks, coloured from their images",
    });
    let parts = DatasetParts {
        intrinsics,
        train: &train,
        held_out: &held_out,
        seed_points,
        info,
    };
    let object = &cell.scene.object;
    let extra = |tmp: &Path| write_object(tmp, object);
    protocol::dataset::write_dataset_parts(dir, &parts, &extra).map_err(|e| e.to_string())?;
    Ok((held_out.len(), seeds.len()))
}

/// Seed points on the visual hull of the captures inside 1.5 × the localized radius around the
/// localized centre, above the table top (z = 0).
fn carved_seeds(
    report: &AgentReport,
    center: Point3<f64>,
    radius: f64,
) -> Result<Vec<protocol::point_cloud::ColoredPoint>, String> {
    let views: Vec<PosedView<'_>> = report
        .captures
        .iter()
        .filter_map(|c| {
            Some(PosedView {
                camera: &c.camera,
                image: &c.image,
                mask: c.mask.as_ref()?,
            })
        })
        .collect();
    let half = Vector3::repeat(1.5 * radius);
    let mut region = CarvingRegion {
        min: center - half,
        max: center + half,
    };
    region.min.z = region.min.z.max(0.0);
    crate::seed_points::carved(&views, &region, SEED_POINT_COUNT).map_err(|e| e.to_string())
}

fn write_object(dir: &Path, mesh: &protocol::Mesh) -> Result<(), String> {
    protocol::mesh_io::write_obj(mesh, &dir.join("object.obj")).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_relative_out_gives_the_agent_and_the_worker_the_same_folders() {
        // The demo's `--out out/demo` is relative: the agent's dataset and the simulated object
        // the generative worker reads (`{out}/world/{robot}/object.obj`) must be where the
        // fleet and the worker look, not under `out/demo/out/demo`.
        let out = PathBuf::from("out/rel");
        let mut config = FleetConfig::new(
            vec!["tcp/127.0.0.1:7447".into()],
            1,
            vec!["duck".into()],
            out.clone(),
        );
        config.tls_root_ca = Some(PathBuf::from("certs/ca.pem"));
        let placement = Placement {
            xy: [0.5, 0.0],
            rpy: [0.0; 3],
            radius: 0.1,
        };
        let loaded = loaded_robot(&config, "robot0", "duck", &placement).expect("builds");
        assert_eq!(loaded.config.agent.dataset_dir, Some(out.join("robot0")));
        let world = loaded.config.sim.as_ref().and_then(|s| s.world_dir.clone());
        assert_eq!(world, Some(out.join(WORLD_DIR).join("robot0")));
        let ca = loaded.config.server.tls_root_ca.expect("a CA path");
        assert!(ca.is_absolute(), "{}", ca.display());
        assert!(ca.ends_with("certs/ca.pem"), "{}", ca.display());
    }
}
