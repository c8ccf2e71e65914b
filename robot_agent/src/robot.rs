//! The hardware boundary: what an agent needs from an arm with an eye-in-hand camera. The
//! simulated arm is one implementation; a real arm's driver is another, chosen by config.

use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Arc;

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
    /// The motion was cancelled (the job was cancelled or the agent is stopping at once).
    #[error("motion cancelled: {0}")]
    Cancelled(String),
}

/// Stopping, shared by the agent, its driver and whoever stops them (a signal handler):
/// [`StopSignal::request_stop`] lets the step in progress finish and ends the job after it;
/// [`StopSignal::abort`] also cancels a motion in flight; [`StopSignal::cancel_motion`] cancels
/// the motion in flight of a job the server cancelled, and the agent clears it when that job
/// has ended. A driver polls [`StopSignal::aborted`] while it waits for the arm; the agent's
/// waits end on [`StopSignal::stopped`]. Clones share the state.
#[derive(Clone, Debug, Default)]
pub struct StopSignal(Arc<StopState>);

#[derive(Debug, Default)]
struct StopState {
    flags: AtomicU8,
    changed: tokio::sync::Notify,
}

impl StopSignal {
    const STOP: u8 = 1;
    const ABORT: u8 = 2;
    const CANCEL: u8 = 4;

    /// Finish the step in progress, then end the job.
    pub fn request_stop(&self) {
        self.0.flags.fetch_or(Self::STOP, Ordering::SeqCst);
        self.0.changed.notify_waiters();
    }

    /// End the job and cancel the motion in flight.
    pub fn abort(&self) {
        self.0
            .flags
            .fetch_or(Self::STOP | Self::ABORT, Ordering::SeqCst);
        self.0.changed.notify_waiters();
    }

    /// Cancel the motion in flight (the job was cancelled); the agent goes on.
    pub fn cancel_motion(&self) {
        self.0.flags.fetch_or(Self::CANCEL, Ordering::SeqCst);
    }

    /// Clears [`StopSignal::cancel_motion`] (the cancelled job has ended).
    pub fn clear_cancel(&self) {
        self.0.flags.fetch_and(!Self::CANCEL, Ordering::SeqCst);
    }

    /// Whether a stop was requested (or an abort).
    pub fn stop_requested(&self) -> bool {
        self.0.flags.load(Ordering::SeqCst) & Self::STOP != 0
    }

    /// Completes once a stop is requested (at once if it already was).
    pub async fn stopped(&self) {
        loop {
            let notified = self.0.changed.notified();
            tokio::pin!(notified);
            // Registered before the check, so a stop between the two is not missed.
            notified.as_mut().enable();
            if self.stop_requested() {
                return;
            }
            notified.await;
        }
    }

    /// Whether the motion in flight must be cancelled.
    pub fn aborted(&self) -> bool {
        self.0.flags.load(Ordering::SeqCst) & (Self::ABORT | Self::CANCEL) != 0
    }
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
