//! Collision-free point-to-point motion between two configurations, time-parameterised with
//! velocity and acceleration limits.
//!
//! Strategy, cheapest first:
//! 1. the straight joint-space segment;
//! 2. a detour that moves the camera along the line–arc–line path around the object's safety
//!    sphere (`protocol::local_path`), looking at the object, with IK at each waypoint;
//! 3. RRT-Connect in joint space (seeded, so runs repeat), then random shortcutting;
//! 4. straight to the home configuration and straight on from there.
//!
//! Resolution: a segment is checked at configurations so close that no point of the arm moves
//! more than `margin` between two checks (bounded by the arm's lever × the L1 joint step), with
//! clearance > `margin` required at each. Any configuration in between is then within
//! `margin / 2` of a checked one, so the whole segment is free (clearance > `margin / 2`).
//!
//! Timing: the checked polyline's corners are blended (each blend checked again, see
//! [`crate::timing`]) and the whole motion is timed time-optimally under the joints' velocity
//! and acceleration limits, at rest only at its two ends (the views, for the capture). A single
//! straight segment needs no cone program: its synchronised trapezoid is already the exact
//! optimum. When the cone program fails, or its grid makes it no faster than stopping at every
//! corner, the motion falls back to rest-to-rest trapezoids per segment (logged).

use nalgebra::{Isometry3, Point3};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::arm::{interpolate, joint_distance};
use crate::collision::CollisionChecker;
use crate::ik::IkOptions;
use crate::timing::{BlendedPath, PathTiming, SolveStats, TimingConfig};

mod trajectory;
pub use trajectory::Trajectory;

/// Motion planning options.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MotionConfig {
    /// Required clearance at checked configurations (m).
    pub margin: f64,
    /// Spacing of the Cartesian detour's waypoints along the arc (rad).
    pub arc_step: f64,
    /// The detour sphere's radius as a multiple of the safety sphere's.
    pub detour_inflation: f64,
    /// RRT-Connect extension step (rad, max-norm).
    pub rrt_step: f64,
    /// RRT-Connect iteration limit.
    pub rrt_iterations: usize,
    /// Shortcutting attempts after RRT-Connect.
    pub shortcut_attempts: usize,
    /// Seed of the sampler.
    pub seed: u64,
    /// Time-optimal timing of the path.
    #[serde(default)]
    pub timing: TimingConfig,
}

impl Default for MotionConfig {
    fn default() -> Self {
        Self {
            margin: 0.01,
            arc_step: 0.15,
            detour_inflation: 1.15,
            rrt_step: 0.25,
            rrt_iterations: 4000,
            shortcut_attempts: 150,
            seed: 11,
            timing: TimingConfig::default(),
        }
    }
}

/// How a motion was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionMethod {
    /// Straight in joint space.
    Direct,
    /// Through the Cartesian line–arc–line path around the object.
    CartesianDetour,
    /// RRT-Connect.
    RrtConnect,
    /// Straight to the home configuration and on from there.
    ViaHome,
}

/// Why no motion was found.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MotionError {
    /// The start configuration is not free.
    #[error("the start configuration is in collision or outside the limits")]
    StartInCollision,
    /// The goal configuration is not free.
    #[error("the goal configuration is in collision or outside the limits")]
    GoalInCollision,
    /// Wrong number of joint values.
    #[error("expected {expected} joint values, got {got}")]
    Dimension {
        /// The arm's joint count.
        expected: usize,
        /// What was given.
        got: usize,
    },
    /// No IK solution of the target pose is within limits and collision-free.
    #[error("the target pose has no collision-free IK solution")]
    Unreachable,
    /// Every strategy failed.
    #[error("no collision-free motion found (RRT-Connect gave up after {0} iterations)")]
    NotFound(usize),
}

/// How a motion was timed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MotionTiming {
    /// Timed by the cone program (else rest-to-rest trapezoids per segment).
    pub time_optimal: bool,
    /// The rest-to-rest trapezoid timing's duration of the same polyline (s), for comparison.
    pub rest_to_rest_s: f64,
    /// The cone program's figures, when it ran.
    pub solve: Option<SolveStats>,
    /// Corners blended / corners of the polyline.
    pub blended_corners: (usize, usize),
    /// Why the rest-to-rest timing was kept, when it was.
    pub fallback: Option<String>,
}

/// A planned motion with its figures.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Motion {
    /// The timed path.
    pub trajectory: Trajectory,
    /// How it was found.
    pub method: MotionMethod,
    /// Σ ‖Δq‖ over the segments (rad).
    pub joint_length: f64,
    /// Length of the camera's path in the world (m).
    pub cartesian_length: f64,
    /// Duration (s).
    pub duration: f64,
    /// How it was timed.
    pub timing: MotionTiming,
}

/// Plans motions for one arm in one environment.
pub struct MotionPlanner<'a> {
    checker: &'a CollisionChecker,
    config: MotionConfig,
    /// The object's safety sphere for the Cartesian detour (centre, radius).
    detour_sphere: Option<(Point3<f64>, f64)>,
}

impl<'a> MotionPlanner<'a> {
    /// A planner; `detour_sphere` enables the Cartesian line–arc–line detour.
    pub fn new(
        checker: &'a CollisionChecker,
        config: MotionConfig,
        detour_sphere: Option<(Point3<f64>, f64)>,
    ) -> Self {
        Self {
            checker,
            config,
            detour_sphere,
        }
    }

    /// Whether `q` is free with the planning margin.
    pub fn is_free(&self, q: &[f64]) -> bool {
        self.checker.is_free(q, self.config.margin)
    }

    /// Whether the straight segment `a → b` is free at the planning resolution.
    pub fn segment_free(&self, a: &[f64], b: &[f64]) -> bool {
        let l1: f64 = a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum();
        let lever = self.checker.arm().lever();
        let steps = ((l1 * lever / self.config.margin).ceil() as usize).max(1);
        (0..=steps).all(|k| {
            let s = k as f64 / steps as f64;
            let q = interpolate(a, b, s);
            self.is_free(&q)
        })
    }

    /// A collision-free motion from `from` to `to`.
    pub fn plan(&self, from: &[f64], to: &[f64]) -> Result<Motion, MotionError> {
        let n = self.checker.arm().dof();
        for q in [from, to] {
            if q.len() != n {
                return Err(MotionError::Dimension {
                    expected: n,
                    got: q.len(),
                });
            }
        }
        if !self.is_free(from) {
            return Err(MotionError::StartInCollision);
        }
        if !self.is_free(to) {
            return Err(MotionError::GoalInCollision);
        }
        if self.segment_free(from, to) {
            return Ok(self.finish(vec![from.to_vec(), to.to_vec()], MotionMethod::Direct));
        }
        if let Some(path) = self.cartesian_detour(from, to) {
            let path = self.shortcut(path);
            return Ok(self.finish(path, MotionMethod::CartesianDetour));
        }
        match self.rrt_connect(from, to) {
            Ok(path) => {
                let path = self.shortcut(path);
                Ok(self.finish(path, MotionMethod::RrtConnect))
            }
            Err(e) => {
                // Last resort: retract through the home configuration, a known-good hub.
                let home = &self.checker.arm().home;
                if self.is_free(home)
                    && self.segment_free(from, home)
                    && self.segment_free(home, to)
                {
                    let path = vec![from.to_vec(), home.clone(), to.to_vec()];
                    return Ok(self.finish(path, MotionMethod::ViaHome));
                }
                Err(e)
            }
        }
    }

    /// A motion from `from` to the camera pose `world_from_camera`: the IK solutions that are
    /// within limits and free, nearest `from` first (each joint in its representation nearest
    /// `from`), trying the next solution when no motion to one is found.
    pub fn plan_to_camera_pose(
        &self,
        from: &[f64],
        world_from_camera: &Isometry3<f64>,
    ) -> Result<(Vec<f64>, Motion), MotionError> {
        let arm = self.checker.arm();
        let mut solutions: Vec<Vec<f64>> = arm
            .ik_camera(world_from_camera, from, &IkOptions::default())
            .into_iter()
            .filter(|q| self.is_free(q))
            .collect();
        if solutions.is_empty() {
            return Err(MotionError::Unreachable);
        }
        solutions.sort_by(|a, b| joint_distance(a, from).total_cmp(&joint_distance(b, from)));
        let mut last = MotionError::Unreachable;
        for goal in solutions {
            match self.plan(from, &goal) {
                Ok(motion) => return Ok((goal, motion)),
                Err(e) => last = e,
            }
        }
        Err(last)
    }

    fn finish(&self, waypoints: Vec<Vec<f64>>, method: MotionMethod) -> Motion {
        let arm = self.checker.arm();
        let vmax: Vec<f64> = arm.chain.joints.iter().map(|j| j.max_velocity).collect();
        let amax: Vec<f64> = arm
            .chain
            .joints
            .iter()
            .map(|j| j.max_acceleration)
            .collect();
        let joint_length = waypoints
            .windows(2)
            .map(|w| joint_distance(&w[0], &w[1]))
            .sum();
        let mut cartesian_length = 0.0;
        for w in waypoints.windows(2) {
            let steps = 32;
            let mut prev = arm.camera_position(&w[0]);
            for k in 1..=steps {
                let s = k as f64 / steps as f64;
                let q = interpolate(&w[0], &w[1], s);
                let p = arm.camera_position(&q);
                cartesian_length += (p - prev).norm();
                prev = p;
            }
        }
        let (trajectory, timing) = self.time(waypoints, &vmax, &amax);
        let duration = trajectory.duration();
        Motion {
            trajectory,
            method,
            joint_length,
            cartesian_length,
            duration,
            timing,
        }
    }

    /// Times a checked polyline: blends its corners where the blends are free, then the cone
    /// program; rest-to-rest trapezoids when that fails or is no faster.
    fn time(
        &self,
        waypoints: Vec<Vec<f64>>,
        vmax: &[f64],
        amax: &[f64],
    ) -> (Trajectory, MotionTiming) {
        let rest = Trajectory::rest_to_rest(waypoints.clone(), vmax, amax);
        let distinct = BlendedPath::distinct(&waypoints);
        let corners = distinct.len().saturating_sub(2);
        let mut timing = MotionTiming {
            time_optimal: false,
            rest_to_rest_s: rest.duration(),
            solve: None,
            blended_corners: (0, corners),
            fallback: None,
        };
        if corners == 0 {
            // One straight segment (or none): the trapezoid is the exact time optimum.
            return (rest, timing);
        }
        let config = &self.config.timing;
        let max_step = self.config.margin / self.checker.arm().lever();
        let mut blends =
            BlendedPath::max_blends(&distinct, config.blend_fraction, config.max_blend);
        for (i, delta) in blends.iter_mut().enumerate() {
            let mut halvings = 0;
            while *delta > 0.0 {
                let samples = BlendedPath::blend_samples(&distinct, i + 1, *delta, max_step);
                if samples.iter().all(|q| self.is_free(q)) {
                    timing.blended_corners.0 += 1;
                    break;
                }
                halvings += 1;
                *delta = if halvings > config.blend_halvings {
                    0.0
                } else {
                    *delta / 2.0
                };
            }
        }
        let path = BlendedPath::new(&distinct, &blends);
        match PathTiming::solve(path, vmax, amax, config) {
            Ok((path_timing, stats)) => {
                timing.solve = Some(stats);
                if path_timing.duration() < rest.duration() {
                    timing.time_optimal = true;
                    (Trajectory::time_optimal(waypoints, path_timing), timing)
                } else {
                    let reason = format!(
                        "the cone program's {:.3} s is not below rest-to-rest {:.3} s",
                        path_timing.duration(),
                        rest.duration()
                    );
                    tracing::debug!("motion timing falls back: {reason}");
                    timing.fallback = Some(reason);
                    (rest, timing)
                }
            }
            Err(e) => {
                tracing::warn!("time-optimal timing failed, timing rest-to-rest: {e}");
                timing.fallback = Some(e.to_string());
                (rest, timing)
            }
        }
    }

    /// Camera along the line–arc–line path around the (inflated) safety sphere, looking at its
    /// centre; each waypoint's IK solution nearest the previous one.
    fn cartesian_detour(&self, from: &[f64], to: &[f64]) -> Option<Vec<Vec<f64>>> {
        let (center, radius) = self.detour_sphere?;
        let arm = self.checker.arm();
        let a = arm.camera_position(from);
        let b = arm.camera_position(to);
        let r = radius * self.config.detour_inflation;
        let points =
            protocol::local_path::local_path_points(&a, &b, &center, r, self.config.arc_step);
        let mut path = vec![from.to_vec()];
        let options = IkOptions::default();
        for p in points.iter().skip(1).take(points.len().saturating_sub(2)) {
            let pose: Isometry3<f64> = protocol::geometry::look_at(p, &center, None);
            let prev = path.last()?.clone();
            let q = arm
                .ik_camera(&pose, &prev, &options)
                .into_iter()
                .filter(|q| self.is_free(q))
                .min_by(|x, y| joint_distance(x, &prev).total_cmp(&joint_distance(y, &prev)))?;
            if !self.segment_free(&prev, &q) {
                return None;
            }
            path.push(q);
        }
        let last = path.last()?.clone();
        if !self.segment_free(&last, to) {
            return None;
        }
        path.push(to.to_vec());
        Some(path)
    }

    fn random_config(&self, rng: &mut impl Rng) -> Vec<f64> {
        self.checker
            .arm()
            .chain
            .joints
            .iter()
            .map(|j| rng.random_range(j.lower..j.upper))
            .collect()
    }

    /// Steps from `from` toward `to` by at most `rrt_step` (max-norm).
    fn steer(&self, from: &[f64], to: &[f64]) -> Vec<f64> {
        let d = from
            .iter()
            .zip(to)
            .map(|(x, y)| (y - x).abs())
            .fold(0.0, f64::max);
        if d <= self.config.rrt_step {
            return to.to_vec();
        }
        let s = self.config.rrt_step / d;
        interpolate(from, to, s)
    }

    fn rrt_connect(&self, from: &[f64], to: &[f64]) -> Result<Vec<Vec<f64>>, MotionError> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(self.config.seed);
        // Trees as (configuration, parent index).
        let mut trees: [Vec<(Vec<f64>, usize)>; 2] =
            [vec![(from.to_vec(), 0)], vec![(to.to_vec(), 0)]];
        let nearest = |tree: &Vec<(Vec<f64>, usize)>, q: &[f64]| {
            let mut best = 0;
            let mut best_d = f64::MAX;
            for (i, (c, _)) in tree.iter().enumerate() {
                let d = joint_distance(c, q);
                if d < best_d {
                    best_d = d;
                    best = i;
                }
            }
            best
        };
        for iteration in 0..self.config.rrt_iterations {
            let (grow, other) = if iteration % 2 == 0 { (0, 1) } else { (1, 0) };
            let target = self.random_config(&mut rng);
            let near = nearest(&trees[grow], &target);
            let new = self.steer(&trees[grow][near].0, &target);
            if !self.segment_free(&trees[grow][near].0, &new) {
                continue;
            }
            trees[grow].push((new.clone(), near));
            let new_index = trees[grow].len() - 1;
            // Connect: extend the other tree toward the new node until blocked or reached.
            let mut at = nearest(&trees[other], &new);
            loop {
                let step = self.steer(&trees[other][at].0, &new);
                if !self.segment_free(&trees[other][at].0, &step) {
                    break;
                }
                trees[other].push((step.clone(), at));
                at = trees[other].len() - 1;
                if joint_distance(&step, &new) < 1e-12 {
                    let trace = |tree: &Vec<(Vec<f64>, usize)>, mut i: usize| {
                        let mut out = vec![tree[i].0.clone()];
                        while i != 0 {
                            i = tree[i].1;
                            out.push(tree[i].0.clone());
                        }
                        out
                    };
                    let mut a = trace(&trees[grow], new_index);
                    let mut b = trace(&trees[other], at);
                    // `a` runs new → root(grow), `b` runs new → root(other).
                    a.reverse();
                    b.remove(0);
                    a.extend(b);
                    if grow == 1 {
                        a.reverse();
                    }
                    return Ok(a);
                }
            }
        }
        Err(MotionError::NotFound(self.config.rrt_iterations))
    }

    /// Random shortcutting: replaces sub-paths by straight segments where those are free.
    fn shortcut(&self, mut path: Vec<Vec<f64>>) -> Vec<Vec<f64>> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(self.config.seed ^ 0x5eed);
        for _ in 0..self.config.shortcut_attempts {
            if path.len() <= 2 {
                break;
            }
            let i = rng.random_range(0..path.len() - 2);
            let j = rng.random_range(i + 2..path.len());
            if self.segment_free(&path[i], &path[j]) {
                path.drain(i + 1..j);
            }
        }
        path
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::{Arm, ArmConfig, PoseConfig};
    use crate::collision::{Environment, SafetyVolume, Table};

    fn setup(object: Option<SafetyVolume>) -> CollisionChecker {
        let arm = Arm::from_config(&ArmConfig::ur5_at(PoseConfig::identity())).expect("arm");
        CollisionChecker::new(
            arm,
            &Environment {
                table: Some(Table::default()),
                object,
                fixtures: Vec::new(),
            },
        )
        .expect("checker")
    }

    /// Validates a motion at 10× the planning resolution with zero margin.
    fn assert_free_everywhere(checker: &CollisionChecker, motion: &Motion) {
        let t_total = motion.duration;
        let samples = 4000;
        for k in 0..=samples {
            let q = motion
                .trajectory
                .sample(t_total * k as f64 / samples as f64);
            assert!(checker.is_free(&q, 0.0), "collision at sample {k}");
        }
        for w in motion.trajectory.waypoints.windows(2) {
            let steps = 2000;
            for k in 0..=steps {
                let s = k as f64 / steps as f64;
                let q = interpolate(&w[0], &w[1], s);
                assert!(checker.is_free(&q, 0.0));
            }
        }
    }

    /// The trajectory's own velocities and accelerations at dense samples keep the arm's limits.
    fn assert_within_limits(checker: &CollisionChecker, motion: &Motion) {
        let joints = &checker.arm().chain.joints;
        for k in 0..=5000 {
            let (_, qd, qdd) = motion.trajectory.state(motion.duration * k as f64 / 5000.0);
            for (j, joint) in joints.iter().enumerate() {
                assert!(qd[j].abs() <= joint.max_velocity * (1.0 + 1e-9));
                assert!(qdd[j].abs() <= joint.max_acceleration * (1.0 + 1e-9));
            }
        }
    }

    #[test]
    fn never_slower_than_rest_to_rest() {
        // Random polylines in free space: the chosen timing is never longer than the old one,
        // and with corners the cone program wins.
        let checker = setup(None);
        let planner = MotionPlanner::new(&checker, MotionConfig::default(), None);
        let arm = checker.arm();
        let vmax: Vec<f64> = arm.chain.joints.iter().map(|j| j.max_velocity).collect();
        let amax: Vec<f64> = arm
            .chain
            .joints
            .iter()
            .map(|j| j.max_acceleration)
            .collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut wins = 0;
        for _ in 0..6 {
            let mut path = vec![arm.home.clone()];
            for _ in 0..3 {
                let last = path.last().expect("start").clone();
                path.push(
                    last.iter()
                        .map(|q| q + rng.random_range(-0.4..0.4))
                        .collect(),
                );
            }
            let (trajectory, timing) = planner.time(path.clone(), &vmax, &amax);
            let old = Trajectory::rest_to_rest(path, &vmax, &amax).duration();
            assert!((timing.rest_to_rest_s - old).abs() < 1e-12);
            assert!(
                trajectory.duration() <= old,
                "{} > {old}",
                trajectory.duration()
            );
            if trajectory.is_time_optimal() {
                wins += 1;
                assert!(timing.solve.is_some_and(|s| s.solve_s > 0.0));
            }
        }
        assert!(wins >= 5, "{wins} of 6 polylines timed by the cone program");
    }

    #[test]
    fn trajectory_respects_limits_and_ends_at_the_goal() {
        let a = vec![0.0, 0.0];
        let b = vec![2.0, -0.5];
        let tr = Trajectory::rest_to_rest(vec![a.clone(), b.clone()], &[1.0, 1.0], &[2.0, 2.0]);
        // Joint 0 limits: 2 rad at 1 rad/s, 2 rad/s² → 2/1 + 1/2 = 2.5 s.
        assert!((tr.duration() - 2.5).abs() < 1e-12);
        assert_eq!(tr.sample(0.0), a);
        assert_eq!(tr.sample(10.0), b);
        let dt = 1e-3;
        let mut prev = tr.sample(0.0);
        let mut prev_v = 0.0;
        let mut t = dt;
        while t <= tr.duration() {
            let q = tr.sample(t);
            let v = (q[0] - prev[0]) / dt;
            assert!(v.abs() <= 1.0 + 1e-6, "velocity {v}");
            assert!(
                ((v - prev_v) / dt).abs() <= 2.0 + 1e-3 || t < 2.0 * dt,
                "accel"
            );
            prev = q;
            prev_v = v;
            t += dt;
        }
        // Short moves are triangular: 0.1 rad at 2 rad/s² → 2√(0.05) s.
        let tr = Trajectory::rest_to_rest(vec![vec![0.0], vec![0.1]], &[1.0], &[2.0]);
        assert!((tr.duration() - 2.0 * 0.05f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn direct_motion_in_free_space() {
        let checker = setup(None);
        let planner = MotionPlanner::new(&checker, MotionConfig::default(), None);
        let from = checker.arm().home.clone();
        let mut to = from.clone();
        to[0] += 0.8;
        to[5] -= 0.5;
        let motion = planner.plan(&from, &to).expect("plans");
        assert_eq!(motion.method, MotionMethod::Direct);
        assert!((motion.joint_length - (0.8f64.powi(2) + 0.25).sqrt()).abs() < 1e-12);
        assert!(motion.cartesian_length > 0.0 && motion.duration > 0.0);
        assert_free_everywhere(&checker, &motion);
    }

    #[test]
    fn motion_around_the_object_is_collision_free() {
        // An object 0.5 m in front of the base, the camera on opposite sides of it.
        let center = Point3::new(0.5, 0.0, 0.1);
        let checker = setup(Some(SafetyVolume::Sphere {
            center,
            radius: 0.12,
        }));
        let arm = checker.arm().clone();
        let planner = MotionPlanner::new(&checker, MotionConfig::default(), Some((center, 0.12)));
        let pick = |eye: Point3<f64>| {
            let pose = protocol::geometry::look_at(&eye, &center, None);
            arm.ik_camera(&pose, &arm.home, &IkOptions::default())
                .into_iter()
                .filter(|q| planner.is_free(q))
                .min_by(|a, b| {
                    joint_distance(a, &arm.home).total_cmp(&joint_distance(b, &arm.home))
                })
                .expect("reachable view")
        };
        let from = pick(Point3::new(0.5, -0.3, 0.25));
        let to = pick(Point3::new(0.5, 0.3, 0.25));
        let motion = planner.plan(&from, &to).expect("plans");
        assert_free_everywhere(&checker, &motion);
        let end = motion.trajectory.waypoints.last().expect("waypoints");
        assert_eq!(end, &to);
        assert_eq!(motion.trajectory.sample(motion.duration), to);
        assert!(motion.duration <= motion.timing.rest_to_rest_s);
        assert_within_limits(&checker, &motion);
        // RRT-Connect alone (no detour sphere) also finds a valid path.
        let planner = MotionPlanner::new(&checker, MotionConfig::default(), None);
        let motion = planner.plan(&from, &to).expect("plans");
        assert_free_everywhere(&checker, &motion);
        assert!(motion.duration <= motion.timing.rest_to_rest_s);
        assert_within_limits(&checker, &motion);
        assert!(planner.plan(&from, &[0.0; 3]).is_err());
    }
}
