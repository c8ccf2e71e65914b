//! A simulated work cell: one arm on the table, one object in front of it, the object's view
//! space, and the collision model the agent plans against (table + the object's safety
//! sphere).

use std::sync::Arc;

use planner_server::view_space::ViewSpace;
use protocol::Intrinsics;
use robot_agent::cell::Cell;
use robot_agent::collision::{CollisionChecker, Environment, SafetyVolume};
use robot_agent::reachability::{reachability, Reachability};
use robot_agent::{Arm, ArmConfig};

use crate::render::Renderer;
use crate::scene::{load_object, Placement, Scene};
use crate::sim_arm::SimArm;

/// What a work cell holds.
#[derive(Clone, Debug)]
pub struct WorkcellConfig {
    /// The arm.
    pub arm: ArmConfig,
    /// Object name, file or `generated`.
    pub object: String,
    /// Where the object stands.
    pub placement: Placement,
    /// Candidate views.
    pub views: usize,
    /// View sphere radius / object size.
    pub radius_factor: f64,
    /// Safety sphere radius / object size.
    pub safety_margin: f64,
    /// Clearance required for reachable configurations (m).
    pub clearance: f64,
    /// The table and fixtures around the arm (the simulated table top is z = 0).
    pub cell: Cell,
}

impl WorkcellConfig {
    /// The realistic layout of the issue: a UR5 at the origin, the object 0.2 m across
    /// (radius 0.1) 0.5 m in front of the base.
    pub fn ur5_default(object: &str) -> Self {
        Self {
            arm: ArmConfig::ur5_at(robot_agent::arm::PoseConfig::identity()),
            object: object.into(),
            placement: Placement {
                xy: [0.5, 0.0],
                rpy: [0.0; 3],
                radius: 0.1,
            },
            views: 144,
            radius_factor: 3.0,
            safety_margin: 1.2,
            clearance: 0.01,
            cell: Cell::default(),
        }
    }
}

/// Why a work cell could not be built.
#[derive(Debug, thiserror::Error)]
pub enum WorkcellError {
    /// Scene problem.
    #[error(transparent)]
    Scene(#[from] crate::scene::SceneError),
    /// Arm problem.
    #[error(transparent)]
    Arm(#[from] robot_agent::arm::ArmError),
    /// Collision model problem.
    #[error(transparent)]
    Collision(#[from] robot_agent::collision::CollisionError),
    /// View space problem.
    #[error(transparent)]
    ViewSpace(#[from] planner_server::view_space::ViewSpaceError),
    /// The simulated scene stands on z = 0.
    #[error("the simulated table top is at z = 0, the cell says top_z = {0}")]
    Table(f64),
}

/// A built work cell.
pub struct Workcell {
    /// The scene.
    pub scene: Scene,
    /// The arm.
    pub arm: Arm,
    /// Collision model the planning side uses (table + safety sphere).
    pub checker: Arc<CollisionChecker>,
    /// The physical world the simulated arm enforces: the table and the object's convex hull
    /// (a real object, not a keep-out margin).
    pub physical: Arc<CollisionChecker>,
    /// Renderer of the scene.
    pub renderer: Arc<Renderer>,
    /// The object's view space (ground-truth centre and size).
    pub view_space: ViewSpace,
    /// Safety sphere radius.
    pub safety_radius: f64,
    /// The configuration.
    pub config: WorkcellConfig,
}

impl Workcell {
    /// Builds the cell.
    pub fn new(config: WorkcellConfig) -> Result<Self, WorkcellError> {
        if config.cell.table.top_z != 0.0 {
            return Err(WorkcellError::Table(config.cell.table.top_z));
        }
        let (model, up) = load_object(&config.object)?;
        let scene = Scene::on_table(&model, up, &config.placement)?;
        let arm = Arm::from_config(&config.arm)?;
        let (center, size) = scene.object_center_and_radius();
        let safety_radius = size * config.safety_margin;
        let checker = CollisionChecker::new(
            arm.clone(),
            &Environment {
                table: Some(config.cell.table),
                object: Some(SafetyVolume::Sphere {
                    center,
                    radius: safety_radius,
                }),
                fixtures: config.cell.fixtures.clone(),
            },
        )?;
        let physical = CollisionChecker::new(
            arm.clone(),
            &Environment {
                table: Some(config.cell.table),
                object: Some(SafetyVolume::ConvexHull(scene.object.positions.clone())),
                fixtures: config.cell.fixtures.clone(),
            },
        )?;
        let view_space = ViewSpace::hemisphere(center, config.radius_factor * size, config.views)?;
        let renderer = Arc::new(scene.renderer());
        Ok(Self {
            scene,
            arm,
            checker: Arc::new(checker),
            physical: Arc::new(physical),
            renderer,
            view_space,
            safety_radius,
            config,
        })
    }

    /// Which candidate views the arm reaches (nearest its home configuration).
    pub fn reachability(&self) -> Reachability {
        let poses: Vec<_> = self
            .view_space
            .views
            .iter()
            .map(|v| v.world_from_camera)
            .collect();
        reachability(&self.checker, &poses, &self.arm.home, self.config.clearance)
    }

    /// A simulated arm in this cell, at home, refusing trajectories that hit the table or the
    /// object itself.
    pub fn sim_arm(&self, intrinsics: Intrinsics) -> SimArm {
        SimArm::new(
            self.arm.clone(),
            self.renderer.clone(),
            intrinsics,
            Some(self.physical.clone()),
        )
        .with_empty_cell(Arc::new(self.scene.empty_renderer()))
    }

    /// A simulated arm in this cell with the object taken out (background calibration): it
    /// renders the empty cell and refuses only trajectories that hit the table or a fixture,
    /// since motions planned for the empty cell may pass where the object stood.
    pub fn empty_sim_arm(&self, intrinsics: Intrinsics) -> Result<SimArm, WorkcellError> {
        let empty = CollisionChecker::new(
            self.arm.clone(),
            &Environment {
                table: Some(self.config.cell.table),
                object: None,
                fixtures: self.config.cell.fixtures.clone(),
            },
        )?;
        let mut arm = SimArm::new(
            self.arm.clone(),
            self.renderer.clone(),
            intrinsics,
            Some(Arc::new(empty)),
        )
        .with_empty_cell(Arc::new(self.scene.empty_renderer()));
        arm.object_present = false;
        Ok(arm)
    }
}
