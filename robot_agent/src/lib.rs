//! The robot side of osvp, shared by real and simulated arms: kinematic chains (built-in UR5
//! from DH, any arm from URDF), inverse kinematics of the eye-in-hand camera, the capsule
//! collision model, collision-free point-to-point motion, reachability of a view space, the
//! [`robot::Robot`] hardware trait with its ROS 2 driver ([`ros2`]), and the `robot.toml`
//! config ([`config`]).

pub mod agent;
pub mod arm;
pub mod cell;
pub mod chain;
pub mod collision;
pub mod config;
pub mod ik;
pub mod motion;
pub mod reachability;
pub mod reference_views;
pub mod robot;
pub mod ros2;
pub mod segmentation;
pub mod timing;
pub mod urdf;

pub use arm::{Arm, ArmConfig};
pub use robot::{Capture, Robot, RobotError, StopSignal};
