//! The simulated arm: a [`Robot`] whose joints follow the commanded trajectory exactly and whose
//! eye-in-hand camera renders the scene. Like a real controller's safety layer, it refuses a
//! trajectory that does not start at the current joints, leaves the joint limits, breaks a
//! joint's velocity or acceleration limit or collides.

use std::sync::Arc;

use protocol::{Camera, Intrinsics};
use robot_agent::collision::CollisionChecker;
use robot_agent::motion::Trajectory;
use robot_agent::{Arm, Capture, Robot, RobotError};

use rand::{Rng, SeedableRng};

use crate::render::Renderer;

/// What a real camera does to the simulator's perfect images.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CaptureNoise {
    /// Exposure change per capture: every channel's gain uniform in `[1 − e, 1 + e]`.
    pub exposure: f64,
    /// Per-pixel noise σ (levels of 255).
    pub pixel_sigma: f64,
    /// The camera rendered turned by this angle (rad) about a random axis, while the reported
    /// pose stays nominal: the arm's repeatability, a shift of about `fx × jitter` pixels.
    pub jitter: f64,
    /// Seed of the noise (each capture draws anew).
    pub seed: u64,
}

/// A simulated arm with an eye-in-hand camera.
pub struct SimArm {
    arm: Arm,
    joints: Vec<f64>,
    renderer: Arc<Renderer>,
    intrinsics: Intrinsics,
    checker: Option<Arc<CollisionChecker>>,
    /// Simulated time spent executing trajectories (s).
    pub executed_seconds: f64,
    /// The cell without the object, for background calibration.
    empty_cell: Option<Arc<Renderer>>,
    /// Whether the object is in the cell (else the empty cell renders).
    pub object_present: bool,
    /// Whether captures carry the simulator's mask (a real camera gives none).
    pub masks: bool,
    /// Image noise, when simulating a real camera.
    pub noise: Option<CaptureNoise>,
    /// Fault injection: these motions (0 = the first trajectory executed) stop halfway with a
    /// fault, as a real arm's protective stop does.
    pub failing_motions: std::collections::BTreeSet<usize>,
    /// Wall-clock seconds each simulated second of motion takes (0: at once), so that a test
    /// can act while an arm is on its way.
    pub pace: f64,
    motions: usize,
    captures: u64,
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
            empty_cell: None,
            object_present: true,
            masks: true,
            noise: None,
            failing_motions: Default::default(),
            pace: 0.0,
            motions: 0,
            captures: 0,
        }
    }

    /// With a renderer of the cell without the object (shown while `object_present` is false).
    pub fn with_empty_cell(mut self, renderer: Arc<Renderer>) -> Self {
        self.empty_cell = Some(renderer);
        self
    }

    /// The camera at the current joints.
    pub fn camera(&self) -> Camera {
        Camera {
            intrinsics: self.intrinsics,
            world_from_camera: self.arm.world_from_camera(&self.joints),
        }
    }
}

/// Step of the finite differences that check the limits (s).
const LIMIT_STEP: f64 = 1e-3;
/// Relative slack on the limits for floating-point rounding of the differences.
const LIMIT_SLACK: f64 = 1e-6;

/// Refuses a trajectory whose sampled motion breaks a joint's velocity or acceleration limit.
/// The check differentiates the positions the arm would follow (not the trajectory's own
/// velocities): a forward difference is a mean of the velocity and a second difference a
/// weighted mean of the acceleration over the step, so neither exceeds a limit the motion keeps.
pub fn check_dynamics(arm: &Arm, trajectory: &Trajectory) -> Result<(), RobotError> {
    let duration = trajectory.duration();
    if !duration.is_finite() {
        return Err(RobotError::Rejected(format!(
            "the trajectory's duration is {duration}"
        )));
    }
    let joints = &arm.chain.joints;
    let steps = (duration / LIMIT_STEP).ceil() as usize;
    let h = if steps > 0 {
        duration / steps as f64
    } else {
        return Ok(());
    };
    let mut prev = trajectory.sample(0.0);
    let mut prev_v: Option<Vec<f64>> = None;
    for k in 1..=steps {
        let t = h * k as f64;
        let q = trajectory.sample(t);
        let v: Vec<f64> = q.iter().zip(&prev).map(|(a, b)| (a - b) / h).collect();
        for (j, joint) in joints.iter().enumerate() {
            let limit = joint.max_velocity * (1.0 + LIMIT_SLACK) + LIMIT_SLACK;
            if v[j].abs() > limit {
                return Err(RobotError::Rejected(format!(
                    "joint {j} at {:.4} rad/s near t = {t:.3} s exceeds its velocity limit {:.4} rad/s",
                    v[j].abs(),
                    joint.max_velocity
                )));
            }
            if let Some(pv) = &prev_v {
                let a = (v[j] - pv[j]) / h;
                let limit = joint.max_acceleration * (1.0 + LIMIT_SLACK) + LIMIT_SLACK;
                if a.abs() > limit {
                    return Err(RobotError::Rejected(format!(
                        "joint {j} at {:.4} rad/s² near t = {t:.3} s exceeds its acceleration limit {:.4} rad/s²",
                        a.abs(),
                        joint.max_acceleration
                    )));
                }
            }
        }
        prev = q;
        prev_v = Some(v);
    }
    Ok(())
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
        check_dynamics(&self.arm, trajectory)?;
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
        let motion = self.motions;
        self.motions += 1;
        if self.failing_motions.contains(&motion) {
            let halfway = trajectory.duration() / 2.0;
            self.joints = trajectory.sample(halfway);
            self.executed_seconds += halfway;
            return Err(RobotError::Fault(format!(
                "injected fault: motion {motion} stopped halfway"
            )));
        }
        if self.pace > 0.0 {
            let wall = trajectory.duration() * self.pace;
            if wall.is_finite() {
                std::thread::sleep(std::time::Duration::from_secs_f64(wall));
            }
        }
        if let Some(last) = trajectory.waypoints.last() {
            self.joints = last.clone();
        }
        self.executed_seconds += trajectory.duration();
        Ok(())
    }

    fn capture(&mut self) -> Result<Capture, RobotError> {
        let camera = self.camera();
        let renderer = if self.object_present {
            &self.renderer
        } else {
            self.empty_cell.as_ref().ok_or_else(|| {
                RobotError::Capture("no empty-cell renderer for the object-free cell".into())
            })?
        };
        self.captures += 1;
        let Some(noise) = self.noise else {
            let frame = renderer.render(&camera);
            return Ok(Capture {
                image: frame.image,
                mask: self.masks.then_some(frame.mask),
                camera,
            });
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(noise.seed ^ self.captures);
        let axis = nalgebra::Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let turn = nalgebra::UnitQuaternion::from_scaled_axis(
            axis.try_normalize(1e-9)
                .unwrap_or_else(nalgebra::Vector3::x)
                * noise.jitter,
        );
        let rendered = Camera {
            intrinsics: camera.intrinsics,
            world_from_camera: camera.world_from_camera * turn,
        };
        let frame = renderer.render(&rendered);
        let gain: [f64; 3] =
            std::array::from_fn(|_| 1.0 + rng.random_range(-1.0..=1.0) * noise.exposure);
        let mut image = frame.image;
        for (i, v) in image.data.iter_mut().enumerate() {
            // Sum of four uniforms: near-Gaussian with σ = pixel_sigma.
            let n: f64 = (0..4).map(|_| rng.random_range(-1.0..1.0)).sum::<f64>()
                * noise.pixel_sigma
                * (3.0f64 / 4.0).sqrt();
            *v = (f64::from(*v) * gain[i % 3] + n).round().clamp(0.0, 255.0) as u8;
        }
        Ok(Capture {
            image,
            mask: self.masks.then_some(frame.mask),
            camera,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use robot_agent::arm::PoseConfig;
    use robot_agent::ArmConfig;

    fn limits(arm: &Arm, factor: f64) -> (Vec<f64>, Vec<f64>) {
        let joints = &arm.chain.joints;
        (
            joints.iter().map(|j| j.max_velocity * factor).collect(),
            joints.iter().map(|j| j.max_acceleration * factor).collect(),
        )
    }

    #[test]
    fn limit_breaking_trajectories_are_refused() {
        let arm = Arm::from_config(&ArmConfig::ur5_at(PoseConfig::identity())).expect("arm");
        let from = arm.home.clone();
        let mut to = from.clone();
        to[0] += 2.0;
        to[2] -= 0.4;
        let (v, a) = limits(&arm, 1.0);
        let ok = Trajectory::rest_to_rest(vec![from.clone(), to.clone()], &v, &a);
        assert!(check_dynamics(&arm, &ok).is_ok());
        // Timed for twice the arm's limits: too fast.
        let (v2, a2) = limits(&arm, 2.0);
        let fast = Trajectory::rest_to_rest(vec![from.clone(), to.clone()], &v2, &a2);
        let err = check_dynamics(&arm, &fast).expect_err("refused");
        assert!(err.to_string().contains("limit"), "{err}");
        // Only the acceleration too high (velocity limit unchanged): refused for acceleration.
        let jerky = Trajectory::rest_to_rest(vec![from.clone(), to.clone()], &v, &a2);
        let err = check_dynamics(&arm, &jerky).expect_err("refused");
        assert!(err.to_string().contains("acceleration"), "{err}");
        // A long move with the velocity limit doubled: refused for velocity.
        let mut far = from.clone();
        far[0] += 5.0;
        let speeding = Trajectory::rest_to_rest(vec![from, far], &v2, &a);
        let err = check_dynamics(&arm, &speeding).expect_err("refused");
        assert!(err.to_string().contains("velocity"), "{err}");
    }
}
