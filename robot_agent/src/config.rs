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

fn resolve(base: &Path, path: &mut PathBuf) {
    if path.is_relative() {
        *path = base.join(&*path);
    }
}

impl RobotConfig {
    /// Parses a config (no file access).
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|source| ConfigError::Parse {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Reads, checks and builds a config file.
    pub fn load(path: &Path) -> Result<LoadedRobot, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let config = Self::parse(&text, path)?;
        let base = path.parent().unwrap_or(Path::new("."));
        config.build(base)
    }

    /// Checks the config and builds its parts; relative paths resolve against `base`.
    pub fn build(mut self, base: &Path) -> Result<LoadedRobot, ConfigError> {
        if !protocol::keys::valid_id(&self.robot) {
            return Err(ConfigError::Invalid(format!(
                "robot = {:?} is not a single key chunk (letters, digits, -, _)",
                self.robot
            )));
        }
        if self.server.connect.is_empty() {
            return Err(ConfigError::Invalid("server.connect is empty".into()));
        }
        let t = self.server.reply_timeout_s;
        if !(t.is_finite() && t > 0.0) {
            return Err(ConfigError::Invalid(format!(
                "server.reply_timeout_s = {t} must be > 0"
            )));
        }
        let m = self.agent.safety_margin;
        if !(m.is_finite() && m >= 1.0) {
            return Err(ConfigError::Invalid(format!(
                "agent.safety_margin = {m} must be ≥ 1"
            )));
        }
        self.masks
            .segmentation
            .check()
            .map_err(|e| ConfigError::Invalid(format!("masks.segmentation.{e}")))?;
        for p in [
            self.server.password_file.as_mut(),
            self.server.tls_root_ca.as_mut(),
            self.agent.dataset_dir.as_mut(),
        ]
        .into_iter()
        .flatten()
        {
            resolve(base, p);
        }
        resolve(base, &mut self.masks.dir);
        if let crate::arm::ArmModelConfig::Urdf { path, .. } = &mut self.arm.model {
            resolve(base, path);
        }
        match self.driver {
            DriverKind::Sim => {
                if self.ros2.is_some() {
                    return Err(ConfigError::Invalid(
                        "driver = \"sim\" but a [ros2] table is given".into(),
                    ));
                }
                let sim = self.sim.get_or_insert_with(SimDriverConfig::default);
                if let Some(dir) = sim.world_dir.as_mut() {
                    resolve(base, dir);
                }
                if !(sim.object_radius.is_finite() && sim.object_radius > 0.0) {
                    return Err(ConfigError::Invalid(format!(
                        "sim.object_radius = {} must be > 0",
                        sim.object_radius
                    )));
                }
            }
            DriverKind::Ros2 => {
                if self.sim.is_some() {
                    return Err(ConfigError::Invalid(
                        "driver = \"ros2\" but a [sim] table is given".into(),
                    ));
                }
                let Some(ros2) = &self.ros2 else {
                    return Err(ConfigError::Invalid(
                        "driver = \"ros2\" needs a [ros2] table".into(),
                    ));
                };
                ros2.check().map_err(ConfigError::Invalid)?;
            }
        }
        let arm = Arm::from_config(&self.arm)?;
        if let Some(ros2) = &self.ros2 {
            if ros2.joint_names.len() != arm.dof() {
                return Err(ConfigError::Invalid(format!(
                    "ros2.joint_names has {} names for the arm's {} joints",
                    ros2.joint_names.len(),
                    arm.dof()
                )));
            }
        }
        let intrinsics = self.camera.intrinsics()?;
        let cell = self.cell.resolve(base)?;
        Ok(LoadedRobot {
            config: self,
            arm,
            intrinsics,
            cell,
        })
    }

    /// A simulated robot's config: a UR5 at `world_from_base` with the given camera, the
    /// default cell, the sim driver's defaults.
    pub fn sim(robot: &str, world_from_base: PoseConfig, intrinsics: &Intrinsics) -> Self {
        Self {
            robot: robot.into(),
            server: ServerConfig::default(),
            arm: ArmConfig::ur5_at(world_from_base),
            camera: CameraConfig::from_intrinsics(intrinsics),
            cell: CellConfig::default(),
            agent: AgentOptions::default(),
            masks: MasksConfig::default(),
            driver: DriverKind::Sim,
            sim: Some(SimDriverConfig::default()),
            ros2: None,
        }
    }
}

impl LoadedRobot {
    /// The agent's configuration: robot id, reply timeout, safety margin, dataset folder,
    /// the cell, and `stop`.
    pub fn agent_config(&self, stop: StopSignal) -> AgentConfig {
        let mut agent = AgentConfig::new(&self.config.robot);
        agent.reply_timeout = self.config.server.reply_timeout();
        agent.safety_margin = self.config.agent.safety_margin;
        agent.out = self.config.agent.dataset_dir.clone();
        agent.replan = self.config.agent.replan;
        agent.max_failed_motions = self.config.agent.max_failed_motions;
        agent.cell = self.cell.clone();
        agent.stop = stop;
        agent.segmentation = self.config.masks.segmentation.clone();
        agent
    }

    /// The background calibration `[masks]` asks for: `None` with `source = "robot"`, or with
    /// `"auto"` when the folder holds none. A calibration that is required but missing, that
    /// does not read, holds no view, or whose images are not the camera's size is an error
    /// (such backgrounds would never match a capture).
    pub fn backgrounds(&self) -> Result<Option<Backgrounds>, ConfigError> {
        let masks = &self.config.masks;
        let dir = &masks.dir;
        let index = dir.join(crate::segmentation::INDEX);
        match masks.source {
            MaskSource::Robot => return Ok(None),
            MaskSource::Auto if !index.exists() => return Ok(None),
            MaskSource::Auto | MaskSource::Backgrounds => {}
        }
        if !index.exists() {
            return Err(ConfigError::Masks(format!(
                "source = \"backgrounds\" but {} does not exist: take the empty-cell images \
                 with `robot_agent calibrate-background --config ...`",
                index.display()
            )));
        }
        let backgrounds = Backgrounds::load(dir).map_err(|e| {
            ConfigError::Masks(format!(
                "{e} (calibrate again: `robot_agent calibrate-background`)"
            ))
        })?;
        if backgrounds.views.is_empty() {
            return Err(ConfigError::Masks(format!(
                "{} holds no view",
                index.display()
            )));
        }
        let (w, h) = (self.intrinsics.width, self.intrinsics.height);
        if let Some(v) = backgrounds
            .views
            .iter()
            .find(|v| v.image.width != w || v.image.height != h)
        {
            return Err(ConfigError::Masks(format!(
                "{}: the backgrounds are {}×{} px but [camera] is {w}×{h}: calibrate again",
                dir.display(),
                v.image.width,
                v.image.height
            )));
        }
        Ok(Some(backgrounds))
    }

    /// The Zenoh client configuration for the servers: `connect` (or the file's endpoints
    /// when empty), the credentials (from the file's settings unless given), the TLS CA.
    pub fn server_client_config(
        &self,
        connect: &[String],
        credentials: Option<(String, String)>,
    ) -> Result<zenoh::Config, AgentError> {
        let server = &self.config.server;
        let connect = if connect.is_empty() {
            &server.connect
        } else {
            connect
        };
        let credentials = match credentials {
            Some(c) => Some(c),
            None => server
                .credentials(&self.config.robot)
                .map_err(|e| AgentError::Config(e.to_string()))?,
        };
        let config = client_config_as(
            connect,
            credentials.as_ref().map(|(u, p)| (u.as_str(), p.as_str())),
        )?;
        match &server.tls_root_ca {
            Some(ca) => with_tls_root_ca(config, ca),
            None => Ok(config),
        }
    }
}

impl ServerConfig {
    /// The credentials: the username (default `robot`) and the password from
    /// [`PASSWORD_ENV`] or `password_file`; `None` when neither is set.
    pub fn credentials(&self, robot: &str) -> Result<Option<(String, String)>, ConfigError> {
        let password = match std::env::var(PASSWORD_ENV) {
            Ok(p) if !p.is_empty() => Some(p),
            _ => match &self.password_file {
                Some(path) => {
                    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
                        path: path.clone(),
                        source,
                    })?;
                    let line = text.lines().next().unwrap_or("").trim_end().to_string();
                    if line.is_empty() {
                        return Err(ConfigError::Invalid(format!(
                            "password file {} is empty",
                            path.display()
                        )));
                    }
                    Some(line)
                }
                None => None,
            },
        };
        Ok(password.map(|p| (self.user.clone().unwrap_or_else(|| robot.to_string()), p)))
    }

    /// The reply timeout.
    pub fn reply_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.reply_timeout_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../config")
            .join(name)
    }

    #[test]
    fn the_example_configs_parse_and_build() {
        let sim = RobotConfig::load(&example("robot-sim.toml")).expect("robot-sim.toml");
        assert_eq!(sim.config.driver, DriverKind::Sim);
        assert_eq!(sim.arm.chain.name, "ur5e");
        assert!(!sim.cell.fixtures.is_empty());
        let ros = RobotConfig::load(&example("robot-ros2-ur5e.toml")).expect("robot-ros2");
        assert_eq!(ros.config.driver, DriverKind::Ros2);
        let r = ros.config.ros2.as_ref().expect("[ros2]");
        assert_eq!(
            r.controller,
            "/scaled_joint_trajectory_controller/follow_joint_trajectory"
        );
        assert_eq!(r.joint_names.len(), 6);
        assert!(!ros.intrinsics.distortion.is_zero());
        // Relative paths are the file's folder's.
        let ca = ros.config.server.tls_root_ca.as_ref().expect("a CA");
        assert!(ca.starts_with(example("")), "{}", ca.display());
    }

    #[test]
    fn bad_configs_are_clear_errors() {
        let path = example("robot-sim.toml");
        let text = std::fs::read_to_string(&path).expect("reads");
        let base = path.parent().expect("folder");
        let typo = text.replacen("reply_timeout_s", "reply_timeout", 1);
        let err = RobotConfig::parse(&typo, &path).expect_err("unknown key");
        assert!(err.to_string().contains("reply_timeout"), "{err}");
        for (from, to, needle) in [
            ("robot = \"cell-a\"", "robot = \"cell/a\"", "robot"),
            ("driver = \"sim\"", "driver = \"ros2\"", "driver = \"ros2\""),
            ("fx = 610.4", "fx = -1.0", "camera"),
            (
                "object_radius = 0.1",
                "object_radius = 0.0",
                "object_radius",
            ),
        ] {
            assert!(text.contains(from), "the example has {from}");
            let config = RobotConfig::parse(&text.replacen(from, to, 1), &path).expect(to);
            let err = config.build(base).expect_err(to);
            assert!(err.to_string().contains(needle), "{to}: {err}");
        }
        let ros_path = example("robot-ros2-ur5e.toml");
        let ros = std::fs::read_to_string(&ros_path).expect("reads");
        let short = ros.replacen(", \"wrist_3_joint\"", "", 1);
        let config = RobotConfig::parse(&short, &ros_path).expect("parses");
        let err = config.build(base).expect_err("5 names");
        assert!(err.to_string().contains("joint_names"), "{err}");
        let distro = ros.replacen("distribution = \"humble\"", "distribution = \"iron\"", 1);
        let err = RobotConfig::parse(&distro, &ros_path).expect_err("iron");
        assert!(err.to_string().contains("iron"), "{err}");
    }

    /// The smallest valid file: every table but the required ones left out.
    const MINIMAL: &str = r#"
robot = "r1"
driver = "sim"
[arm]
model = { kind = "ur", model = "ur5" }
world_from_base = { xyz = [0.0, 0.0, 0.0], rpy = [0.0, 0.0, 0.0] }
flange_from_camera = { xyz = [0.0, 0.0, 0.05], rpy = [0.0, 0.0, 0.0] }
camera_radius = 0.04
[camera]
width = 64
height = 48
fx = 60.0
fy = 60.0
cx = 32.0
cy = 24.0
"#;

    #[test]
    fn masks_default_to_auto_beside_the_config_and_the_examples_show_the_defaults() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("robot.toml");
        let loaded = RobotConfig::parse(MINIMAL, &path)
            .expect("parses")
            .build(dir.path())
            .expect("builds");
        let masks = &loaded.config.masks;
        assert_eq!(masks.source, MaskSource::Auto);
        assert_eq!(masks.dir, dir.path().join("backgrounds"));
        assert_eq!(masks.segmentation, SegmentationConfig::default());
        assert!(loaded.config.sim.as_ref().expect("[sim] defaults").masks);
        assert_eq!(
            loaded.agent_config(StopSignal::default()).segmentation,
            SegmentationConfig::default()
        );
        // The examples write every key at its default (source and dir aside).
        let sim = RobotConfig::load(&example("robot-sim.toml")).expect("robot-sim.toml");
        assert_eq!(sim.config.masks.source, MaskSource::Auto);
        assert_eq!(sim.config.masks.dir, example("").join("backgrounds"));
        assert_eq!(sim.config.masks.segmentation, SegmentationConfig::default());
        let ros = RobotConfig::load(&example("robot-ros2-ur5e.toml")).expect("robot-ros2");
        assert_eq!(ros.config.masks.source, MaskSource::Backgrounds);
        assert_eq!(ros.config.masks.segmentation, SegmentationConfig::default());
        assert!(ros.config.masks.dir.starts_with(example("")));
        // That example requires a calibration nobody took: a start error naming the command.
        let err = ros.backgrounds().expect_err("no calibration");
        assert!(err.to_string().contains("calibrate-background"), "{err}");
    }

    #[test]
    fn masks_paths_resolve_like_the_others_and_bad_keys_are_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("robot.toml");
        let with = |extra: &str| format!("{MINIMAL}{extra}");
        let build = |text: &str| RobotConfig::parse(text, &path).and_then(|c| c.build(dir.path()));
        let relative = build(&with(
            "[masks]\nsource = \"robot\"\ndir = \"calib/a\"\n[masks.segmentation]\nmin_threshold = 30.0\n",
        ))
        .expect("builds");
        assert_eq!(relative.config.masks.source, MaskSource::Robot);
        assert_eq!(relative.config.masks.dir, dir.path().join("calib/a"));
        let seg = &relative.config.masks.segmentation;
        assert_eq!(seg.min_threshold, 30.0);
        assert_eq!(seg.noise_factor, SegmentationConfig::default().noise_factor);
        let absolute = build(&with("[masks]\ndir = \"/srv/osvp/bg\"\n")).expect("builds");
        assert_eq!(absolute.config.masks.dir, Path::new("/srv/osvp/bg"));
        let no_masks = build(&with("[sim]\nmasks = false\n")).expect("builds");
        assert!(!no_masks.config.sim.as_ref().expect("[sim]").masks);
        for (extra, needle) in [
            ("[masks]\nsorce = \"robot\"\n", "sorce"),
            ("[masks]\nsource = \"sometimes\"\n", "sometimes"),
            ("[masks.segmentation]\nnoise = 1.0\n", "noise"),
            ("[sim]\nmask = false\n", "mask"),
            (
                "[masks.segmentation]\nmax_pose_offset = 0.0\n",
                "max_pose_offset",
            ),
            (
                "[masks.segmentation]\nkeep_fraction = 2.0\n",
                "keep_fraction",
            ),
            (
                "[masks.segmentation]\nnoise_factor = -1.0\n",
                "noise_factor",
            ),
        ] {
            let err = build(&with(extra)).expect_err(extra);
            assert!(err.to_string().contains(needle), "{extra}: {err}");
        }
    }

    #[test]
    fn the_calibration_folder_is_read_as_the_source_says() {
        use crate::segmentation::BackgroundView;
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("robot.toml");
        let load = |source: &str| {
            RobotConfig::parse(&format!("{MINIMAL}[masks]\nsource = \"{source}\"\n"), &path)
                .and_then(|c| c.build(dir.path()))
                .expect("builds")
        };
        // No folder: auto and robot go without, backgrounds refuses to start.
        assert!(load("auto").backgrounds().expect("auto").is_none());
        assert!(load("robot").backgrounds().expect("robot").is_none());
        let err = load("backgrounds").backgrounds().expect_err("missing");
        assert!(err.to_string().contains("calibrate-background"), "{err}");
        // A folder of the wrong image size never matches a capture: an error.
        let view = |w, h| BackgroundView {
            world_from_camera: nalgebra::Isometry3::identity(),
            image: protocol::RgbImage::new(w, h),
            noise_sigma: [1.0; 3],
        };
        let folder = dir.path().join("backgrounds");
        Backgrounds {
            views: vec![view(32, 24)],
        }
        .save(&folder)
        .expect("writes");
        for source in ["auto", "backgrounds"] {
            let err = load(source).backgrounds().expect_err("wrong size");
            assert!(err.to_string().contains("64×48"), "{err}");
        }
        Backgrounds {
            views: vec![view(64, 48), view(64, 48)],
        }
        .save(&folder)
        .expect("writes");
        for source in ["auto", "backgrounds"] {
            let b = load(source).backgrounds().expect("reads").expect("some");
            assert_eq!(b.views.len(), 2);
        }
        assert!(load("robot").backgrounds().expect("robot").is_none());
        // A broken index is an error with auto too (the folder is there).
        std::fs::write(folder.join(crate::segmentation::INDEX), b"{").expect("write");
        assert!(load("auto").backgrounds().is_err());
        // An earlier, larger calibration's views go when a smaller one is saved.
        Backgrounds {
            views: vec![view(64, 48)],
        }
        .save(&folder)
        .expect("writes");
        assert!(folder.join("view_000.png").is_file());
        assert!(!folder.join("view_001.png").exists());
    }

    #[test]
    fn the_password_comes_from_the_file_never_the_config() {
        let dir = tempfile::tempdir().expect("tempdir");
        let file = dir.path().join("pw");
        std::fs::write(&file, "s3cret\nignored\n").expect("write");
        let server = ServerConfig {
            password_file: Some(file),
            ..ServerConfig::default()
        };
        // The variable is not set in the test process (it would win).
        if std::env::var(PASSWORD_ENV).is_err() {
            assert_eq!(
                server.credentials("r1").expect("reads"),
                Some(("r1".to_string(), "s3cret".to_string()))
            );
            assert_eq!(ServerConfig::default().credentials("r1").expect("ok"), None);
        }
        let missing = ServerConfig {
            password_file: Some(dir.path().join("absent")),
            ..ServerConfig::default()
        };
        if std::env::var(PASSWORD_ENV).is_err() {
            assert!(missing.credentials("r1").is_err());
        }
    }
}
