//! The timed joint path a motion hands to the arm: rest-to-rest trapezoids per straight segment,
//! or the blended path timed by the cone program.

use serde::{Deserialize, Serialize};

use crate::arm::interpolate;
use crate::timing::PathTiming;

/// A time-parameterised joint path through collision-checked waypoints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    /// Joint waypoints (the first is the start, the last the goal): the checked polyline. A
    /// time-optimal trajectory cuts its corners with checked blends.
    pub waypoints: Vec<Vec<f64>>,
    timing: Timing,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
enum Timing {
    /// Straight segments, each rest-to-rest with a synchronised trapezoid.
    RestToRest {
        /// Duration of each segment (s), `waypoints.len() - 1` values.
        segment_durations: Vec<f64>,
        /// Normalised velocity limit of each segment's path parameter (1/s).
        segment_speed: Vec<f64>,
        /// Normalised acceleration limit of each segment's path parameter (1/s²).
        segment_accel: Vec<f64>,
    },
    /// The blended path, timed by the cone program.
    TimeOptimal(PathTiming),
}

impl Trajectory {
    /// Times the polyline rest-to-rest per segment with per-joint velocity and acceleration
    /// limits: each straight segment's time-optimal trapezoid (or triangle), synchronised over
    /// the joints, so the executed path is exactly the polyline.
    pub fn rest_to_rest(
        waypoints: Vec<Vec<f64>>,
        max_velocity: &[f64],
        max_acceleration: &[f64],
    ) -> Self {
        let mut segment_durations = Vec::new();
        let mut segment_speed = Vec::new();
        let mut segment_accel = Vec::new();
        for w in waypoints.windows(2) {
            // Path parameter s ∈ [0, 1]: joint j moves Δq_j · s, so s's limits are the
            // tightest v_j / |Δq_j| and a_j / |Δq_j|.
            let mut v = f64::INFINITY;
            let mut a = f64::INFINITY;
            for (j, (x, y)) in w[0].iter().zip(&w[1]).enumerate() {
                let d = (y - x).abs();
                if d > 0.0 {
                    v = v.min(max_velocity[j] / d);
                    a = a.min(max_acceleration[j] / d);
                }
            }
            let t = if v.is_infinite() {
                0.0
            } else if v * v / a <= 1.0 {
                1.0 / v + v / a
            } else {
                2.0 * (1.0 / a).sqrt()
            };
            segment_durations.push(t);
            segment_speed.push(v);
            segment_accel.push(a);
        }
        Self {
            waypoints,
            timing: Timing::RestToRest {
                segment_durations,
                segment_speed,
                segment_accel,
            },
        }
    }

    /// A trajectory timed by [`PathTiming`]; `waypoints` are the polyline it blends.
    pub fn time_optimal(waypoints: Vec<Vec<f64>>, timing: PathTiming) -> Self {
        Self {
            waypoints,
            timing: Timing::TimeOptimal(timing),
        }
    }

    /// Whether it is timed by the cone program (else rest-to-rest per segment).
    pub fn is_time_optimal(&self) -> bool {
        matches!(self.timing, Timing::TimeOptimal(_))
    }

    /// Total duration (s).
    pub fn duration(&self) -> f64 {
        match &self.timing {
            Timing::RestToRest {
                segment_durations, ..
            } => segment_durations.iter().sum(),
            Timing::TimeOptimal(t) => t.duration(),
        }
    }

    /// The configuration at time `t` (clamped to the trajectory).
    pub fn sample(&self, t: f64) -> Vec<f64> {
        self.state(t).0
    }

    /// Joint positions, velocities and accelerations at time `t` (clamped to the trajectory).
    pub fn state(&self, t: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let segment_durations = match &self.timing {
            Timing::TimeOptimal(timing) => return timing.state(t),
            Timing::RestToRest {
                segment_durations, ..
            } => segment_durations,
        };
        let mut t = t.max(0.0);
        for (k, &d) in segment_durations.iter().enumerate() {
            if t <= d || k + 1 == segment_durations.len() {
                let (s, sd, sdd) = self.progress(k, t.min(d));
                let (a, b) = (&self.waypoints[k], &self.waypoints[k + 1]);
                let delta: Vec<f64> = a.iter().zip(b).map(|(x, y)| y - x).collect();
                return (
                    interpolate(a, b, s),
                    delta.iter().map(|x| x * sd).collect(),
                    delta.iter().map(|x| x * sdd).collect(),
                );
            }
            t -= d;
        }
        let q = self.waypoints.first().cloned().unwrap_or_default();
        let zero = vec![0.0; q.len()];
        (q, zero.clone(), zero)
    }

    /// Path parameter of rest-to-rest segment `k` and its first two time derivatives at time
    /// `t` into it (trapezoid or triangle).
    fn progress(&self, k: usize, t: f64) -> (f64, f64, f64) {
        let Timing::RestToRest {
            segment_durations,
            segment_speed,
            segment_accel,
        } = &self.timing
        else {
            return (1.0, 0.0, 0.0);
        };
        let (v, a, d) = (segment_speed[k], segment_accel[k], segment_durations[k]);
        if d <= 0.0 {
            return (1.0, 0.0, 0.0);
        }
        let v_peak = if v * v / a <= 1.0 { v } else { (a).sqrt() };
        let t_acc = v_peak / a;
        let (s, sd, sdd) = if t < t_acc {
            (0.5 * a * t * t, a * t, a)
        } else if t <= d - t_acc {
            (0.5 * a * t_acc * t_acc + v_peak * (t - t_acc), v_peak, 0.0)
        } else {
            let r = d - t;
            (1.0 - 0.5 * a * r * r, a * r, -a)
        };
        (s.clamp(0.0, 1.0), sd, sdd)
    }
}
