//! Stage 4: which candidate views an arm reaches with a collision-free IK solution, and the
//! configuration it would use for each (nearest the reference configuration).

use std::time::{Duration, Instant};

use nalgebra::Isometry3;
use rayon::prelude::*;
use serde::Serialize;

use crate::arm::joint_distance;
use crate::collision::CollisionChecker;
use crate::ik::IkOptions;

/// The chosen configuration for one view, if any.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ViewReach {
    /// Joint values (rad) of the chosen solution; `None` when unreachable.
    pub joints: Option<Vec<f64>>,
    /// IK solutions within the limits before collision checking.
    pub ik_solutions: usize,
}

/// Reachability of a whole view space.
#[derive(Clone, Debug, Serialize)]
pub struct Reachability {
    /// One entry per candidate view.
    pub views: Vec<ViewReach>,
    /// Wall-clock time of the check.
    #[serde(skip)]
    pub elapsed: Duration,
}

impl Reachability {
    /// Mask of reachable views.
    pub fn mask(&self) -> Vec<bool> {
        self.views.iter().map(|v| v.joints.is_some()).collect()
    }

    /// Number of reachable views.
    pub fn count(&self) -> usize {
        self.views.iter().filter(|v| v.joints.is_some()).count()
    }
}

/// The IK solution for a camera pose that is free with `margin` and nearest `reference`.
pub fn best_solution(
    checker: &CollisionChecker,
    world_from_camera: &Isometry3<f64>,
    reference: &[f64],
    margin: f64,
    options: &IkOptions,
) -> ViewReach {
    let solutions = checker
        .arm()
        .ik_camera(world_from_camera, reference, options);
    let ik_solutions = solutions.len();
    let joints = solutions
        .into_iter()
        .filter(|q| checker.is_free(q, margin))
        .min_by(|a, b| joint_distance(a, reference).total_cmp(&joint_distance(b, reference)));
    ViewReach {
        joints,
        ik_solutions,
    }
}

/// Checks every view (in parallel on the current rayon pool).
pub fn reachability(
    checker: &CollisionChecker,
    views: &[Isometry3<f64>],
    reference: &[f64],
    margin: f64,
) -> Reachability {
    let start = Instant::now();
    let options = IkOptions::default();
    let views = views
        .par_iter()
        .map(|v| best_solution(checker, v, reference, margin, &options))
        .collect();
    Reachability {
        views,
        elapsed: start.elapsed(),
    }
}
