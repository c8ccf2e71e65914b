//! `robot.toml`: everything one arm's agent needs, for a simulated and a real arm alike (they
//! differ only by `driver`). Full commented examples: `config/robot-sim.toml` and
//! `config/robot-ros2-ur5e.toml`. Relative paths in the file (password file, TLS CA, URDF,
//! meshes, dataset folder, background calibration folder) are resolved against the file's
//! folder.
//!
//! Secrets never go into this file or onto the command line: the password is read from
//! `server.password_file` or the environment variable [`PASSWORD_ENV`].

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::agent::{client_config_as, with_tls_root_ca, AgentConfig, AgentError};
use crate::arm::{Arm, ArmConfig, ArmError, PoseConfig};
use crate::cell::{Cell, CellConfig, CellError};
use crate::robot::StopSignal;
use crate::ros2::Ros2Config;
use crate::segmentation::{Backgrounds, SegmentationConfig};
use protocol::{Distortion, Intrinsics};

mod load;

/// The environment variable that holds the robot's password (it wins over `password_file`).
pub const PASSWORD_ENV: &str = "OSVP_PASSWORD";

/// The whole `robot.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// Robot id: one key chunk (letters, digits, `-`, `_`); its keys are `osvp/robot/{robot}/**`
    /// and, on a server with access control, its username.
    pub robot: String,
    /// How the agent reaches the planning servers.
    #[serde(default)]
    pub server: ServerConfig,
    /// The arm: model, base pose in the world, hand–eye transform, limits.
    pub arm: ArmConfig,
    /// The eye-in-hand camera.
    pub camera: CameraConfig,
    /// The work cell: table and fixed obstacles every motion avoids.
    #[serde(default)]
    pub cell: CellConfig,
    /// Agent options.
    #[serde(default)]
    pub agent: AgentOptions,
    /// Where the captures' object masks come from: the driver, or segmentation against the
    /// empty-cell images of `robot_agent calibrate-background`.
    #[serde(default)]
    pub masks: MasksConfig,
    /// Which driver moves the arm and takes the pictures.
    pub driver: DriverKind,
    /// Options of `driver = "sim"` (all have defaults).
    #[serde(default)]
    pub sim: Option<SimDriverConfig>,
    /// Options of `driver = "ros2"` (required with it).
    #[serde(default)]
    pub ros2: Option<Ros2Config>,
}

/// The server connection.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServerConfig {
    /// Zenoh endpoints of the planning servers' routers, any order (`tcp/host:7447`,
    /// `tls/host:7447`); `--connect` on the command line replaces them.
    #[serde(default = "default_connect")]
    pub connect: Vec<String>,
    /// Username for a server with access control (default: the robot id).
    #[serde(default)]
    pub user: Option<String>,
    /// File whose first line is the password (the environment variable `OSVP_PASSWORD`
    /// wins over it). Neither: no authentication.
    #[serde(default)]
    pub password_file: Option<PathBuf>,
    /// Root CA (PEM) the servers' TLS certificates are checked against, for `tls/` endpoints.
    #[serde(default)]
    pub tls_root_ca: Option<PathBuf>,
    /// How long to wait for each server reply (s).
    #[serde(default = "default_reply_timeout")]
    pub reply_timeout_s: f64,
}

fn default_connect() -> Vec<String> {
    vec!["tcp/127.0.0.1:7447".into()]
}

fn default_reply_timeout() -> f64 {
    300.0
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            connect: default_connect(),
            user: None,
            password_file: None,
            tls_root_ca: None,
            reply_timeout_s: default_reply_timeout(),
        }
    }
}

/// The camera: pinhole intrinsics of its images and OpenCV lens distortion.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
    /// Focal length x (px).
    pub fx: f64,
    /// Focal length y (px).
    pub fy: f64,
    /// Principal point x (px; pixel centres at +0.5).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
    /// OpenCV distortion `{ k1, k2, p1, p2, k3 }` (absent: none).
    #[serde(default)]
    pub distortion: Distortion,
}

impl CameraConfig {
    /// The intrinsics, checked.
    pub fn intrinsics(&self) -> Result<Intrinsics, ConfigError> {
        let intrinsics = Intrinsics {
            width: self.width,
            height: self.height,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            distortion: self.distortion,
        };
        intrinsics
            .validate()
            .map_err(|e| ConfigError::Invalid(format!("camera: {e}")))?;
        Ok(intrinsics)
    }

    /// The camera config of given intrinsics.
    pub fn from_intrinsics(i: &Intrinsics) -> Self {
        Self {
            width: i.width,
            height: i.height,
            fx: i.fx,
            fy: i.fy,
            cx: i.cx,
            cy: i.cy,
            distortion: i.distortion,
        }
    }
}

/// Options of the agent itself.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentOptions {
    /// Folder of the local dataset of the last job (`transforms.json`, images); absent: none.
    #[serde(default)]
    pub dataset_dir: Option<PathBuf>,
    /// Keep-out sphere around the object, as a multiple of its size.
    #[serde(default = "default_safety_margin")]
    pub safety_margin: f64,
    /// Jobs to run before exiting (0: until stopped).
    #[serde(default)]
    pub jobs: u32,
    /// When views fail during execution (unreachable, or the motion fails), ask the server to
    /// re-plan the rest of the path (default true).
    #[serde(default = "default_true")]
    pub replan: bool,
    /// Motions that may fail in a row before the job fails (default 3).
    #[serde(default = "default_max_failed_motions")]
    pub max_failed_motions: usize,
}

fn default_safety_margin() -> f64 {
    1.2
}

fn default_true() -> bool {
    true
}

fn default_max_failed_motions() -> usize {
    3
}

impl Default for AgentOptions {
    fn default() -> Self {
        Self {
            dataset_dir: None,
            safety_margin: default_safety_margin(),
            jobs: 0,
            replan: true,
            max_failed_motions: default_max_failed_motions(),
        }
    }
}

/// Where the captures' object masks come from (`[masks]`). Carving needs a mask on every
/// carving capture; the datasets and the server's hull proxy use those of the reference and
/// plan captures where there are some.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MasksConfig {
    /// `"robot"`, `"backgrounds"` or `"auto"` (default); see [`MaskSource`].
    #[serde(default)]
    pub source: MaskSource,
    /// The background calibration folder (`robot_agent calibrate-background` writes it;
    /// layout in [`crate::segmentation`]); default `backgrounds` beside the config file.
    #[serde(default = "default_backgrounds_dir")]
    pub dir: PathBuf,
    /// Thresholds of the segmentation (`[masks.segmentation]`; every key has a default).
    #[serde(default)]
    pub segmentation: SegmentationConfig,
}

fn default_backgrounds_dir() -> PathBuf {
    PathBuf::from("backgrounds")
}

impl Default for MasksConfig {
    fn default() -> Self {
        Self {
            source: MaskSource::default(),
            dir: default_backgrounds_dir(),
            segmentation: SegmentationConfig::default(),
        }
    }
}

/// Where masks come from. A mask the driver gives (the simulator's, a ROS 2 `mask_topic`) is
/// always used as it is; segmentation only fills in captures that come without one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MaskSource {
    /// The driver's masks only: the calibration folder is not read; a capture without a mask
    /// stays without one.
    Robot,
    /// The driver's masks, else segmentation against the calibration folder, which must exist
    /// and be valid when the agent starts.
    Backgrounds,
    /// As `backgrounds` when the folder holds a calibration (`backgrounds.json`; an invalid
    /// one is an error), else as `robot`.
    #[default]
    Auto,
}

/// The driver behind the `Robot` trait.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DriverKind {
    /// The simulated arm and renderer (`[sim]`).
    Sim,
    /// A ROS 2 arm and camera through `zenoh-bridge-ros2dds` (`[ros2]`).
    Ros2,
}

/// The simulated world of `driver = "sim"`: one object on the table (z = 0) in front of the
/// arm, rendered by the simulator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimDriverConfig {
    /// The object: an asset name (`duck`, ...), a mesh file, or `generated`.
    #[serde(default = "default_object")]
    pub object: String,
    /// Centre of its footprint on the table (m).
    #[serde(default = "default_object_xy")]
    pub object_xy: [f64; 2],
    /// Its roll, pitch, yaw (rad) after turning the model upright.
    #[serde(default)]
    pub object_rpy: [f64; 3],
    /// Its radius (m): the model is scaled to it.
    #[serde(default = "default_object_radius")]
    pub object_radius: f64,
    /// Where the simulated world is written (`object.obj`, read by the simulated generative
    /// worker); absent: nowhere.
    #[serde(default)]
    pub world_dir: Option<PathBuf>,
    /// Whether captures carry the simulator's exact mask (default true); false emulates a
    /// real camera, which gives none (the agent then segments, `[masks]`).
    #[serde(default = "default_true")]
    pub masks: bool,
}

fn default_object() -> String {
    "generated".into()
}

fn default_object_xy() -> [f64; 2] {
    [0.5, 0.0]
}

fn default_object_radius() -> f64 {
    0.1
}

impl Default for SimDriverConfig {
    fn default() -> Self {
        Self {
            object: default_object(),
            object_xy: default_object_xy(),
            object_rpy: [0.0; 3],
            object_radius: default_object_radius(),
            world_dir: None,
            masks: true,
        }
    }
}

/// Why a `robot.toml` is unusable.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The TOML does not match the layout.
    #[error("{path}: {source}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (line, column, the unknown or missing key).
        #[source]
        source: toml::de::Error,
    },
    /// A value is out of range or inconsistent.
    #[error("invalid robot config: {0}")]
    Invalid(String),
    /// The arm cannot be built.
    #[error(transparent)]
    Arm(#[from] ArmError),
    /// The cell cannot be built.
    #[error(transparent)]
    Cell(#[from] CellError),
    /// The background calibration (`[masks]`) is required but missing, or unusable.
    #[error("masks: {0}")]
    Masks(String),
}

/// A loaded config with its paths resolved and its parts built.
#[derive(Clone, Debug)]
pub struct LoadedRobot {
    /// The file as written, relative paths made absolute.
    pub config: RobotConfig,
    /// The arm.
    pub arm: Arm,
    /// The camera.
    pub intrinsics: Intrinsics,
    /// The cell's collision model.
    pub cell: Cell,
}

#[cfg(test)]
mod tests;
