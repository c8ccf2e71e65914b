//! An arm as the agent uses it: the kinematic chain, where its base stands in the world, and the
//! eye-in-hand camera on its flange (the hand–eye transform). Camera poses are OpenCV
//! `world_from_camera`.

use std::f64::consts::FRAC_PI_2;
use std::path::PathBuf;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use crate::chain::{Chain, LinkCapsule};
use crate::ik::{self, IkOptions};
use crate::urdf::{chain_from_urdf, UrdfError, UrdfOptions};

/// A pose written as translation (m) and roll-pitch-yaw (rad, URDF convention), for config files.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseConfig {
    /// Translation (m).
    pub xyz: [f64; 3],
    /// Roll, pitch, yaw (rad), applied as `Rz(yaw) Ry(pitch) Rx(roll)`.
    pub rpy: [f64; 3],
}

impl PoseConfig {
    /// The isometry.
    pub fn isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(self.xyz[0], self.xyz[1], self.xyz[2]),
            UnitQuaternion::from_euler_angles(self.rpy[0], self.rpy[1], self.rpy[2]),
        )
    }

    /// The identity pose.
    pub fn identity() -> Self {
        Self {
            xyz: [0.0; 3],
            rpy: [0.0; 3],
        }
    }
}

/// Which kinematic model an arm uses.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ArmModelConfig {
    /// The built-in UR5 (standard DH, closed-form IK).
    Ur5,
    /// Any serial arm from a URDF (numeric IK).
    Urdf {
        /// The URDF file.
        path: PathBuf,
        /// Base link (default: the root).
        #[serde(default)]
        base_link: Option<String>,
        /// Tip link (default: the end of the only chain).
        #[serde(default)]
        tip_link: Option<String>,
    },
}

/// Everything that describes one arm and its camera (TOML-friendly).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArmConfig {
    /// Kinematic model.
    pub model: ArmModelConfig,
    /// The arm base in the world.
    pub world_from_base: PoseConfig,
    /// The camera (OpenCV axes) on the flange: the hand–eye calibration.
    pub flange_from_camera: PoseConfig,
    /// Radius of the camera body capsule from the flange to the camera (m).
    pub camera_radius: f64,
    /// Home configuration (rad); empty = all zeros.
    #[serde(default)]
    pub home: Vec<f64>,
}

impl ArmConfig {
    /// A UR5 at `world_from_base` with a camera 5 cm in front of the flange looking along the
    /// flange z axis, parked upright.
    pub fn ur5_at(world_from_base: PoseConfig) -> Self {
        Self {
            model: ArmModelConfig::Ur5,
            world_from_base,
            flange_from_camera: PoseConfig {
                xyz: [0.0, 0.0, 0.05],
                rpy: [0.0, 0.0, 0.0],
            },
            camera_radius: 0.04,
            home: vec![0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0],
        }
    }
}

/// Why an arm could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ArmError {
    /// The URDF is unusable.
    #[error(transparent)]
    Urdf(#[from] UrdfError),
    /// The configuration is inconsistent.
    #[error("invalid arm configuration: {0}")]
    Config(String),
}

/// A capsule in the world frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldCapsule {
    /// Link index (see [`LinkCapsule::link`]).
    pub link: usize,
    /// First end point.
    pub a: Point3<f64>,
    /// Second end point.
    pub b: Point3<f64>,
    /// Radius.
    pub radius: f64,
}

/// An arm with its eye-in-hand camera.
#[derive(Clone, Debug)]
pub struct Arm {
    /// The kinematic chain with its link capsules.
    pub chain: Chain,
    /// The arm base in the world.
    pub world_from_base: Isometry3<f64>,
    /// The hand–eye transform.
    pub flange_from_camera: Isometry3<f64>,
    /// Capsules fixed to the flange (the camera body), in the flange frame.
    pub tool_capsules: Vec<LinkCapsule>,
    /// Home configuration.
    pub home: Vec<f64>,
}

impl Arm {
    /// Builds an arm from its configuration.
    pub fn from_config(config: &ArmConfig) -> Result<Self, ArmError> {
        let chain = match &config.model {
            ArmModelConfig::Ur5 => Chain::ur5(),
            ArmModelConfig::Urdf {
                path,
                base_link,
                tip_link,
            } => chain_from_urdf(
                path,
                &UrdfOptions {
                    base_link: base_link.clone(),
                    tip_link: tip_link.clone(),
                    ..UrdfOptions::default()
                },
            )?,
        };
        let home = if config.home.is_empty() {
            vec![0.0; chain.dof()]
        } else {
            config.home.clone()
        };
        if home.len() != chain.dof() {
            return Err(ArmError::Config(format!(
                "home has {} values for {} joints",
                home.len(),
                chain.dof()
            )));
        }
        if !chain.within_limits(&home) {
            return Err(ArmError::Config("home is outside the joint limits".into()));
        }
        if !(config.camera_radius >= 0.0 && config.camera_radius.is_finite()) {
            return Err(ArmError::Config("camera_radius must be ≥ 0".into()));
        }
        let flange_from_camera = config.flange_from_camera.isometry();
        let n = chain.dof();
        let tool_capsules = if config.camera_radius > 0.0 {
            vec![LinkCapsule {
                link: n + 1,
                a: Point3::origin(),
                b: Point3::from(flange_from_camera.translation.vector),
                radius: config.camera_radius,
            }]
        } else {
            Vec::new()
        };
        Ok(Self {
            chain,
            world_from_base: config.world_from_base.isometry(),
            flange_from_camera,
            tool_capsules,
            home,
        })
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.chain.dof()
    }

    /// The camera pose at configuration `q`.
    pub fn world_from_camera(&self, q: &[f64]) -> Isometry3<f64> {
        self.world_from_base * self.chain.fk(q) * self.flange_from_camera
    }

    /// All link and tool capsules in the world at configuration `q`.
    pub fn capsules_in_world(&self, q: &[f64]) -> Vec<WorldCapsule> {
        let links = self.chain.link_poses(q);
        let flange = links[links.len() - 1] * self.chain.last_from_flange;
        let mut out = Vec::with_capacity(self.chain.capsules.len() + self.tool_capsules.len());
        for c in &self.chain.capsules {
            let world_from_link = self.world_from_base * links[c.link.min(links.len() - 1)];
            out.push(WorldCapsule {
                link: c.link,
                a: world_from_link * c.a,
                b: world_from_link * c.b,
                radius: c.radius,
            });
        }
        for c in &self.tool_capsules {
            let world_from_flange = self.world_from_base * flange;
            out.push(WorldCapsule {
                link: c.link,
                a: world_from_flange * c.a,
                b: world_from_flange * c.b,
                radius: c.radius,
            });
        }
        out
    }

    /// IK for a camera pose: all solutions within the joint limits (nearest-to-seed
    /// representation), not yet checked for collisions.
    pub fn ik_camera(
        &self,
        world_from_camera: &Isometry3<f64>,
        seed: &[f64],
        options: &IkOptions,
    ) -> Vec<Vec<f64>> {
        let base_from_flange =
            self.world_from_base.inverse() * world_from_camera * self.flange_from_camera.inverse();
        ik::solve(&self.chain, &base_from_flange, seed, options)
    }

    /// How far any point of the arm or its tool may move per radian of total joint motion.
    pub fn lever(&self) -> f64 {
        let tool = self
            .tool_capsules
            .iter()
            .map(|c| c.a.coords.norm().max(c.b.coords.norm()) + c.radius)
            .fold(0.0, f64::max);
        self.chain.reach() + tool
    }

    /// The camera's position at `q`.
    pub fn camera_position(&self, q: &[f64]) -> Point3<f64> {
        Point3::from(self.world_from_camera(q).translation.vector)
    }
}

/// Distance between joint configurations (Euclidean, rad).
pub fn joint_distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// The configuration a fraction `s` of the way along the straight joint segment `a → b`.
pub fn interpolate(a: &[f64], b: &[f64], s: f64) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x + (y - x) * s).collect()
}
