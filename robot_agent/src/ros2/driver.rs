//! The ROS 2 arm behind [`Robot`]: trajectories as `FollowJointTrajectory` goals, joints from
//! `JointState`, captures from `Image` + `CameraInfo`, all through the bridge's Zenoh keys.
//! Every timeout and mismatch is an error of the step ([`RobotError`]), never a panic.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use protocol::{Camera, Intrinsics, RgbImage};
use rand::Rng;
use zenoh::Wait;

use super::msgs::{
    self, goal_status, CameraInfo, CancelGoalRequest, CancelGoalResponse,
    FollowJointTrajectoryGoal, FollowJointTrajectoryResult, GetResultRequest, GetResultResponse,
    GoalId, GoalInfo, Header, Image, JointState, JointTrajectory, JointTrajectoryPoint,
    RosDuration, SendGoalRequest, SendGoalResponse, Time,
};
use super::Ros2Config;
use crate::arm::{joint_distance, Arm};
use crate::motion::Trajectory;
use crate::robot::{Capture, Robot, RobotError, StopSignal};

/// Why the ROS 2 driver could not start.
#[derive(Debug, thiserror::Error)]
pub enum Ros2Error {
    /// Zenoh refused a declaration.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The arm and the config disagree.
    #[error("ros2 driver: {0}")]
    Config(String),
}

/// The newest message of a topic and when it arrived.
#[derive(Default)]
struct Latest<T> {
    value: Option<T>,
    arrivals: u64,
}

type Shared<T> = Arc<Mutex<Latest<T>>>;

type ImageSubscriber =
    zenoh::pubsub::Subscriber<zenoh::handlers::RingChannelHandler<zenoh::sample::Sample>>;

/// A ROS 2 arm with its camera.
pub struct Ros2Arm {
    arm: Arm,
    intrinsics: Intrinsics,
    config: Ros2Config,
    session: zenoh::Session,
    joint_states: Shared<JointState>,
    camera_info: Shared<CameraInfo>,
    images: ImageSubscriber,
    masks: Option<ImageSubscriber>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    stop: StopSignal,
    /// Images must be stamped at or after this (the last motion's end plus the settle time).
    settled_at: Time,
}

fn fault(e: impl std::fmt::Display) -> RobotError {
    RobotError::Fault(e.to_string())
}

/// A subscriber that keeps the newest decodable message of a topic (undecodable ones are
/// logged and dropped: a distribution mismatch shows up here).
fn keep_latest<T: serde::de::DeserializeOwned + Send + 'static>(
    session: &zenoh::Session,
    key: &str,
) -> Result<(Shared<T>, zenoh::pubsub::Subscriber<()>), Ros2Error> {
    let shared: Shared<T> = Arc::new(Mutex::new(Latest {
        value: None,
        arrivals: 0,
    }));
    let sink = shared.clone();
    let topic = key.to_string();
    let subscriber = session
        .declare_subscriber(key.to_string())
        .callback(
            move |sample| match msgs::decode::<T>(&sample.payload().to_bytes()) {
                Ok(m) => {
                    if let Ok(mut l) = sink.lock() {
                        l.value = Some(m);
                        l.arrivals += 1;
                    }
                }
                Err(e) => tracing::warn!("{topic}: undecodable message: {e}"),
            },
        )
        .wait()
        .map_err(|e| Ros2Error::Zenoh(e.to_string()))?;
    Ok((shared, subscriber))
}

/// Waits for a message that arrived after `after` arrivals, up to `timeout`.
fn wait_newer<T: Clone>(
    shared: &Shared<T>,
    after: u64,
    timeout: Duration,
    what: &str,
) -> Result<T, RobotError> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Ok(l) = shared.lock() {
            if l.arrivals > after {
                if let Some(v) = &l.value {
                    return Ok(v.clone());
                }
            }
        }
        if Instant::now() >= deadline {
            return Err(RobotError::Fault(format!(
                "no {what} within {:.1} s",
                timeout.as_secs_f64()
            )));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn arrivals<T>(shared: &Shared<T>) -> u64 {
    shared.lock().map_or(0, |l| l.arrivals)
}

/// A `sensor_msgs/Image` as RGB8 (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`; rows may be
/// padded to `step`).
pub fn image_to_rgb(image: &Image) -> Result<RgbImage, String> {
    let (channels, order): (usize, [usize; 3]) = match image.encoding.as_str() {
        "rgb8" => (3, [0, 1, 2]),
        "bgr8" => (3, [2, 1, 0]),
        "rgba8" => (4, [0, 1, 2]),
        "bgra8" => (4, [2, 1, 0]),
        "mono8" | "8UC1" => (1, [0, 0, 0]),
        other => {
            return Err(format!(
                "image encoding {other:?} is not one of rgb8, bgr8, rgba8, bgra8, mono8"
            ))
        }
    };
    let (w, h) = (image.width as usize, image.height as usize);
    let row = w * channels;
    let step = image.step as usize;
    if w == 0 || h == 0 {
        return Err(format!("empty image {w}x{h}"));
    }
    if step < row {
        return Err(format!("step {step} is shorter than a row of {row} bytes"));
    }
    if image.data.len() < step * (h - 1) + row {
        return Err(format!(
            "{} bytes of pixels for {h} rows of step {step}",
            image.data.len()
        ));
    }
    let mut out = RgbImage::new(image.width, image.height);
    for y in 0..h {
        let src = &image.data[y * step..y * step + row];
        for (x, px) in src.chunks_exact(channels).enumerate() {
            let o = (y * w + x) * 3;
            for c in 0..3 {
                out.data[o + c] = px[order[c]];
            }
        }
    }
    Ok(out)
}

impl Ros2Arm {
    /// Connects the driver on `session` (the bridge's Zenoh network): subscribes to the joint
    /// states, the image and the camera info. `intrinsics` is the declared camera (what the
    /// server plans with); `stop` cancels a motion in flight.
    pub fn new(
        arm: Arm,
        intrinsics: Intrinsics,
        config: Ros2Config,
        session: zenoh::Session,
        stop: StopSignal,
    ) -> Result<Self, Ros2Error> {
        config.check().map_err(Ros2Error::Config)?;
        if config.joint_names.len() != arm.dof() {
            return Err(Ros2Error::Config(format!(
                "{} joint names for an arm with {} joints",
                config.joint_names.len(),
                arm.dof()
            )));
        }
        let (joint_states, js) =
            keep_latest::<JointState>(&session, &config.key(&config.joint_states_topic))?;
        let (camera_info, ci) =
            keep_latest::<CameraInfo>(&session, &config.key(&config.camera_info_topic))?;
        let images = session
            .declare_subscriber(config.key(&config.image_topic))
            .with(zenoh::handlers::RingChannel::new(4))
            .wait()
            .map_err(|e| Ros2Error::Zenoh(e.to_string()))?;
        let masks = match &config.mask_topic {
            Some(topic) => Some(
                session
                    .declare_subscriber(config.key(topic))
                    .with(zenoh::handlers::RingChannel::new(8))
                    .wait()
                    .map_err(|e| Ros2Error::Zenoh(e.to_string()))?,
            ),
            None => None,
        };
        Ok(Self {
            arm,
            intrinsics,
            config,
            session,
            joint_states,
            camera_info,
            images,
            masks,
            _subscribers: vec![js, ci],
            stop,
            settled_at: Time::default(),
        })
    }

    fn secs(s: f64) -> Duration {
        Duration::from_secs_f64(s)
    }

    /// The configured joints' positions from a joint state, in the arm's order.
    fn map_joints(&self, state: &JointState) -> Result<Vec<f64>, RobotError> {
        if state.position.len() != state.name.len() {
            return Err(RobotError::Fault(format!(
                "joint state has {} names but {} positions",
                state.name.len(),
                state.position.len()
            )));
        }
        self.config
            .joint_names
            .iter()
            .map(|want| {
                state
                    .name
                    .iter()
                    .position(|n| n == want)
                    .map(|i| state.position[i])
                    .ok_or_else(|| {
                        RobotError::Fault(format!(
                            "joint {want:?} is not in {} (it has {:?}); check ros2.joint_names",
                            self.config.joint_states_topic, state.name
                        ))
                    })
            })
            .collect()
    }

    /// One query to a queryable of the action; the first reply decoded as `T`.
    fn call<T: serde::de::DeserializeOwned>(
        &self,
        part: &str,
        request: &[u8],
        timeout: Duration,
    ) -> Result<T, RobotError> {
        let key = self.config.action_key(part);
        let replies = self
            .session
            .get(key.clone())
            .payload(request.to_vec())
            .timeout(timeout)
            .wait()
            .map_err(fault)?;
        let deadline = Instant::now() + timeout;
        loop {
            let slice = deadline
                .saturating_duration_since(Instant::now())
                .min(Duration::from_millis(50));
            match replies.recv_timeout(slice) {
                Ok(Some(reply)) => {
                    let sample = reply.result().map_err(|e| {
                        RobotError::Fault(format!(
                            "{key}: error reply {:?}",
                            e.payload().try_to_string().unwrap_or_default()
                        ))
                    })?;
                    return msgs::decode::<T>(&sample.payload().to_bytes())
                        .map_err(|e| RobotError::Fault(format!("{key}: reply: {e}")));
                }
                Ok(None) if Instant::now() < deadline => {
                    if part == "get_result" && self.stop.aborted() {
                        return Err(RobotError::Cancelled("stop requested".into()));
                    }
                }
                // No reply before the deadline, or the query ended without one (no
                // queryable: the bridge or the controller is not there).
                _ => {
                    return Err(RobotError::Fault(format!(
                        "no reply on {key} within {:.1} s (is the bridge running and the \
                         controller active?)",
                        timeout.as_secs_f64()
                    )))
                }
            }
        }
    }

    /// The goal for a trajectory: points every `sample_period_s`, ending at rest on the last
    /// waypoint (positions only: the controller interpolates between close points).
    fn goal(&self, trajectory: &Trajectory) -> FollowJointTrajectoryGoal {
        let duration = trajectory.duration();
        let period = self.config.sample_period_s;
        let steps = ((duration / period).ceil() as usize).max(1);
        let points = (1..=steps)
            .map(|k| {
                let t = duration * k as f64 / steps as f64;
                let last = k == steps;
                JointTrajectoryPoint {
                    positions: if last {
                        trajectory.waypoints.last().cloned().unwrap_or_default()
                    } else {
                        trajectory.sample(t)
                    },
                    velocities: if last {
                        vec![0.0; self.arm.dof()]
                    } else {
                        Vec::new()
                    },
                    time_from_start: RosDuration::from_secs_f64(t.max(period)),
                    ..JointTrajectoryPoint::default()
                }
            })
            .collect();
        FollowJointTrajectoryGoal {
            trajectory: JointTrajectory {
                header: Header::default(),
                joint_names: self.config.joint_names.clone(),
                points,
            },
            goal_time_tolerance: RosDuration::from_secs_f64(self.config.goal_time_tolerance_s),
            ..FollowJointTrajectoryGoal::default()
        }
    }

    /// The mask stamped like `image`.
    fn mask_for(
        &self,
        masks: &ImageSubscriber,
        image: &Image,
        deadline: Instant,
    ) -> Result<protocol::Mask, RobotError> {
        let topic = self
            .config
            .mask_topic
            .as_deref()
            .unwrap_or("the mask topic");
        loop {
            let slice = deadline.saturating_duration_since(Instant::now());
            if slice.is_zero() {
                return Err(RobotError::Capture(format!(
                    "no mask on {topic} stamped like the image ({:.3} s)",
                    image.header.stamp.as_secs_f64()
                )));
            }
            let Some(sample) = masks
                .recv_timeout(slice.min(Duration::from_millis(50)))
                .map_err(|e| RobotError::Capture(e.to_string()))?
            else {
                continue;
            };
            let m: Image = msgs::decode(&sample.payload().to_bytes())
                .map_err(|e| RobotError::Capture(format!("{topic}: {e}")))?;
            if m.header.stamp != image.header.stamp {
                continue;
            }
            if m.encoding != "mono8" && m.encoding != "8UC1" {
                return Err(RobotError::Capture(format!(
                    "{topic}: mask encoding {:?} is not mono8",
                    m.encoding
                )));
            }
            if (m.width, m.height) != (image.width, image.height) {
                return Err(RobotError::Capture(format!(
                    "{topic}: a {}x{} mask for a {}x{} image",
                    m.width, m.height, image.width, image.height
                )));
            }
            let grey = image_to_rgb(&m).map_err(RobotError::Capture)?;
            let mut mask = protocol::Mask::new(m.width, m.height);
            for (o, px) in mask.data.iter_mut().zip(grey.data.chunks_exact(3)) {
                *o = if px[0] > 0 { 255 } else { 0 };
            }
            return Ok(mask);
        }
    }

    fn cancel(&self, goal_id: GoalId) -> Result<(), RobotError> {
        let request = msgs::encode(&CancelGoalRequest {
            goal_info: GoalInfo {
                goal_id,
                stamp: Time::default(),
            },
        })
        .map_err(fault)?;
        let response: CancelGoalResponse = self.call(
            "cancel_goal",
            &request,
            Self::secs(self.config.goal_timeout_s),
        )?;
        tracing::warn!(
            "cancel_goal answered {} ({} goals cancelling)",
            response.return_code,
            response.goals_canceling.len()
        );
        Ok(())
    }
}

impl Robot for Ros2Arm {
    fn arm(&self) -> &Arm {
        &self.arm
    }

    fn joints(&self) -> Result<Vec<f64>, RobotError> {
        let seen = arrivals(&self.joint_states);
        let state = wait_newer(
            &self.joint_states,
            seen,
            Self::secs(self.config.joint_state_timeout_s),
            &format!("joint state on {}", self.config.joint_states_topic),
        )?;
        self.map_joints(&state)
    }

    fn execute(&mut self, trajectory: &Trajectory) -> Result<(), RobotError> {
        let (Some(first), Some(last)) = (trajectory.waypoints.first(), trajectory.waypoints.last())
        else {
            return Err(RobotError::Rejected("empty trajectory".into()));
        };
        if trajectory
            .waypoints
            .iter()
            .any(|w| w.len() != self.arm.dof())
        {
            return Err(RobotError::Rejected("wrong number of joints".into()));
        }
        if self.stop.aborted() {
            return Err(RobotError::Cancelled("stop requested".into()));
        }
        // Measured before every motion: the trajectory must start where the arm is.
        let now = self.joints()?;
        let offset = joint_distance(first, &now);
        if offset > self.config.joint_tolerance {
            return Err(RobotError::NotAtStart(offset));
        }
        let mut goal_id = GoalId::default();
        rand::rng().fill(&mut goal_id.uuid);
        let request = msgs::encode(&SendGoalRequest {
            goal_id,
            goal: self.goal(trajectory),
        })
        .map_err(fault)?;
        let response: SendGoalResponse = self.call(
            "send_goal",
            &request,
            Self::secs(self.config.goal_timeout_s),
        )?;
        if !response.accepted {
            return Err(RobotError::Rejected(format!(
                "the controller {} rejected the goal",
                self.config.controller
            )));
        }
        let request = msgs::encode(&GetResultRequest { goal_id }).map_err(fault)?;
        let wait =
            trajectory.duration() + self.config.goal_time_tolerance_s + self.config.result_margin_s;
        let result: GetResultResponse = match self.call("get_result", &request, Self::secs(wait)) {
            Ok(r) => r,
            Err(e) => {
                // Whatever ended the wait (a stop, a timeout), the arm must not go on.
                if let Err(c) = self.cancel(goal_id) {
                    tracing::error!("cancelling the goal failed: {c}");
                }
                return Err(e);
            }
        };
        let FollowJointTrajectoryResult {
            error_code,
            error_string,
        } = result.result;
        if result.status != goal_status::SUCCEEDED || error_code != 0 {
            return Err(RobotError::Fault(format!(
                "trajectory goal {} with error {} ({}): {error_string}",
                goal_status::name(result.status),
                error_code,
                FollowJointTrajectoryResult::code_name(error_code)
            )));
        }
        self.settled_at = Time::from_secs_f64(Time::now().as_secs_f64() + self.config.settle_s);
        let reached = self.joints()?;
        let miss = joint_distance(last, &reached);
        if miss > self.config.joint_tolerance {
            return Err(RobotError::Fault(format!(
                "the arm stopped {miss:.4} rad from the trajectory's end"
            )));
        }
        Ok(())
    }

    fn capture(&mut self) -> Result<Capture, RobotError> {
        let timeout = Self::secs(self.config.image_timeout_s);
        let topic = &self.config.image_topic;
        let deadline = Instant::now() + timeout;
        let image = loop {
            let slice = deadline.saturating_duration_since(Instant::now());
            if slice.is_zero() {
                return Err(RobotError::Capture(format!(
                    "no image on {topic} stamped after the arm settled within {:.1} s",
                    timeout.as_secs_f64()
                )));
            }
            let Some(sample) = self
                .images
                .recv_timeout(slice.min(Duration::from_millis(50)))
                .map_err(|e| RobotError::Capture(e.to_string()))?
            else {
                continue;
            };
            let image: Image = msgs::decode(&sample.payload().to_bytes())
                .map_err(|e| RobotError::Capture(format!("{topic}: {e}")))?;
            if image.header.stamp >= self.settled_at {
                break image;
            }
        };
        if (image.width, image.height) != (self.intrinsics.width, self.intrinsics.height) {
            return Err(RobotError::Capture(format!(
                "{topic} gives {}x{} images but [camera] declares {}x{}",
                image.width, image.height, self.intrinsics.width, self.intrinsics.height
            )));
        }
        let info = wait_newer(
            &self.camera_info,
            0,
            timeout,
            &format!("camera info on {}", self.config.camera_info_topic),
        )
        .map_err(|e| RobotError::Capture(e.to_string()))?;
        if (info.width, info.height) != (image.width, image.height) {
            return Err(RobotError::Capture(format!(
                "{} says {}x{} but the images are {}x{}",
                self.config.camera_info_topic, info.width, info.height, image.width, image.height
            )));
        }
        let (fx, fy) = (info.k[0], info.k[4]);
        if (fx - self.intrinsics.fx).abs() > 0.01 * self.intrinsics.fx
            || (fy - self.intrinsics.fy).abs() > 0.01 * self.intrinsics.fy
        {
            tracing::warn!(
                "camera info focal lengths ({fx:.1}, {fy:.1}) differ from [camera] ({:.1}, {:.1}); \
                 the config's calibration is used",
                self.intrinsics.fx,
                self.intrinsics.fy
            );
        }
        let rgb = image_to_rgb(&image).map_err(RobotError::Capture)?;
        let mask = match &self.masks {
            Some(masks) => Some(self.mask_for(masks, &image, deadline)?),
            None => None,
        };
        let joints = self.joints()?;
        Ok(Capture {
            image: rgb,
            mask,
            camera: Camera {
                intrinsics: self.intrinsics,
                world_from_camera: self.arm.world_from_camera(&joints),
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn images_of_every_supported_encoding_become_rgb() {
        let px = |enc: &str, step: u32, data: Vec<u8>| Image {
            encoding: enc.into(),
            width: 2,
            height: 1,
            step,
            data,
            ..Image::default()
        };
        let want = vec![1, 2, 3, 4, 5, 6];
        let cases = [
            px("rgb8", 6, vec![1, 2, 3, 4, 5, 6]),
            px("bgr8", 6, vec![3, 2, 1, 6, 5, 4]),
            px("rgba8", 8, vec![1, 2, 3, 9, 4, 5, 6, 9]),
            px("bgra8", 8, vec![3, 2, 1, 9, 6, 5, 4, 9]),
            px("rgb8", 8, vec![1, 2, 3, 4, 5, 6, 0, 0]),
        ];
        for image in cases {
            assert_eq!(
                image_to_rgb(&image).expect("converts").data,
                want,
                "{image:?}"
            );
        }
        let mono = image_to_rgb(&px("mono8", 2, vec![7, 8])).expect("mono");
        assert_eq!(mono.data, vec![7, 7, 7, 8, 8, 8]);
        let err = image_to_rgb(&px("16UC1", 4, vec![0; 4])).expect_err("depth");
        assert!(err.contains("16UC1"), "{err}");
        assert!(image_to_rgb(&px("rgb8", 6, vec![0; 5])).is_err());
        assert!(image_to_rgb(&px("rgb8", 5, vec![0; 6])).is_err());
    }
}
