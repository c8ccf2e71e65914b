//! A stand-in ROS 2 arm with its camera, answering on exactly the Zenoh keys that
//! `zenoh-bridge-ros2dds` gives a real one (`robot_agent::ros2`): the simulated arm executes
//! the `FollowJointTrajectory` goals of the `send_goal` / `get_result` / `cancel_goal`
//! queryables (publishing `feedback` and `status`), and `joint_states`, the image (`bgr8`), its
//! `camera_info` and a `mono8` mask topic are published as a ROS 2 arm would. Payloads are CDR
//! (`robot_agent::ros2::msgs`, checked against rosbags). The session runs in router mode and
//! listens like the bridge does.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use robot_agent::motion::Trajectory;
use robot_agent::ros2::msgs::{self, *};
use robot_agent::ros2::Ros2Config;
use robot_agent::Robot;
use sim_agent::sim_arm::SimArm;
use zenoh::Wait;

/// What the stand-in did (for assertions).
#[derive(Clone, Debug, Default)]
pub struct StandInLog {
    /// Goals accepted.
    pub goals: usize,
    /// Goals refused (unknown joints, unsafe trajectory).
    pub refused: usize,
    /// Cancel requests.
    pub cancels: usize,
}

struct State {
    arm: SimArm,
    /// Goal id → its result, once finished.
    results: HashMap<[u8; 16], GetResultResponse>,
    /// Goals cancelled.
    cancelled: Vec<[u8; 16]>,
    log: StandInLog,
}

/// The running stand-in; stops on drop.
pub struct Ros2StandIn {
    session: zenoh::Session,
    stop: Arc<AtomicBool>,
    state: Arc<(Mutex<State>, Condvar)>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

fn now() -> Time {
    Time::now()
}

fn header() -> Header {
    Header {
        stamp: now(),
        frame_id: String::new(),
    }
}

impl Ros2StandIn {
    /// Starts it listening on `listen`, with `arm` and the topics and controller of `config`.
    pub fn start(listen: &str, config: &Ros2Config, arm: SimArm) -> Ros2StandIn {
        let mut z = zenoh::Config::default();
        for (k, v) in [
            ("mode", "\"router\"".to_string()),
            (
                "listen/endpoints",
                serde_json::to_string(&[listen]).expect("json"),
            ),
            ("scouting/multicast/enabled", "false".to_string()),
        ] {
            z.insert_json5(k, &v).expect("zenoh config");
        }
        let session = zenoh::open(z).wait().expect("stand-in session");
        let stop = Arc::new(AtomicBool::new(false));
        let state = Arc::new((
            Mutex::new(State {
                arm,
                results: HashMap::new(),
                cancelled: Vec::new(),
                log: StandInLog::default(),
            }),
            Condvar::new(),
        ));
        let threads = vec![
            Self::serve_actions(&session, config, &state, &stop),
            Self::publish_joint_states(&session, config, &state, &stop),
            Self::publish_camera(&session, config, &state, &stop),
        ];
        Ros2StandIn {
            session,
            stop,
            state,
            threads,
        }
    }

    /// What it did so far.
    pub fn log(&self) -> StandInLog {
        self.state
            .0
            .lock()
            .map(|s| s.log.clone())
            .unwrap_or_default()
    }

    fn serve_actions(
        session: &zenoh::Session,
        config: &Ros2Config,
        state: &Arc<(Mutex<State>, Condvar)>,
        stop: &Arc<AtomicBool>,
    ) -> std::thread::JoinHandle<()> {
        let queryable = session
            .declare_queryable(format!("{}/**", config.key(&config.controller)))
            .wait()
            .expect("action queryables");
        let feedback = session
            .declare_publisher(config.action_key("feedback"))
            .wait()
            .expect("feedback publisher");
        let status = session
            .declare_publisher(config.action_key("status"))
            .wait()
            .expect("status publisher");
        let (state, stop, config) = (state.clone(), stop.clone(), config.clone());
        std::thread::spawn(move || {
            let part = |key: &str| key.rsplit('/').next().unwrap_or("").to_string();
            while !stop.load(Ordering::SeqCst) {
                let Ok(Some(query)) = queryable.recv_timeout(Duration::from_millis(50)) else {
                    continue;
                };
                let key = query.key_expr().to_string();
                let payload = query
                    .payload()
                    .map(|p| p.to_bytes().to_vec())
                    .unwrap_or_default();
                match part(&key).as_str() {
                    "send_goal" => {
                        let reply = match msgs::decode::<SendGoalRequest>(&payload) {
                            Ok(request) => {
                                let accepted = Self::execute(&state, &config, &request);
                                let info = GoalInfo {
                                    goal_id: request.goal_id,
                                    stamp: now(),
                                };
                                let goal_status = if accepted {
                                    goal_status::SUCCEEDED
                                } else {
                                    goal_status::ABORTED
                                };
                                let fb = FollowJointTrajectoryFeedbackRolling {
                                    header: header(),
                                    joint_names: request.goal.trajectory.joint_names.clone(),
                                    ..Default::default()
                                };
                                if let Ok(bytes) =
                                    encode_feedback(config.distribution, request.goal_id, &fb)
                                {
                                    let _ = feedback.put(bytes).wait();
                                }
                                if let Ok(bytes) = msgs::encode(&GoalStatusArray {
                                    status_list: vec![GoalStatus {
                                        goal_info: info,
                                        status: goal_status,
                                    }],
                                }) {
                                    let _ = status.put(bytes).wait();
                                }
                                msgs::encode(&SendGoalResponse {
                                    accepted,
                                    stamp: now(),
                                })
                            }
                            Err(e) => {
                                eprintln!("stand-in: undecodable goal: {e}");
                                msgs::encode(&SendGoalResponse::default())
                            }
                        };
                        if let Ok(bytes) = reply {
                            let _ = query.reply(key, bytes).wait();
                        }
                    }
                    "get_result" => {
                        let Ok(request) = msgs::decode::<GetResultRequest>(&payload) else {
                            continue;
                        };
                        // Answered when the goal ends (here: at once, it ran in send_goal),
                        // from its own thread, as a long action would be.
                        let state = state.clone();
                        std::thread::spawn(move || {
                            let (lock, done) = &*state;
                            let Ok(mut guard) = lock.lock() else { return };
                            let id = request.goal_id.uuid;
                            while !guard.results.contains_key(&id) && !guard.cancelled.contains(&id)
                            {
                                match done.wait_timeout(guard, Duration::from_secs(1)) {
                                    Ok((g, _)) => guard = g,
                                    Err(_) => return,
                                }
                            }
                            let response =
                                guard
                                    .results
                                    .get(&id)
                                    .cloned()
                                    .unwrap_or(GetResultResponse {
                                        status: goal_status::CANCELED,
                                        result: FollowJointTrajectoryResult::default(),
                                    });
                            drop(guard);
                            if let Ok(bytes) = msgs::encode(&response) {
                                let _ = query.reply(key, bytes).wait();
                            }
                        });
                    }
                    "cancel_goal" => {
                        let Ok(request) = msgs::decode::<CancelGoalRequest>(&payload) else {
                            continue;
                        };
                        if let Ok(mut s) = state.0.lock() {
                            s.log.cancels += 1;
                            s.cancelled.push(request.goal_info.goal_id.uuid);
                        }
                        state.1.notify_all();
                        if let Ok(bytes) = msgs::encode(&CancelGoalResponse {
                            return_code: 0,
                            goals_canceling: vec![request.goal_info],
                        }) {
                            let _ = query.reply(key, bytes).wait();
                        }
                    }
                    _ => {}
                }
            }
        })
    }

    /// Runs a goal on the simulated arm (which refuses unsafe or off-start trajectories);
    /// whether the goal was accepted.
    fn execute(
        state: &Arc<(Mutex<State>, Condvar)>,
        config: &Ros2Config,
        request: &SendGoalRequest,
    ) -> bool {
        let (lock, done) = &**state;
        let Ok(mut s) = lock.lock() else {
            return false;
        };
        let trajectory = &request.goal.trajectory;
        // The controller's joints in the arm's order.
        let order: Option<Vec<usize>> = config
            .joint_names
            .iter()
            .map(|n| trajectory.joint_names.iter().position(|t| t == n))
            .collect();
        let Some(order) =
            order.filter(|_| trajectory.joint_names.len() == config.joint_names.len())
        else {
            s.log.refused += 1;
            return false;
        };
        let Ok(start) = s.arm.joints() else {
            return false;
        };
        let mut waypoints = vec![start];
        waypoints.extend(
            trajectory
                .points
                .iter()
                .map(|p| order.iter().map(|&i| p.positions[i]).collect::<Vec<f64>>()),
        );
        let chain = &s.arm.arm().chain;
        let v: Vec<f64> = chain.joints.iter().map(|j| j.max_velocity).collect();
        let a: Vec<f64> = chain.joints.iter().map(|j| j.max_acceleration).collect();
        let motion = Trajectory::rest_to_rest(waypoints, &v, &a);
        let result = match s.arm.execute(&motion) {
            Ok(()) => GetResultResponse {
                status: goal_status::SUCCEEDED,
                result: FollowJointTrajectoryResult::default(),
            },
            Err(e) => GetResultResponse {
                status: goal_status::ABORTED,
                result: FollowJointTrajectoryResult {
                    error_code: -4,
                    error_string: e.to_string(),
                },
            },
        };
        s.log.goals += 1;
        s.results.insert(request.goal_id.uuid, result);
        done.notify_all();
        true
    }

    fn publish_joint_states(
        session: &zenoh::Session,
        config: &Ros2Config,
        state: &Arc<(Mutex<State>, Condvar)>,
        stop: &Arc<AtomicBool>,
    ) -> std::thread::JoinHandle<()> {
        let publisher = session
            .declare_publisher(config.key(&config.joint_states_topic))
            .wait()
            .expect("joint state publisher");
        let (state, stop, config) = (state.clone(), stop.clone(), config.clone());
        std::thread::spawn(move || {
            while !stop.load(Ordering::SeqCst) {
                let joints = state.0.lock().ok().and_then(|s| s.arm.joints().ok());
                if let Some(q) = joints {
                    // As ur_robot_driver does: its own joint order (alphabetical here) and
                    // more joints than the arm's (a gripper).
                    let mut named: Vec<(String, f64)> =
                        config.joint_names.iter().cloned().zip(q).collect();
                    named.push(("gripper_finger_joint".into(), 0.02));
                    named.sort_by(|a, b| a.0.cmp(&b.0));
                    let m = JointState {
                        header: header(),
                        name: named.iter().map(|(n, _)| n.clone()).collect(),
                        position: named.iter().map(|(_, p)| *p).collect(),
                        velocity: vec![0.0; named.len()],
                        effort: Vec::new(),
                    };
                    if let Ok(bytes) = msgs::encode(&m) {
                        let _ = publisher.put(bytes).wait();
                    }
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        })
    }

    fn publish_camera(
        session: &zenoh::Session,
        config: &Ros2Config,
        state: &Arc<(Mutex<State>, Condvar)>,
        stop: &Arc<AtomicBool>,
    ) -> std::thread::JoinHandle<()> {
        let images = session
            .declare_publisher(config.key(&config.image_topic))
            .wait()
            .expect("image publisher");
        let infos = session
            .declare_publisher(config.key(&config.camera_info_topic))
            .wait()
            .expect("camera info publisher");
        let masks = config.mask_topic.as_ref().map(|t| {
            session
                .declare_publisher(config.key(t))
                .wait()
                .expect("mask publisher")
        });
        let (state, stop) = (state.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut last: Option<(Vec<f64>, protocol::RgbImage, protocol::Mask)> = None;
            while !stop.load(Ordering::SeqCst) {
                let frame = state.0.lock().ok().and_then(|mut s| {
                    let q = s.arm.joints().ok()?;
                    if last.as_ref().is_none_or(|(lq, _, _)| *lq != q) {
                        // A new pose: a new picture (the camera streams; rendering is slow).
                        let c = s.arm.capture().ok()?;
                        last = Some((
                            q,
                            c.image,
                            c.mask.unwrap_or_else(|| protocol::Mask::new(1, 1)),
                        ));
                    }
                    let intr = s.arm.camera().intrinsics;
                    Some(intr)
                });
                if let (Some(intr), Some((_, rgb, mask))) = (frame, &last) {
                    let h = header();
                    let bgr: Vec<u8> = rgb
                        .data
                        .chunks_exact(3)
                        .flat_map(|p| [p[2], p[1], p[0]])
                        .collect();
                    let image = Image {
                        header: h.clone(),
                        height: rgb.height,
                        width: rgb.width,
                        encoding: "bgr8".into(),
                        is_bigendian: 0,
                        step: rgb.width * 3,
                        data: bgr,
                    };
                    let info = CameraInfo {
                        header: h.clone(),
                        height: intr.height,
                        width: intr.width,
                        distortion_model: "plumb_bob".into(),
                        d: intr.distortion.coefficients().to_vec(),
                        k: [intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0],
                        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                        p: [
                            intr.fx, 0.0, intr.cx, 0.0, 0.0, intr.fy, intr.cy, 0.0, 0.0, 0.0, 1.0,
                            0.0,
                        ],
                        ..CameraInfo::default()
                    };
                    if let (Some(masks), Ok(bytes)) = (
                        &masks,
                        msgs::encode(&Image {
                            header: h,
                            height: mask.height,
                            width: mask.width,
                            encoding: "mono8".into(),
                            is_bigendian: 0,
                            step: mask.width,
                            data: mask.data.clone(),
                        }),
                    ) {
                        let _ = masks.put(bytes).wait();
                    }
                    for (p, m) in [
                        (&infos, msgs::encode(&info)),
                        (&images, msgs::encode(&image)),
                    ] {
                        if let Ok(bytes) = m {
                            let _ = p.put(bytes).wait();
                        }
                    }
                }
                std::thread::sleep(Duration::from_millis(30));
            }
        })
    }
}

impl Drop for Ros2StandIn {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        let _ = self.session.close().wait();
    }
}
