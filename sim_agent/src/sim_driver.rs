//! `driver = "sim"` of `robot.toml`: the simulated world the config's `[sim]` table describes
//! (one object on the table), built around the config's arm, camera and cell. The fleet and
//! `robot_agent run` both build their simulated arms here.

use robot_agent::config::{LoadedRobot, SimDriverConfig};

use crate::scene::Placement;
use crate::sim_arm::SimArm;
use crate::workcell::{Workcell, WorkcellConfig, WorkcellError};

/// The work cell of a loaded `driver = "sim"` config.
pub fn sim_workcell(loaded: &LoadedRobot) -> Result<Workcell, WorkcellError> {
    let default = SimDriverConfig::default();
    let sim = loaded.config.sim.as_ref().unwrap_or(&default);
    let mut config = WorkcellConfig::ur5_default(&sim.object);
    config.arm = loaded.config.arm.clone();
    config.placement = Placement {
        xy: sim.object_xy,
        rpy: sim.object_rpy,
        radius: sim.object_radius,
    };
    config.safety_margin = loaded.config.agent.safety_margin;
    config.cell = loaded.cell.clone();
    Workcell::new(config)
}

/// The simulated arm of a work cell with the config's camera; its captures carry masks
/// unless `[sim] masks = false`.
pub fn sim_arm(cell: &Workcell, loaded: &LoadedRobot) -> SimArm {
    let mut arm = cell.sim_arm(loaded.intrinsics);
    arm.masks = loaded.config.sim.as_ref().is_none_or(|s| s.masks);
    arm
}

/// The simulated arm of a work cell with the object taken out, for background calibration:
/// it renders the empty cell, and only the table and the fixtures stop its motions.
pub fn empty_cell_sim_arm(cell: &Workcell, loaded: &LoadedRobot) -> Result<SimArm, WorkcellError> {
    let mut arm = cell.empty_sim_arm(loaded.intrinsics)?;
    arm.masks = loaded.config.sim.as_ref().is_none_or(|s| s.masks);
    Ok(arm)
}
