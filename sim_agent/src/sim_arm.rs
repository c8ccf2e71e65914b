//! The simulated arm: a [`Robot`] whose joints follow the commanded trajectory exactly and whose
//! eye-in-hand camera renders the scene. Like a real controller's safety layer, it refuses a
//! trajectory that does not start at the current joints, leaves the joint limits or collides.

use std::sync::Arc;

use protocol::{Camera, Intrinsics};
use robot_agent::collision::CollisionChecker;
use robot_agent::motion::Trajectory;
use robot_agent::{Arm, Capture, Robot, RobotError};

use crate::render::Renderer;

/// A simulated arm with an eye-in-hand camera.
pub struct SimArm {
    arm: Arm,
    joints: Vec<f64>,
    renderer: Arc<Renderer>,
    intrinsics: Intrinsics,
    checker: Option<Arc<CollisionChecker>>,
    /// Simulated time spent executing trajectories (s).
    pub executed_seconds: f64,
}

impl SimArm {
    /// An arm at its home configuration. With `checker`, trajectories are validated against it.
    pub fn new(
        arm: Arm,
        renderer: Arc<Renderer>,
        intrinsics: Intrinsics,
        checker: Option<Arc<CollisionChecker>>,
    ) -> Self {
        let joints = arm.home.clone();
        Self {
            arm,
            joints,
            renderer,
            intrinsics,
            checker,
            executed_seconds: 0.0,
        }
    }

    /// The camera at the current joints.
    pub fn camera(&self) -> Camera {
        Camera {
            intrinsics: self.intrinsics,
            world_from_camera: self.arm.world_from_camera(&self.joints),
        }
    }
}

impl Robot for SimArm {
    fn arm(&self) -> &Arm {
        &self.arm
    }

    fn joints(&self) -> Result<Vec<f64>, RobotError> {
        Ok(self.joints.clone())
    }

    fn execute(&mut self, trajectory: &Trajectory) -> Result<(), RobotError> {
        let Some(first) = trajectory.waypoints.first() else {
            return Err(RobotError::Rejected("empty trajectory".into()));
        };
        if first.len() != self.joints.len()
            || trajectory
                .waypoints
                .iter()
                .any(|w| w.len() != self.joints.len())
        {
            return Err(RobotError::Rejected("wrong number of joints".into()));
        }
        let offset = robot_agent::arm::joint_distance(first, &self.joints);
        if offset > 1e-6 {
            return Err(RobotError::NotAtStart(offset));
        }
        if let Some(checker) = &self.checker {
            // Sample every 5 ms of motion.
            let duration = trajectory.duration();
            let samples = ((duration / 0.005).ceil() as usize).max(1);
            for k in 0..=samples {
                let q = trajectory.sample(duration * k as f64 / samples as f64);
                if !checker.is_free(&q, 0.0) {
                    return Err(RobotError::Rejected(format!(
                        "collision at t = {:.3} s ({:?})",
                        duration * k as f64 / samples as f64,
                        checker.first_contact(&q, 0.0)
                    )));
                }
            }
        } else if trajectory
            .waypoints
            .iter()
            .any(|w| !self.arm.chain.within_limits(w))
        {
            return Err(RobotError::Rejected("outside the joint limits".into()));
        }
        if let Some(last) = trajectory.waypoints.last() {
            self.joints = last.clone();
        }
        self.executed_seconds += trajectory.duration();
        Ok(())
    }

    fn capture(&mut self) -> Result<Capture, RobotError> {
        let camera = self.camera();
        let frame = self.renderer.render(&camera);
        Ok(Capture {
            image: frame.image,
            mask: Some(frame.mask),
            camera,
        })
    }
}
