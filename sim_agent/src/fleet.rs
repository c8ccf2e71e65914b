//! The simulated fleet: N simulated arms, each in its own work cell with its own object at a
//! random placement, each running one job against a planning server over Zenoh.

use std::path::{Path, PathBuf};

use rand::SeedableRng;
use robot_agent::agent::{client_config, run_job, AgentConfig, AgentReport};
use serde::Serialize;
use zenoh::Wait;

use crate::scene::Placement;
use crate::workcell::{Workcell, WorkcellConfig};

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
    /// Output folder (`{out}/{robot}/transforms.json`, `{out}/summary.json`).
    pub out: PathBuf,
    /// Camera image size.
    pub image_size: (u32, u32),
}

/// One robot's outcome.
#[derive(Clone, Debug, Serialize)]
pub struct RobotSummary {
    /// Robot id.
    pub robot: String,
    /// Object.
    pub object: String,
    /// The agent's report, or the error.
    pub report: Result<AgentReport, String>,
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
                scope.spawn(move || RobotSummary {
                    report: run_robot(config, &robot, &object, placement),
                    robot,
                    object,
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join().unwrap_or_else(|_| RobotSummary {
                    robot: "?".into(),
                    object: "?".into(),
                    report: Err("the robot thread panicked".into()),
                })
            })
            .collect()
    })
}

fn run_robot(
    config: &FleetConfig,
    robot: &str,
    object: &str,
    placement: Placement,
) -> Result<AgentReport, String> {
    let mut cell_config = WorkcellConfig::ur5_default(object);
    cell_config.placement = placement;
    let cell = Workcell::new(cell_config).map_err(|e| e.to_string())?;
    let intrinsics =
        protocol::Intrinsics::default().scaled_to(config.image_size.0, config.image_size.1);
    let mut arm = cell.sim_arm(intrinsics);
    let session = zenoh::open(client_config(&config.connect).map_err(|e| e.to_string())?)
        .wait()
        .map_err(|e| e.to_string())?;
    let dir = config.out.join(robot);
    let mut agent = AgentConfig::new(robot);
    agent.out = Some(dir.clone());
    let result = run_job(&session, &agent, &mut arm).map_err(|e| e.to_string());
    let _ = session.close().wait();
    let report = result?;
    write_object(&dir, &cell.scene.object)?;
    Ok(report)
}

fn write_object(dir: &Path, mesh: &protocol::Mesh) -> Result<(), String> {
    protocol::mesh_io::write_obj(mesh, &dir.join("object.obj")).map_err(|e| e.to_string())
}
