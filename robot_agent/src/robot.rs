//! The hardware boundary: what an agent needs from an arm with an eye-in-hand camera. The
//! simulated arm is one implementation; a real arm's driver is another, chosen by config.

use protocol::{Camera, Mask, RgbImage};

use crate::arm::Arm;
use crate::motion::Trajectory;

/// Why the hardware refused or failed.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// The trajectory does not start where the arm is.
    #[error("the trajectory starts {0:.4} rad away from the current joints")]
    NotAtStart(f64),
    /// The trajectory is unsafe or malformed.
    #[error("rejected trajectory: {0}")]
    Rejected(String),
    /// The camera failed.
    #[error("capture failed: {0}")]
    Capture(String),
    /// The driver failed.
    #[error("hardware fault: {0}")]
    Fault(String),
}

/// One posed RGB capture.
#[derive(Clone, Debug)]
pub struct Capture {
    /// The image.
    pub image: RgbImage,
    /// The object mask where the driver can tell (the simulator; a driver with a mask topic);
    /// `None` from a plain camera: the agent then segments the image against the empty-cell
    /// image of that pose ([`crate::segmentation`]).
    pub mask: Option<Mask>,
    /// Intrinsics and `world_from_camera` at the moment of capture (from the measured joints).
    pub camera: Camera,
}

/// An arm with an eye-in-hand camera.
pub trait Robot: Send {
    /// The arm's model (kinematics, base pose, hand–eye transform).
    fn arm(&self) -> &Arm;
    /// Current (measured) joint values.
    fn joints(&self) -> Result<Vec<f64>, RobotError>;
    /// Executes a trajectory to its end (blocking).
    fn execute(&mut self, trajectory: &Trajectory) -> Result<(), RobotError>;
    /// Captures an image at the current pose.
    fn capture(&mut self) -> Result<Capture, RobotError>;
}
