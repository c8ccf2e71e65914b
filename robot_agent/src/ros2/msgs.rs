//! The ROS 2 messages the driver speaks, as their CDR bytes (XCDR1, little endian, the
//! encoding ROS 2's DDS layers use): a 4-byte encapsulation header `00 01 00 00`, then the
//! fields in definition order, no names, each primitive aligned to its own size counted from
//! the first byte after the header; strings as `u32` length (with the NUL) + bytes + NUL;
//! sequences as `u32` count + elements; fixed arrays without a count. Serialisation is the
//! `cdr-encoding` crate's over these serde structs; the field order is each type's definition
//! in the target distribution (see [`RosDistribution`]). Every type is checked byte for byte
//! against the Python package `rosbags` in `robot_agent/tests/cdr_rosbags.rs`.
//!
//! Action wrappers are those `rosidl` generates for `control_msgs/action/FollowJointTrajectory`
//! (`_SendGoal_Request` = goal id + goal, `_GetResult_Response` = status + result, ...) and the
//! generic `action_msgs` services and topics.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::RosDistribution;

/// The CDR encapsulation header of little-endian plain CDR (`CDR_LE`).
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why bytes are not the expected message.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    /// Too short for the encapsulation header.
    #[error("{0} bytes is too short for a CDR payload")]
    TooShort(usize),
    /// An encapsulation other than plain CDR.
    #[error("unsupported CDR encapsulation {0:02x?} (expected plain CDR, little or big endian)")]
    Encapsulation([u8; 2]),
    /// The body does not decode.
    #[error("CDR body: {0}")]
    Body(String),
    /// Bytes left after the message (beyond the ≤ 3 bytes of DDS padding).
    #[error("{0} bytes after the message")]
    Trailing(usize),
}

/// Encodes a message with the little-endian encapsulation header.
pub fn encode<T: Serialize>(message: &T) -> Result<Vec<u8>, CdrError> {
    let body = cdr_encoding::to_vec::<T, byteorder::LittleEndian>(message)
        .map_err(|e| CdrError::Body(e.to_string()))?;
    let mut out = Vec::with_capacity(body.len() + 4);
    out.extend_from_slice(&CDR_LE_HEADER);
    out.extend_from_slice(&body);
    Ok(out)
}

/// Decodes a message (either endianness); up to 3 bytes of padding may follow it, anything
/// more is refused.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CdrError> {
    if bytes.len() < 4 {
        return Err(CdrError::TooShort(bytes.len()));
    }
    let body = &bytes[4..];
    let (message, used) = match [bytes[0], bytes[1]] {
        [0x00, 0x01] => cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body),
        [0x00, 0x00] => cdr_encoding::from_bytes::<T, byteorder::BigEndian>(body),
        other => return Err(CdrError::Encapsulation(other)),
    }
    .map_err(|e| CdrError::Body(e.to_string()))?;
    let rest = body.len().saturating_sub(used);
    if rest > 3 {
        return Err(CdrError::Trailing(rest));
    }
    Ok(message)
}

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, `< 1e9`.
    pub nanosec: u32,
}

impl Time {
    /// From seconds since the epoch.
    pub fn from_secs_f64(t: f64) -> Self {
        let sec = t.floor();
        Self {
            sec: sec as i32,
            nanosec: (((t - sec) * 1e9) as u32).min(999_999_999),
        }
    }

    /// Seconds since the epoch.
    pub fn as_secs_f64(&self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }

    /// Now, by the system clock (ROS 2 time without simulated time).
    pub fn now() -> Self {
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs_f64())
            .unwrap_or(0.0);
        Self::from_secs_f64(t)
    }
}

/// `builtin_interfaces/msg/Duration`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RosDuration {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, `< 1e9`.
    pub nanosec: u32,
}

impl RosDuration {
    /// From seconds (≥ 0).
    pub fn from_secs_f64(t: f64) -> Self {
        let Time { sec, nanosec } = Time::from_secs_f64(t.max(0.0));
        Self { sec, nanosec }
    }

    /// Seconds.
    pub fn as_secs_f64(&self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Stamp.
    pub stamp: Time,
    /// Frame.
    pub frame_id: String,
}

/// `sensor_msgs/msg/JointState`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    /// Header.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions (rad or m).
    pub position: Vec<f64>,
    /// Velocities.
    pub velocity: Vec<f64>,
    /// Efforts.
    pub effort: Vec<f64>,
}

/// `sensor_msgs/msg/Image`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Image {
    /// Header (stamp = exposure time).
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`, ...).
    pub encoding: String,
    /// Big-endian data (irrelevant for 8-bit encodings).
    pub is_bigendian: u8,
    /// Row length in bytes.
    pub step: u32,
    /// Pixels, `step × height` bytes.
    pub data: Vec<u8>,
}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RegionOfInterest {
    /// Left.
    pub x_offset: u32,
    /// Top.
    pub y_offset: u32,
    /// Height.
    pub height: u32,
    /// Width.
    pub width: u32,
    /// Whether to rectify.
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Header.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// `plumb_bob` (k1 k2 t1 t2 k3), `rational_polynomial`, ...
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Intrinsic matrix, row-major.
    pub k: [f64; 9],
    /// Rectification rotation, row-major.
    pub r: [f64; 9],
    /// Projection matrix, row-major 3×4.
    pub p: [f64; 12],
    /// Binning x.
    pub binning_x: u32,
    /// Binning y.
    pub binning_y: u32,
    /// Region of interest.
    pub roi: RegionOfInterest,
}

/// `trajectory_msgs/msg/JointTrajectoryPoint`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointTrajectoryPoint {
    /// Positions.
    pub positions: Vec<f64>,
    /// Velocities (empty or one per joint).
    pub velocities: Vec<f64>,
    /// Accelerations.
    pub accelerations: Vec<f64>,
    /// Efforts.
    pub effort: Vec<f64>,
    /// When to be there, from the trajectory's start.
    pub time_from_start: RosDuration,
}

/// `trajectory_msgs/msg/JointTrajectory`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointTrajectory {
    /// Header (stamp 0: start now).
    pub header: Header,
    /// Joint names, the points' order.
    pub joint_names: Vec<String>,
    /// Points.
    pub points: Vec<JointTrajectoryPoint>,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

/// `geometry_msgs/msg/Transform`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    /// Translation.
    pub translation: Vector3,
    /// Rotation.
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/Twist`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// Linear.
    pub linear: Vector3,
    /// Angular.
    pub angular: Vector3,
}

/// `trajectory_msgs/msg/MultiDOFJointTrajectoryPoint`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MultiDofJointTrajectoryPoint {
    /// Transforms.
    pub transforms: Vec<Transform>,
    /// Velocities.
    pub velocities: Vec<Twist>,
    /// Accelerations.
    pub accelerations: Vec<Twist>,
    /// When.
    pub time_from_start: RosDuration,
}

/// `trajectory_msgs/msg/MultiDOFJointTrajectory`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MultiDofJointTrajectory {
    /// Header.
    pub header: Header,
    /// Joint names.
    pub joint_names: Vec<String>,
    /// Points.
    pub points: Vec<MultiDofJointTrajectoryPoint>,
}

/// `control_msgs/msg/JointTolerance`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointTolerance {
    /// Joint.
    pub name: String,
    /// Position tolerance (0: the controller's default, −1: none).
    pub position: f64,
    /// Velocity tolerance.
    pub velocity: f64,
    /// Acceleration tolerance.
    pub acceleration: f64,
}

/// `control_msgs/msg/JointComponentTolerance`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointComponentTolerance {
    /// Joint.
    pub joint_name: String,
    /// `X_AXIS` 1 … `ROTATION` 5.
    pub component: u16,
    /// Position tolerance.
    pub position: f64,
    /// Velocity tolerance.
    pub velocity: f64,
    /// Acceleration tolerance.
    pub acceleration: f64,
}

/// `control_msgs/action/FollowJointTrajectory` goal (the same in humble, jazzy and rolling).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FollowJointTrajectoryGoal {
    /// The joint trajectory.
    pub trajectory: JointTrajectory,
    /// Multi-DOF joints (unused: empty).
    pub multi_dof_trajectory: MultiDofJointTrajectory,
    /// Path tolerances (empty: the controller's).
    pub path_tolerance: Vec<JointTolerance>,
    /// Multi-DOF path tolerances.
    pub component_path_tolerance: Vec<JointComponentTolerance>,
    /// Goal tolerances (empty: the controller's).
    pub goal_tolerance: Vec<JointTolerance>,
    /// Multi-DOF goal tolerances.
    pub component_goal_tolerance: Vec<JointComponentTolerance>,
    /// How late the goal may be reached.
    pub goal_time_tolerance: RosDuration,
}

/// `control_msgs/action/FollowJointTrajectory` result.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FollowJointTrajectoryResult {
    /// 0 `SUCCESSFUL`, −1 `INVALID_GOAL`, −2 `INVALID_JOINTS`, −3 `OLD_HEADER_TIMESTAMP`,
    /// −4 `PATH_TOLERANCE_VIOLATED`, −5 `GOAL_TOLERANCE_VIOLATED`.
    pub error_code: i32,
    /// Human-readable cause.
    pub error_string: String,
}

impl FollowJointTrajectoryResult {
    /// The error code's name.
    pub fn code_name(code: i32) -> &'static str {
        match code {
            0 => "SUCCESSFUL",
            -1 => "INVALID_GOAL",
            -2 => "INVALID_JOINTS",
            -3 => "OLD_HEADER_TIMESTAMP",
            -4 => "PATH_TOLERANCE_VIOLATED",
            -5 => "GOAL_TOLERANCE_VIOLATED",
            _ => "unknown error code",
        }
    }
}

/// `control_msgs/action/FollowJointTrajectory` feedback as humble and jazzy define it
/// (control_msgs 4.x and 5.x).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FollowJointTrajectoryFeedbackHumble {
    /// Header.
    pub header: Header,
    /// Joint names.
    pub joint_names: Vec<String>,
    /// Desired state.
    pub desired: JointTrajectoryPoint,
    /// Measured state.
    pub actual: JointTrajectoryPoint,
    /// Desired − actual.
    pub error: JointTrajectoryPoint,
    /// Multi-DOF joint names.
    pub multi_dof_joint_names: Vec<String>,
    /// Multi-DOF desired.
    pub multi_dof_desired: MultiDofJointTrajectoryPoint,
    /// Multi-DOF actual.
    pub multi_dof_actual: MultiDofJointTrajectoryPoint,
    /// Multi-DOF error.
    pub multi_dof_error: MultiDofJointTrajectoryPoint,
}

/// `control_msgs/action/FollowJointTrajectory` feedback as rolling defines it (control_msgs
/// 6.x): an `int32 index` after `error` and an `int32 multi_dof_index` at the end.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FollowJointTrajectoryFeedbackRolling {
    /// Header.
    pub header: Header,
    /// Joint names.
    pub joint_names: Vec<String>,
    /// Desired state.
    pub desired: JointTrajectoryPoint,
    /// Measured state.
    pub actual: JointTrajectoryPoint,
    /// Desired − actual.
    pub error: JointTrajectoryPoint,
    /// Index of the trajectory point being executed.
    pub index: i32,
    /// Multi-DOF joint names.
    pub multi_dof_joint_names: Vec<String>,
    /// Multi-DOF desired.
    pub multi_dof_desired: MultiDofJointTrajectoryPoint,
    /// Multi-DOF actual.
    pub multi_dof_actual: MultiDofJointTrajectoryPoint,
    /// Multi-DOF error.
    pub multi_dof_error: MultiDofJointTrajectoryPoint,
    /// Index of the multi-DOF point being executed.
    pub multi_dof_index: i32,
}

/// What the driver reads from a feedback message, whatever the distribution.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Feedback {
    /// Joint names.
    pub joint_names: Vec<String>,
    /// Measured positions.
    pub actual: Vec<f64>,
    /// Desired − actual.
    pub error: Vec<f64>,
}

/// `unique_identifier_msgs/msg/UUID`: a goal id.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct GoalId {
    /// 16 random bytes.
    pub uuid: [u8; 16],
}

/// `FollowJointTrajectory_SendGoal_Request`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SendGoalRequest {
    /// The new goal's id (chosen by the client).
    pub goal_id: GoalId,
    /// The goal.
    pub goal: FollowJointTrajectoryGoal,
}

/// `FollowJointTrajectory_SendGoal_Response`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SendGoalResponse {
    /// Whether the server took the goal.
    pub accepted: bool,
    /// When.
    pub stamp: Time,
}

/// `FollowJointTrajectory_GetResult_Request`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GetResultRequest {
    /// The goal.
    pub goal_id: GoalId,
}

/// `FollowJointTrajectory_GetResult_Response`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GetResultResponse {
    /// `action_msgs/GoalStatus` code ([`goal_status`]).
    pub status: i8,
    /// The result.
    pub result: FollowJointTrajectoryResult,
}

/// `action_msgs/msg/GoalInfo`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GoalInfo {
    /// The goal (all zero in a cancel request: every goal).
    pub goal_id: GoalId,
    /// When it was accepted (in a cancel request: goals accepted at or before it).
    pub stamp: Time,
}

/// `action_msgs/srv/CancelGoal_Request`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CancelGoalRequest {
    /// Which goal(s).
    pub goal_info: GoalInfo,
}

/// `action_msgs/srv/CancelGoal_Response`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CancelGoalResponse {
    /// 0 none, 1 rejected, 2 unknown goal, 3 goal terminated.
    pub return_code: i8,
    /// The goals now cancelling.
    pub goals_canceling: Vec<GoalInfo>,
}

/// `action_msgs/msg/GoalStatus`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GoalStatus {
    /// The goal.
    pub goal_info: GoalInfo,
    /// Its status ([`goal_status`]).
    pub status: i8,
}

/// `action_msgs/msg/GoalStatusArray` (the action's `status` topic).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GoalStatusArray {
    /// Every known goal.
    pub status_list: Vec<GoalStatus>,
}

/// `FollowJointTrajectory_FeedbackMessage` with the distribution's feedback type.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FeedbackMessage<F> {
    /// The goal.
    pub goal_id: GoalId,
    /// The feedback.
    pub feedback: F,
}

/// `action_msgs/msg/GoalStatus` codes.
pub mod goal_status {
    /// Unknown.
    pub const UNKNOWN: i8 = 0;
    /// Accepted, not yet executing.
    pub const ACCEPTED: i8 = 1;
    /// Executing.
    pub const EXECUTING: i8 = 2;
    /// Cancel requested.
    pub const CANCELING: i8 = 3;
    /// Reached.
    pub const SUCCEEDED: i8 = 4;
    /// Cancelled.
    pub const CANCELED: i8 = 5;
    /// Aborted by the server.
    pub const ABORTED: i8 = 6;

    /// The code's name.
    pub fn name(status: i8) -> &'static str {
        match status {
            UNKNOWN => "UNKNOWN",
            ACCEPTED => "ACCEPTED",
            EXECUTING => "EXECUTING",
            CANCELING => "CANCELING",
            SUCCEEDED => "SUCCEEDED",
            CANCELED => "CANCELED",
            ABORTED => "ABORTED",
            _ => "invalid status",
        }
    }
}

/// Encodes a feedback message in the distribution's layout.
pub fn encode_feedback(
    distribution: RosDistribution,
    goal_id: GoalId,
    feedback: &FollowJointTrajectoryFeedbackRolling,
) -> Result<Vec<u8>, CdrError> {
    match distribution {
        RosDistribution::Humble | RosDistribution::Jazzy => encode(&FeedbackMessage {
            goal_id,
            feedback: FollowJointTrajectoryFeedbackHumble {
                header: feedback.header.clone(),
                joint_names: feedback.joint_names.clone(),
                desired: feedback.desired.clone(),
                actual: feedback.actual.clone(),
                error: feedback.error.clone(),
                multi_dof_joint_names: feedback.multi_dof_joint_names.clone(),
                multi_dof_desired: feedback.multi_dof_desired.clone(),
                multi_dof_actual: feedback.multi_dof_actual.clone(),
                multi_dof_error: feedback.multi_dof_error.clone(),
            },
        }),
        RosDistribution::Rolling => encode(&FeedbackMessage {
            goal_id,
            feedback: feedback.clone(),
        }),
    }
}

/// Decodes a feedback message in the distribution's layout.
pub fn decode_feedback(
    distribution: RosDistribution,
    bytes: &[u8],
) -> Result<(GoalId, Feedback), CdrError> {
    Ok(match distribution {
        RosDistribution::Humble | RosDistribution::Jazzy => {
            let m: FeedbackMessage<FollowJointTrajectoryFeedbackHumble> = decode(bytes)?;
            (
                m.goal_id,
                Feedback {
                    joint_names: m.feedback.joint_names,
                    actual: m.feedback.actual.positions,
                    error: m.feedback.error.positions,
                },
            )
        }
        RosDistribution::Rolling => {
            let m: FeedbackMessage<FollowJointTrajectoryFeedbackRolling> = decode(bytes)?;
            (
                m.goal_id,
                Feedback {
                    joint_names: m.feedback.joint_names,
                    actual: m.feedback.actual.positions,
                    error: m.feedback.error.positions,
                },
            )
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_joint_state_has_the_documented_layout() {
        let m = JointState {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "a".into(),
            },
            name: vec!["j".into()],
            position: vec![0.5],
            velocity: vec![],
            effort: vec![],
        };
        let bytes = encode(&m).expect("encodes");
        let mut want = vec![0, 1, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0];
        want.extend([2, 0, 0, 0, b'a', 0, 0, 0]); // "a" + NUL, padded to 4
        want.extend([1, 0, 0, 0, 2, 0, 0, 0, b'j', 0, 0, 0]); // one name
        want.extend([1, 0, 0, 0]); // one position, already 8-aligned (body offset 32)
        want.extend(0.5f64.to_le_bytes());
        want.extend([0, 0, 0, 0, 0, 0, 0, 0]); // two empty sequences
        assert_eq!(bytes, want);
        assert_eq!(decode::<JointState>(&bytes).expect("decodes"), m);
    }

    #[test]
    fn bad_payloads_are_errors_not_panics() {
        assert!(matches!(
            decode::<Time>(&[0, 1]),
            Err(CdrError::TooShort(2))
        ));
        assert!(matches!(
            decode::<Time>(&[0, 7, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]),
            Err(CdrError::Encapsulation(_))
        ));
        let mut long = encode(&Time { sec: 3, nanosec: 4 }).expect("encodes");
        long.extend([0; 4]);
        assert!(matches!(decode::<Time>(&long), Err(CdrError::Trailing(4))));
        long.truncate(long.len() - 1);
        assert!(decode::<Time>(&long).is_ok(), "3 bytes of DDS padding");
        // A sequence count far beyond the bytes.
        let huge = [0, 1, 0, 0, 0xff, 0xff, 0xff, 0x7f];
        assert!(decode::<Vec<f64>>(&huge).is_err());
        for cut in 0..20 {
            let bytes = encode(&JointState {
                name: vec!["shoulder".into()],
                position: vec![1.0],
                ..JointState::default()
            })
            .expect("encodes");
            let _ = decode::<JointState>(&bytes[..cut.min(bytes.len())]);
        }
        // A big-endian payload reads the same.
        let be = [0, 0, 0, 0, 0, 0, 0, 3, 0, 0, 0, 4];
        assert_eq!(
            decode::<Time>(&be).expect("big endian"),
            Time { sec: 3, nanosec: 4 }
        );
    }

    #[test]
    fn the_feedback_layouts_differ_by_distribution() {
        let f = FollowJointTrajectoryFeedbackRolling {
            joint_names: vec!["a".into()],
            index: 7,
            multi_dof_index: 9,
            ..Default::default()
        };
        let id = GoalId { uuid: [3; 16] };
        let humble = encode_feedback(RosDistribution::Humble, id, &f).expect("encodes");
        let rolling = encode_feedback(RosDistribution::Rolling, id, &f).expect("encodes");
        assert_eq!(rolling.len(), humble.len() + 8);
        assert_eq!(
            encode_feedback(RosDistribution::Jazzy, id, &f).expect("encodes"),
            humble
        );
        let (gid, fb) = decode_feedback(RosDistribution::Rolling, &rolling).expect("decodes");
        assert_eq!((gid, fb.joint_names), (id, vec!["a".to_string()]));
        // Read with the wrong distribution's layout, the message does not decode cleanly.
        assert!(decode_feedback(RosDistribution::Humble, &rolling).is_err());
    }
}
