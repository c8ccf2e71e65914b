//! Loading a `robot.toml`: parsing, resolving its relative paths against the file's folder,
//! checking it, and building its parts (arm, camera, cell, masks, the Zenoh client).

use super::*;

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
