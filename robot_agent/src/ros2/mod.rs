//! `driver = "ros2"`: a ROS 2 arm and camera reached through `zenoh-bridge-ros2dds` (the Zenoh
//! project's ROS 2 bridge), so the agent needs no ROS installation.
//!
//! The bridge's mapping (zenoh-plugin-ros2dds 1.x): a ROS 2 name `/a/b` is the Zenoh key `a/b`,
//! prefixed by the bridge's `namespace` when one is set (`/bot1` → `bot1/a/b`). A topic's
//! samples are published on its key, each payload the message's CDR bytes with their 4-byte
//! encapsulation header. A service is a queryable on its key: the query's payload is the
//! request's CDR bytes (header included), the reply's payload the response's. An action `/x`
//! is three such queryables — `x/_action/send_goal`, `x/_action/cancel_goal`,
//! `x/_action/get_result` — and two topics, `x/_action/feedback` and `x/_action/status`.
//!
//! The driver ([`Ros2Arm`]) sends `control_msgs/action/FollowJointTrajectory` goals to
//! [`Ros2Config::controller`], reads `sensor_msgs/JointState` before and after every motion,
//! and captures `sensor_msgs/Image` with `sensor_msgs/CameraInfo`. The messages and their
//! per-distribution layouts: [`msgs`].

use serde::{Deserialize, Serialize};

mod driver;
pub mod msgs;

pub use driver::{image_to_rgb, Ros2Arm, Ros2Error};

/// The ROS 2 distribution of the arm's computer: it fixes the message layouts (CDR has no
/// field names, so both sides must use the same definitions).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RosDistribution {
    /// Humble Hawksbill (control_msgs 4.x).
    Humble,
    /// Jazzy Jalisco (control_msgs 5.x): the same layouts as humble for every message used.
    Jazzy,
    /// Rolling (control_msgs 6.x): the trajectory feedback carries `index` and
    /// `multi_dof_index`.
    Rolling,
}

/// `[ros2]` of `robot.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2Config {
    /// The arm computer's ROS 2 distribution (`humble`, `jazzy`, `rolling`).
    pub distribution: RosDistribution,
    /// Zenoh endpoints of the bridge (it listens on `tcp/…:7447` by default); empty: the
    /// bridge is reached through the server connection (the bridge connects to the server's
    /// router).
    #[serde(default)]
    pub bridge_connect: Vec<String>,
    /// The bridge's `namespace` setting (`/` when none).
    #[serde(default = "default_namespace")]
    pub namespace: String,
    /// The `FollowJointTrajectory` action of the trajectory controller.
    #[serde(default = "default_controller")]
    pub controller: String,
    /// The `sensor_msgs/JointState` topic.
    #[serde(default = "default_joint_states")]
    pub joint_states_topic: String,
    /// The `sensor_msgs/Image` topic (`rgb8`, `bgr8`, `rgba8`, `bgra8` or `mono8`).
    pub image_topic: String,
    /// The `sensor_msgs/CameraInfo` topic (its size must match `[camera]`).
    pub camera_info_topic: String,
    /// A `sensor_msgs/Image` topic (`mono8`, non-zero = object) with the object mask of each
    /// image, stamped like it (e.g. a segmentation node's output); absent: captures carry no
    /// mask.
    #[serde(default)]
    pub mask_topic: Option<String>,
    /// The controller's joint names, in the arm model's joint order.
    #[serde(default = "default_joint_names")]
    pub joint_names: Vec<String>,
    /// Time between the trajectory points sent to the controller (s).
    #[serde(default = "default_sample_period")]
    pub sample_period_s: f64,
    /// How late the controller may reach the goal (`goal_time_tolerance`, s).
    #[serde(default = "default_goal_time_tolerance")]
    pub goal_time_tolerance_s: f64,
    /// Largest joint difference (rad) between the measured joints and a trajectory's start,
    /// and between its end and the joints measured after it.
    #[serde(default = "default_joint_tolerance")]
    pub joint_tolerance: f64,
    /// How long to wait for the answer to `send_goal` / `cancel_goal` (s).
    #[serde(default = "default_goal_timeout")]
    pub goal_timeout_s: f64,
    /// How long past the trajectory's own duration to wait for its result (s).
    #[serde(default = "default_result_margin")]
    pub result_margin_s: f64,
    /// How long to wait for a joint state (s).
    #[serde(default = "default_joint_state_timeout")]
    pub joint_state_timeout_s: f64,
    /// How long to wait for an image stamped after the arm settled (s).
    #[serde(default = "default_image_timeout")]
    pub image_timeout_s: f64,
    /// Time after the result before an image counts as taken at rest (s; its stamp must be
    /// at least this much after the result arrived, by this computer's clock — keep the
    /// clocks synchronised).
    #[serde(default = "default_settle")]
    pub settle_s: f64,
}

fn default_namespace() -> String {
    "/".into()
}
fn default_controller() -> String {
    "/scaled_joint_trajectory_controller/follow_joint_trajectory".into()
}
fn default_joint_states() -> String {
    "/joint_states".into()
}
fn default_joint_names() -> Vec<String> {
    [
        "shoulder_pan_joint",
        "shoulder_lift_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
    ]
    .map(String::from)
    .to_vec()
}
fn default_sample_period() -> f64 {
    0.05
}
fn default_goal_time_tolerance() -> f64 {
    0.5
}
fn default_joint_tolerance() -> f64 {
    0.01
}
fn default_goal_timeout() -> f64 {
    5.0
}
fn default_result_margin() -> f64 {
    10.0
}
fn default_joint_state_timeout() -> f64 {
    2.0
}
fn default_image_timeout() -> f64 {
    5.0
}
fn default_settle() -> f64 {
    0.2
}

/// Why a ROS 2 name cannot be mapped to a Zenoh key.
fn check_name(what: &str, name: &str) -> Result<(), String> {
    let ok = name.starts_with('/')
        && name.len() > 1
        && !name.ends_with('/')
        && !name.contains("//")
        && name[1..]
            .split('/')
            .all(|t| t.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'));
    if ok {
        Ok(())
    } else {
        Err(format!(
            "ros2.{what} = {name:?} is not an absolute ROS 2 name (/a/b, letters, digits, _)"
        ))
    }
}

impl Ros2Config {
    /// Checks names and numbers.
    pub fn check(&self) -> Result<(), String> {
        if self.namespace != "/" {
            check_name("namespace", &self.namespace)?;
        }
        check_name("controller", &self.controller)?;
        check_name("joint_states_topic", &self.joint_states_topic)?;
        check_name("image_topic", &self.image_topic)?;
        check_name("camera_info_topic", &self.camera_info_topic)?;
        if let Some(mask) = &self.mask_topic {
            check_name("mask_topic", mask)?;
        }
        if self.joint_names.iter().any(String::is_empty) {
            return Err("ros2.joint_names has an empty name".into());
        }
        let mut sorted = self.joint_names.clone();
        sorted.sort();
        sorted.dedup();
        if sorted.len() != self.joint_names.len() {
            return Err("ros2.joint_names names a joint twice".into());
        }
        for (name, v) in [
            ("sample_period_s", self.sample_period_s),
            ("goal_timeout_s", self.goal_timeout_s),
            ("joint_state_timeout_s", self.joint_state_timeout_s),
            ("image_timeout_s", self.image_timeout_s),
            ("joint_tolerance", self.joint_tolerance),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("ros2.{name} = {v} must be > 0"));
            }
        }
        for (name, v) in [
            ("goal_time_tolerance_s", self.goal_time_tolerance_s),
            ("result_margin_s", self.result_margin_s),
            ("settle_s", self.settle_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("ros2.{name} = {v} must be ≥ 0"));
            }
        }
        Ok(())
    }

    /// The Zenoh key of a ROS 2 name, as the bridge maps it.
    pub fn key(&self, ros_name: &str) -> String {
        let name = ros_name.trim_start_matches('/');
        if self.namespace == "/" {
            name.to_string()
        } else {
            format!("{}/{name}", self.namespace.trim_start_matches('/'))
        }
    }

    /// The key of one of the controller action's parts (`send_goal`, `cancel_goal`,
    /// `get_result`, `feedback`, `status`).
    pub fn action_key(&self, part: &str) -> String {
        format!("{}/_action/{part}", self.key(&self.controller))
    }

    /// A config with the defaults, for the given camera topics.
    pub fn with_topics(distribution: RosDistribution, image: &str, camera_info: &str) -> Self {
        Self {
            distribution,
            bridge_connect: Vec::new(),
            namespace: default_namespace(),
            controller: default_controller(),
            joint_states_topic: default_joint_states(),
            image_topic: image.into(),
            camera_info_topic: camera_info.into(),
            mask_topic: None,
            joint_names: default_joint_names(),
            sample_period_s: default_sample_period(),
            goal_time_tolerance_s: default_goal_time_tolerance(),
            joint_tolerance: default_joint_tolerance(),
            goal_timeout_s: default_goal_timeout(),
            result_margin_s: default_result_margin(),
            joint_state_timeout_s: default_joint_state_timeout(),
            image_timeout_s: default_image_timeout(),
            settle_s: default_settle(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_map_to_the_bridges_keys() {
        let mut c = Ros2Config::with_topics(
            RosDistribution::Humble,
            "/camera/color/image_raw",
            "/camera/color/camera_info",
        );
        assert_eq!(c.key("/joint_states"), "joint_states");
        assert_eq!(
            c.action_key("send_goal"),
            "scaled_joint_trajectory_controller/follow_joint_trajectory/_action/send_goal"
        );
        c.namespace = "/bot1".into();
        assert_eq!(c.key("/joint_states"), "bot1/joint_states");
        assert_eq!(
            c.action_key("get_result"),
            "bot1/scaled_joint_trajectory_controller/follow_joint_trajectory/_action/get_result"
        );
        assert!(c.check().is_ok());
        for bad in ["joint_states", "/a//b", "/a/", "/a b", "/a/*"] {
            c.joint_states_topic = bad.into();
            assert!(c.check().is_err(), "{bad}");
        }
        c.joint_states_topic = "/joint_states".into();
        c.joint_names[1] = c.joint_names[0].clone();
        assert!(c.check().expect_err("a joint twice").contains("twice"));
    }
}
