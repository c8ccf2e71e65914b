//! The CDR bytes of every ROS 2 message the driver speaks, checked byte for byte against the
//! Python package `rosbags` (an independent serialiser with the ROS 2 message definitions),
//! for every supported distribution, on fixed and random values: rosbags' bytes must equal
//! ours, rosbags must decode ours, and we must decode rosbags' back to the value.
//! `scripts/setup.sh` installs rosbags; without it this test fails and says so.

use std::process::Command;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robot_agent::ros2::msgs::*;
use robot_agent::ros2::RosDistribution;
use serde::de::DeserializeOwned;
use serde::Serialize;

const A: &str = "control_msgs/action/FollowJointTrajectory";

/// Decodes bytes and says whether they are the case's value.
type Check = Box<dyn Fn(&[u8]) -> Result<bool, CdrError>>;

struct Case {
    distribution: &'static str,
    typename: String,
    value: serde_json::Value,
    ours: Vec<u8>,
    check: Check,
}

fn case<T>(distribution: &'static str, typename: &str, value: T) -> Case
where
    T: Serialize + DeserializeOwned + PartialEq + 'static,
{
    let ours = encode(&value).expect("encodes");
    Case {
        distribution,
        typename: typename.to_string(),
        value: serde_json::to_value(&value).expect("json"),
        ours,
        check: Box::new(move |bytes| Ok(decode::<T>(bytes)? == value)),
    }
}

fn name(distribution: RosDistribution) -> &'static str {
    match distribution {
        RosDistribution::Humble => "humble",
        RosDistribution::Jazzy => "jazzy",
        RosDistribution::Rolling => "rolling",
    }
}

fn s(rng: &mut ChaCha8Rng) -> String {
    let n = rng.random_range(0..12);
    (0..n)
        .map(|_| char::from(rng.random_range(b'a'..=b'z')))
        .collect()
}

fn f(rng: &mut ChaCha8Rng) -> f64 {
    rng.random_range(-1e3..1e3)
}

fn fs(rng: &mut ChaCha8Rng, max: usize) -> Vec<f64> {
    let n = rng.random_range(0..=max);
    (0..n).map(|_| f(rng)).collect()
}

fn time(rng: &mut ChaCha8Rng) -> Time {
    Time {
        sec: rng.random(),
        nanosec: rng.random_range(0..1_000_000_000),
    }
}

fn duration(rng: &mut ChaCha8Rng) -> RosDuration {
    let Time { sec, nanosec } = time(rng);
    RosDuration { sec, nanosec }
}

fn header(rng: &mut ChaCha8Rng) -> Header {
    Header {
        stamp: time(rng),
        frame_id: s(rng),
    }
}

fn point(rng: &mut ChaCha8Rng) -> JointTrajectoryPoint {
    JointTrajectoryPoint {
        positions: fs(rng, 7),
        velocities: fs(rng, 7),
        accelerations: fs(rng, 3),
        effort: fs(rng, 2),
        time_from_start: duration(rng),
    }
}

fn v3(rng: &mut ChaCha8Rng) -> Vector3 {
    Vector3 {
        x: f(rng),
        y: f(rng),
        z: f(rng),
    }
}

fn md_point(rng: &mut ChaCha8Rng) -> MultiDofJointTrajectoryPoint {
    let n = rng.random_range(0..3);
    MultiDofJointTrajectoryPoint {
        transforms: (0..n)
            .map(|_| Transform {
                translation: v3(rng),
                rotation: Quaternion {
                    x: f(rng),
                    y: f(rng),
                    z: f(rng),
                    w: f(rng),
                },
            })
            .collect(),
        velocities: (0..n)
            .map(|_| Twist {
                linear: v3(rng),
                angular: v3(rng),
            })
            .collect(),
        accelerations: Vec::new(),
        time_from_start: duration(rng),
    }
}

fn names(rng: &mut ChaCha8Rng, max: usize) -> Vec<String> {
    let n = rng.random_range(0..=max);
    (0..n).map(|_| s(rng)).collect()
}

fn tolerances(rng: &mut ChaCha8Rng) -> Vec<JointTolerance> {
    let n = rng.random_range(0..3);
    (0..n)
        .map(|_| JointTolerance {
            name: s(rng),
            position: f(rng),
            velocity: f(rng),
            acceleration: f(rng),
        })
        .collect()
}

fn component_tolerances(rng: &mut ChaCha8Rng) -> Vec<JointComponentTolerance> {
    let n = rng.random_range(0..3);
    (0..n)
        .map(|_| JointComponentTolerance {
            joint_name: s(rng),
            component: rng.random_range(1..=5),
            position: f(rng),
            velocity: f(rng),
            acceleration: f(rng),
        })
        .collect()
}

fn goal(rng: &mut ChaCha8Rng) -> FollowJointTrajectoryGoal {
    let n = rng.random_range(0..4);
    let m = rng.random_range(0..2);
    FollowJointTrajectoryGoal {
        trajectory: JointTrajectory {
            header: header(rng),
            joint_names: names(rng, 6),
            points: (0..n).map(|_| point(rng)).collect(),
        },
        multi_dof_trajectory: MultiDofJointTrajectory {
            header: header(rng),
            joint_names: names(rng, 2),
            points: (0..m).map(|_| md_point(rng)).collect(),
        },
        path_tolerance: tolerances(rng),
        component_path_tolerance: component_tolerances(rng),
        goal_tolerance: tolerances(rng),
        component_goal_tolerance: component_tolerances(rng),
        goal_time_tolerance: duration(rng),
    }
}

fn goal_id(rng: &mut ChaCha8Rng) -> GoalId {
    let mut id = GoalId::default();
    rng.fill(&mut id.uuid);
    id
}

fn goal_info(rng: &mut ChaCha8Rng) -> GoalInfo {
    GoalInfo {
        goal_id: goal_id(rng),
        stamp: time(rng),
    }
}

fn feedback(rng: &mut ChaCha8Rng) -> FollowJointTrajectoryFeedbackRolling {
    FollowJointTrajectoryFeedbackRolling {
        header: header(rng),
        joint_names: names(rng, 6),
        desired: point(rng),
        actual: point(rng),
        error: point(rng),
        index: rng.random(),
        multi_dof_joint_names: names(rng, 2),
        multi_dof_desired: md_point(rng),
        multi_dof_actual: md_point(rng),
        multi_dof_error: md_point(rng),
        multi_dof_index: rng.random(),
    }
}

fn humble_feedback(
    f: &FollowJointTrajectoryFeedbackRolling,
) -> FollowJointTrajectoryFeedbackHumble {
    FollowJointTrajectoryFeedbackHumble {
        header: f.header.clone(),
        joint_names: f.joint_names.clone(),
        desired: f.desired.clone(),
        actual: f.actual.clone(),
        error: f.error.clone(),
        multi_dof_joint_names: f.multi_dof_joint_names.clone(),
        multi_dof_desired: f.multi_dof_desired.clone(),
        multi_dof_actual: f.multi_dof_actual.clone(),
        multi_dof_error: f.multi_dof_error.clone(),
    }
}

fn image(rng: &mut ChaCha8Rng) -> Image {
    let (w, h) = (rng.random_range(1..6u32), rng.random_range(1..5u32));
    let encoding = ["rgb8", "bgr8", "rgba8", "bgra8", "mono8"][rng.random_range(0..5)];
    let channels = match encoding {
        "mono8" => 1,
        "rgba8" | "bgra8" => 4,
        _ => 3,
    };
    let step = w * channels + rng.random_range(0..3);
    Image {
        header: header(rng),
        height: h,
        width: w,
        encoding: encoding.into(),
        is_bigendian: rng.random_range(0..2),
        step,
        data: (0..step * h).map(|_| rng.random()).collect(),
    }
}

fn camera_info(rng: &mut ChaCha8Rng) -> CameraInfo {
    let mut m = [0.0; 12];
    m.iter_mut().for_each(|x| *x = f(rng));
    let mut k = [0.0; 9];
    k.copy_from_slice(&m[..9]);
    CameraInfo {
        header: header(rng),
        height: rng.random(),
        width: rng.random(),
        distortion_model: "plumb_bob".into(),
        d: fs(rng, 5),
        k,
        r: k.map(|x| -x),
        p: m,
        binning_x: rng.random_range(0..3),
        binning_y: rng.random_range(0..3),
        roi: RegionOfInterest {
            x_offset: rng.random(),
            y_offset: rng.random(),
            height: rng.random(),
            width: rng.random(),
            do_rectify: rng.random(),
        },
    }
}

/// Every message type on fixed (defaults, a typical goal) and random values.
fn cases() -> Vec<Case> {
    let mut out = Vec::new();
    for distribution in [
        RosDistribution::Humble,
        RosDistribution::Jazzy,
        RosDistribution::Rolling,
    ] {
        let d = name(distribution);
        let mut rng = ChaCha8Rng::seed_from_u64(15);
        // Fixed values: all defaults, and a typical UR goal.
        out.push(case(d, "sensor_msgs/msg/JointState", JointState::default()));
        out.push(case(
            d,
            &format!("{A}_SendGoal_Request"),
            SendGoalRequest {
                goal_id: GoalId { uuid: [7; 16] },
                goal: FollowJointTrajectoryGoal {
                    trajectory: JointTrajectory {
                        header: Header::default(),
                        joint_names: vec!["shoulder_pan_joint".into(), "elbow_joint".into()],
                        points: vec![JointTrajectoryPoint {
                            positions: vec![0.1, -1.2],
                            velocities: vec![0.0, 0.0],
                            time_from_start: RosDuration {
                                sec: 2,
                                nanosec: 500_000_000,
                            },
                            ..JointTrajectoryPoint::default()
                        }],
                    },
                    goal_time_tolerance: RosDuration {
                        sec: 0,
                        nanosec: 500_000_000,
                    },
                    ..FollowJointTrajectoryGoal::default()
                },
            },
        ));
        for _ in 0..8 {
            out.push(case(
                d,
                "sensor_msgs/msg/JointState",
                JointState {
                    header: header(&mut rng),
                    name: names(&mut rng, 7),
                    position: fs(&mut rng, 7),
                    velocity: fs(&mut rng, 7),
                    effort: fs(&mut rng, 7),
                },
            ));
            out.push(case(d, "sensor_msgs/msg/Image", image(&mut rng)));
            out.push(case(d, "sensor_msgs/msg/CameraInfo", camera_info(&mut rng)));
            out.push(case(
                d,
                &format!("{A}_SendGoal_Request"),
                SendGoalRequest {
                    goal_id: goal_id(&mut rng),
                    goal: goal(&mut rng),
                },
            ));
            out.push(case(
                d,
                &format!("{A}_SendGoal_Response"),
                SendGoalResponse {
                    accepted: rng.random(),
                    stamp: time(&mut rng),
                },
            ));
            out.push(case(
                d,
                &format!("{A}_GetResult_Request"),
                GetResultRequest {
                    goal_id: goal_id(&mut rng),
                },
            ));
            out.push(case(
                d,
                &format!("{A}_GetResult_Response"),
                GetResultResponse {
                    status: rng.random_range(0..7),
                    result: FollowJointTrajectoryResult {
                        error_code: rng.random_range(-5..=0),
                        error_string: s(&mut rng),
                    },
                },
            ));
            let fb = feedback(&mut rng);
            let id = goal_id(&mut rng);
            let mut c = match distribution {
                RosDistribution::Rolling => case(
                    d,
                    &format!("{A}_FeedbackMessage"),
                    FeedbackMessage {
                        goal_id: id,
                        feedback: fb.clone(),
                    },
                ),
                _ => case(
                    d,
                    &format!("{A}_FeedbackMessage"),
                    FeedbackMessage {
                        goal_id: id,
                        feedback: humble_feedback(&fb),
                    },
                ),
            };
            // The driver's per-distribution encoder gives the same bytes.
            c.ours = encode_feedback(distribution, id, &fb).expect("encodes");
            out.push(c);
            out.push(case(
                d,
                "action_msgs/srv/CancelGoal_Request",
                CancelGoalRequest {
                    goal_info: goal_info(&mut rng),
                },
            ));
            let n = rng.random_range(0..3);
            out.push(case(
                d,
                "action_msgs/srv/CancelGoal_Response",
                CancelGoalResponse {
                    return_code: rng.random_range(0..4),
                    goals_canceling: (0..n).map(|_| goal_info(&mut rng)).collect(),
                },
            ));
            let n = rng.random_range(0..3);
            out.push(case(
                d,
                "action_msgs/msg/GoalStatusArray",
                GoalStatusArray {
                    status_list: (0..n)
                        .map(|_| GoalStatus {
                            goal_info: goal_info(&mut rng),
                            status: rng.random_range(0..7),
                        })
                        .collect(),
                },
            ));
        }
    }
    out
}

#[derive(serde::Deserialize)]
struct Verdict {
    ok: bool,
    theirs: String,
    error: String,
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len() / 2)
        .map(|i| u8::from_str_radix(&s[2 * i..2 * i + 2], 16).expect("hex"))
        .collect()
}

/// Runs rosbags on the cases; one verdict per case.
fn rosbags(cases: &[(&str, &str, &serde_json::Value, &[u8])]) -> Vec<Verdict> {
    let has = Command::new("python3")
        .args(["-c", "import rosbags"])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        has,
        "the Python package rosbags is missing: `source scripts/setup.sh` installs it"
    );
    let dir = tempfile::tempdir().expect("tempdir");
    let input = dir.path().join("cases.json");
    let output = dir.path().join("verdicts.json");
    let list: Vec<serde_json::Value> = cases
        .iter()
        .map(|(d, t, v, b)| {
            serde_json::json!({"distribution": d, "type": t, "value": v, "hex": hex(b)})
        })
        .collect();
    std::fs::write(&input, serde_json::to_vec(&list).expect("json")).expect("write");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/cdr_rosbags.py");
    let run = Command::new("python3")
        .arg(script)
        .arg(&input)
        .arg(&output)
        .output()
        .expect("python3 runs");
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    serde_json::from_slice(&std::fs::read(&output).expect("verdicts")).expect("verdict json")
}

#[test]
fn every_message_matches_rosbags_byte_for_byte() {
    let cases = cases();
    let input: Vec<_> = cases
        .iter()
        .map(|c| {
            (
                c.distribution,
                c.typename.as_str(),
                &c.value,
                c.ours.as_slice(),
            )
        })
        .collect();
    let verdicts = rosbags(&input);
    assert_eq!(verdicts.len(), cases.len());
    for (c, v) in cases.iter().zip(&verdicts) {
        assert!(
            v.ok,
            "{} {}: {}\n ours   {}\n theirs {}",
            c.distribution,
            c.typename,
            v.error,
            hex(&c.ours),
            v.theirs
        );
        assert!(
            (c.check)(&unhex(&v.theirs)).expect("decodes rosbags' bytes"),
            "{} {}: rosbags' bytes decode to another value",
            c.distribution,
            c.typename
        );
    }
    eprintln!("{} messages match rosbags", cases.len());
}

#[test]
fn a_wrong_layout_is_caught() {
    // Humble's feedback bytes checked as rolling's (two more fields): rosbags must disagree,
    // so the comparison above can fail.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let fb = feedback(&mut rng);
    let id = goal_id(&mut rng);
    let humble = encode_feedback(RosDistribution::Humble, id, &fb).expect("encodes");
    let value = serde_json::to_value(FeedbackMessage {
        goal_id: id,
        feedback: fb,
    })
    .expect("json");
    let typename = format!("{A}_FeedbackMessage");
    let verdicts = rosbags(&[("rolling", typename.as_str(), &value, humble.as_slice())]);
    assert!(!verdicts[0].ok, "a humble feedback passed as rolling's");
}
