//! Time-optimal timing of a joint path under joint velocity and acceleration limits: the convex
//! reformulation of Verscheure et al. (2009), "Time-optimal path tracking for robots: a convex
//! optimization approach", solved as a second-order cone program with Clarabel.
//!
//! The path. The motion planner's waypoints form a collision-checked polyline. A polyline has
//! corners, where any non-zero speed needs an infinite acceleration, so each interior corner is
//! replaced by a quadratic Bézier blend from a point `δ` before the corner to a point `δ` after
//! it (control point: the corner). Lines and blends meet with a continuous tangent, so the path
//! is C¹ and its curvature bounded. A blend leaves the checked polyline, so each one is checked
//! again with the collision checker; one that is not free is halved a few times and finally
//! dropped (a sharp corner, where the arm stops).
//!
//! The parameterisation. Along the path parameter `s` (the joint-space arc length on lines, an
//! affine function of the Bézier parameter on blends) the joints are `q(s)`, so
//! `q̇ = q'(s) ṡ` and `q̈ = q'(s) s̈ + q''(s) ṡ²`. With `b(s) = ṡ²` and `a(s) = s̈` (`b' = 2a`) the
//! limits `|q̇_j| ≤ v_j` and `|q̈_j| ≤ a_j` are linear in (a, b), and the duration
//! `∫ ds / √b` is convex in b. On a grid over s (aligned with the pieces), with `a` constant per
//! interval, the duration of interval k is exactly `2Δs / (√b_k + √b_{k+1})`; its epigraph is
//! written with two rotated second-order cones per interval (`c_k² ≤ b_k`, `d_k (c_k + c_{k+1})
//! ≥ 1`, minimise `Σ 2Δs d_k`).
//!
//! Exact limits between grid points: on one piece `q''` is constant and `q'` affine in s, and `b`
//! is affine in s within an interval, so each joint's acceleration is affine within an interval
//! and is bounded at both of its ends; the velocity bound uses the interval's largest `q'_j²` at
//! both ends. Solver tolerance is removed at the end by slowing the whole timing (b scaled down)
//! by the largest remaining violation, so the result never exceeds a limit.

use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT, SupportedConeT::*,
};
use serde::{Deserialize, Serialize};

/// Options of the time-optimal timing.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TimingConfig {
    /// Grid intervals over the whole path (more: closer to the continuous optimum, slower solve).
    pub grid_intervals: usize,
    /// Largest blend distance at a corner as a fraction of the shorter adjacent segment (< 0.5,
    /// so blends never overlap).
    pub blend_fraction: f64,
    /// Largest blend distance at a corner (rad, joint-space norm).
    pub max_blend: f64,
    /// How often a colliding blend is halved before the corner is kept sharp.
    pub blend_halvings: usize,
}

impl Default for TimingConfig {
    fn default() -> Self {
        Self {
            grid_intervals: 160,
            blend_fraction: 0.45,
            max_blend: 0.5,
            blend_halvings: 4,
        }
    }
}

/// Why the cone program gave no timing.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TimingError {
    /// Wrong dimensions or non-positive limits.
    #[error("bad timing input: {0}")]
    Input(String),
    /// Clarabel refused the problem data.
    #[error("the cone program was not set up: {0}")]
    Setup(String),
    /// Clarabel ended without a solution.
    #[error("the cone program ended as {0}")]
    NotSolved(String),
}

/// One piece of a [`BlendedPath`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
enum Piece {
    /// `from + (to − from) σ / length`, σ ∈ [0, length].
    Line {
        from: Vec<f64>,
        to: Vec<f64>,
        length: f64,
    },
    /// Quadratic Bézier `start → corner → end` with `|corner − start| = |end − corner| = delta`,
    /// `u = σ / (2 delta)`.
    Blend {
        start: Vec<f64>,
        corner: Vec<f64>,
        end: Vec<f64>,
        delta: f64,
    },
}

impl Piece {
    fn length(&self) -> f64 {
        match self {
            Piece::Line { length, .. } => *length,
            Piece::Blend { delta, .. } => 2.0 * delta,
        }
    }

    /// (q, dq/ds, d²q/ds²) at σ ∈ [0, length].
    fn eval(&self, sigma: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        match self {
            Piece::Line { from, to, length } => {
                let f = (sigma / length).clamp(0.0, 1.0);
                // The end exactly (the goal configuration, not a rounding of it).
                let q = if f >= 1.0 {
                    to.clone()
                } else {
                    from.iter().zip(to).map(|(a, b)| a + (b - a) * f).collect()
                };
                let d = from.iter().zip(to).map(|(a, b)| (b - a) / length).collect();
                (q, d, vec![0.0; from.len()])
            }
            Piece::Blend {
                start,
                corner,
                end,
                delta,
            } => {
                let u = (sigma / (2.0 * delta)).clamp(0.0, 1.0);
                let mut q = Vec::with_capacity(start.len());
                let mut d = Vec::with_capacity(start.len());
                let mut dd = Vec::with_capacity(start.len());
                for j in 0..start.len() {
                    let (p0, p1, p2) = (start[j], corner[j], end[j]);
                    q.push((1.0 - u) * (1.0 - u) * p0 + 2.0 * u * (1.0 - u) * p1 + u * u * p2);
                    d.push(((1.0 - u) * (p1 - p0) + u * (p2 - p1)) / delta);
                    dd.push((p0 - 2.0 * p1 + p2) / (2.0 * delta * delta));
                }
                (q, d, dd)
            }
        }
    }
}

/// A C¹ joint path through waypoints: straight lines joined by quadratic Bézier corner blends;
/// a corner without a blend is sharp (the timing stops there).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BlendedPath {
    pieces: Vec<Piece>,
    /// Piece indices before which the path has a sharp corner.
    stops: Vec<usize>,
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

fn lerp(a: &[f64], b: &[f64], f: f64) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x + (y - x) * f).collect()
}

impl BlendedPath {
    /// Consecutive duplicate waypoints removed.
    pub fn distinct(waypoints: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let mut out: Vec<Vec<f64>> = Vec::new();
        for w in waypoints {
            if out.last().is_none_or(|p| dist(p, w) > 1e-12) {
                out.push(w.clone());
            }
        }
        out
    }

    /// The blend distance each interior corner of `waypoints` (already distinct) may have at
    /// most: `fraction` of the shorter adjacent segment, at most `max_blend`.
    pub fn max_blends(waypoints: &[Vec<f64>], fraction: f64, max_blend: f64) -> Vec<f64> {
        (1..waypoints.len().saturating_sub(1))
            .map(|i| {
                let l0 = dist(&waypoints[i - 1], &waypoints[i]);
                let l1 = dist(&waypoints[i], &waypoints[i + 1]);
                (fraction.min(0.49) * l0.min(l1)).min(max_blend).max(0.0)
            })
            .collect()
    }

    /// The path through distinct `waypoints` with blend distance `blends[i]` at interior
    /// corner `i + 1` (0: sharp). Nearly straight corners (collinear segments) need no blend.
    pub fn new(waypoints: &[Vec<f64>], blends: &[f64]) -> Self {
        let n = waypoints.len();
        let mut pieces = Vec::new();
        let mut stops = Vec::new();
        if n < 2 {
            return Self { pieces, stops };
        }
        let mut at = waypoints[0].clone();
        for i in 1..n {
            let w = &waypoints[i];
            let is_corner = i + 1 < n;
            let delta = if is_corner {
                blends.get(i - 1).copied().unwrap_or(0.0)
            } else {
                0.0
            };
            let l_in = dist(&waypoints[i - 1], w);
            let start = if delta > 0.0 {
                lerp(w, &waypoints[i - 1], delta / l_in)
            } else {
                w.clone()
            };
            let length = dist(&at, &start);
            if length > 1e-12 {
                pieces.push(Piece::Line {
                    from: at.clone(),
                    to: start.clone(),
                    length,
                });
            }
            if !is_corner {
                break;
            }
            let next = &waypoints[i + 1];
            // Collinear and same direction: no corner at all.
            let l_out = dist(w, next);
            let cos = w
                .iter()
                .zip(&waypoints[i - 1])
                .zip(next)
                .map(|((c, p), q)| (c - p) * (q - c))
                .sum::<f64>()
                / (l_in * l_out);
            if cos > 1.0 - 1e-12 {
                at = start;
                continue;
            }
            if delta > 0.0 {
                let end = lerp(w, next, delta / l_out);
                pieces.push(Piece::Blend {
                    start,
                    corner: w.clone(),
                    end: end.clone(),
                    delta,
                });
                at = end;
            } else {
                stops.push(pieces.len());
                at = start;
            }
        }
        Self { pieces, stops }
    }

    /// Total length of the path parameter.
    pub fn length(&self) -> f64 {
        self.pieces.iter().map(Piece::length).sum()
    }

    /// Joint configurations along the blend of distinct `waypoints`' interior corner `corner`
    /// (index into `waypoints`) with distance `delta`, spaced so that no step is longer than
    /// `max_step` in the L1 norm; empty when that corner needs no blend. The collision checker
    /// tests these: the blend leaves the checked polyline, the lines stay on it.
    pub fn blend_samples(
        waypoints: &[Vec<f64>],
        corner: usize,
        delta: f64,
        max_step: f64,
    ) -> Vec<Vec<f64>> {
        if corner == 0 || corner + 1 >= waypoints.len() || delta.is_nan() || delta <= 0.0 {
            return Vec::new();
        }
        let path = Self::new(&waypoints[corner - 1..=corner + 1], &[delta]);
        path.pieces
            .iter()
            .filter_map(|p| match p {
                Piece::Blend {
                    start, corner, end, ..
                } => {
                    // |dq/du|₁ ≤ 2 max(|corner − start|₁, |end − corner|₁).
                    let l1 = |a: &[f64], b: &[f64]| -> f64 {
                        a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum()
                    };
                    let speed = 2.0 * l1(start, corner).max(l1(corner, end));
                    let steps = ((speed / max_step).ceil() as usize).max(1);
                    Some(
                        (0..=steps)
                            .map(|k| p.eval(p.length() * k as f64 / steps as f64).0)
                            .collect::<Vec<_>>(),
                    )
                }
                Piece::Line { .. } => None,
            })
            .flatten()
            .collect()
    }

    /// Number of blends.
    pub fn blend_count(&self) -> usize {
        self.pieces
            .iter()
            .filter(|p| matches!(p, Piece::Blend { .. }))
            .count()
    }

    fn dof(&self) -> usize {
        match self.pieces.first() {
            Some(Piece::Line { from, .. }) => from.len(),
            Some(Piece::Blend { start, .. }) => start.len(),
            None => 0,
        }
    }
}

/// A time-optimal timing of a [`BlendedPath`]: grid nodes with their path parameter, squared
/// path speed and time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PathTiming {
    path: BlendedPath,
    /// Per interval: (piece index, σ at its start within the piece).
    intervals: Vec<(usize, f64)>,
    /// Path parameter at the nodes (global).
    s: Vec<f64>,
    /// ṡ² at the nodes.
    b: Vec<f64>,
    /// Time at the nodes.
    t: Vec<f64>,
}

/// Figures of one timing solve.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SolveStats {
    /// Wall time of the set-up and the cone solve (s).
    pub solve_s: f64,
    /// Interior-point iterations.
    pub iterations: u32,
    /// Grid intervals.
    pub intervals: usize,
    /// How much the solution was slowed to remove solver tolerance (1 = not at all).
    pub slowdown: f64,
}

impl PathTiming {
    /// The time-optimal timing of `path` under per-joint `max_velocity` and `max_acceleration`,
    /// at rest at both ends and at sharp corners.
    pub fn solve(
        path: BlendedPath,
        max_velocity: &[f64],
        max_acceleration: &[f64],
        config: &TimingConfig,
    ) -> Result<(Self, SolveStats), TimingError> {
        let started = Instant::now();
        let dof = path.dof();
        if max_velocity.len() != dof || max_acceleration.len() != dof {
            return Err(TimingError::Input(format!(
                "{dof} joints but {} velocity and {} acceleration limits",
                max_velocity.len(),
                max_acceleration.len()
            )));
        }
        if max_velocity
            .iter()
            .chain(max_acceleration)
            .any(|v| !(v.is_finite() && *v > 0.0))
        {
            return Err(TimingError::Input(
                "limits must be positive and finite".into(),
            ));
        }
        let total = path.length();
        if path.pieces.is_empty() || total.is_nan() || total <= 0.0 {
            return Err(TimingError::Input("the path has no length".into()));
        }
        // The grid: each piece split evenly, at least two intervals (a piece between two stops
        // needs an interior node to move at all), more on blends for their curvature.
        let mut intervals = Vec::new();
        let mut s = vec![0.0];
        let mut stop_nodes = vec![0usize];
        let mut s0 = 0.0;
        for (p, piece) in path.pieces.iter().enumerate() {
            if path.stops.contains(&p) {
                stop_nodes.push(intervals.len());
            }
            let len = piece.length();
            let min = if matches!(piece, Piece::Blend { .. }) {
                6
            } else {
                2
            };
            let n = ((config.grid_intervals as f64 * len / total).ceil() as usize).max(min);
            for k in 0..n {
                intervals.push((p, len * k as f64 / n as f64));
                s.push(s0 + len * (k + 1) as f64 / n as f64);
            }
            s0 += len;
        }
        let n = intervals.len();
        stop_nodes.push(n);
        let ds: Vec<f64> = (0..n).map(|k| s[k + 1] - s[k]).collect();
        // q' at both ends of each interval and q'' (constant on it).
        let ends: Vec<(Vec<f64>, Vec<f64>, Vec<f64>)> = (0..n)
            .map(|k| {
                let (p, sigma) = intervals[k];
                let (_, d0, dd) = path.pieces[p].eval(sigma);
                let (_, d1, _) = path.pieces[p].eval(sigma + ds[k]);
                (d0, d1, dd)
            })
            .collect();
        // Upper bound on b at each node from the velocity limits.
        let mut b_max = vec![f64::INFINITY; n + 1];
        for (k, (d0, d1, _)) in ends.iter().enumerate() {
            for j in 0..dof {
                let m = (d0[j] * d0[j]).max(d1[j] * d1[j]);
                if m > 0.0 {
                    let bound = max_velocity[j] * max_velocity[j] / m;
                    b_max[k] = b_max[k].min(bound);
                    b_max[k + 1] = b_max[k + 1].min(bound);
                }
            }
        }

        // Variables: a_0..a_{n-1}, b_0..b_n, c_0..c_n, d_0..d_{n-1}.
        let (ia, ib, ic, id) = (0, n, 2 * n + 1, 3 * n + 2);
        let nv = 4 * n + 2;
        let mut rows: Vec<usize> = Vec::new();
        let mut cols: Vec<usize> = Vec::new();
        let mut vals: Vec<f64> = Vec::new();
        let mut rhs: Vec<f64> = Vec::new();
        let mut push = |entries: &[(usize, f64)], r: f64, rhs: &mut Vec<f64>| {
            let row = rhs.len();
            for &(c, v) in entries {
                if v != 0.0 {
                    rows.push(row);
                    cols.push(c);
                    vals.push(v);
                }
            }
            rhs.push(r);
        };
        let mut cones: Vec<SupportedConeT<f64>> = Vec::new();
        // Equalities (s = rhs − A x = 0): b_{k+1} − b_k = 2 Δs a_k; b = 0 at the stops.
        for (k, dsk) in ds.iter().enumerate() {
            push(
                &[(ib + k + 1, 1.0), (ib + k, -1.0), (ia + k, -2.0 * dsk)],
                0.0,
                &mut rhs,
            );
        }
        for &k in &stop_nodes {
            push(&[(ib + k, 1.0)], 0.0, &mut rhs);
        }
        cones.push(ZeroConeT(rhs.len()));
        // Inequalities (rhs − A x ≥ 0).
        let first_inequality = rhs.len();
        for (k, bound) in b_max.iter().enumerate() {
            push(&[(ib + k, -1.0)], 0.0, &mut rhs);
            if bound.is_finite() {
                push(&[(ib + k, 1.0)], *bound, &mut rhs);
            }
        }
        for (k, (d0, d1, dd)) in ends.iter().enumerate() {
            for j in 0..dof {
                for (node, d) in [(k, d0[j]), (k + 1, d1[j])] {
                    if d == 0.0 && dd[j] == 0.0 {
                        continue;
                    }
                    for sign in [1.0, -1.0] {
                        push(
                            &[(ia + k, sign * d), (ib + node, sign * dd[j])],
                            max_acceleration[j],
                            &mut rhs,
                        );
                    }
                }
            }
        }
        cones.push(NonnegativeConeT(rhs.len() - first_inequality));
        // c_k² ≤ b_k:  ‖(2 c_k, b_k − 1)‖ ≤ b_k + 1.
        for k in 0..=n {
            push(&[(ib + k, -1.0)], 1.0, &mut rhs);
            push(&[(ic + k, -2.0)], 0.0, &mut rhs);
            push(&[(ib + k, -1.0)], -1.0, &mut rhs);
            cones.push(SecondOrderConeT(3));
        }
        // d_k (c_k + c_{k+1}) ≥ 1:  ‖(2, d_k − e_k)‖ ≤ d_k + e_k, e_k = c_k + c_{k+1}.
        for k in 0..n {
            push(
                &[(id + k, -1.0), (ic + k, -1.0), (ic + k + 1, -1.0)],
                0.0,
                &mut rhs,
            );
            push(&[], 2.0, &mut rhs);
            push(
                &[(id + k, -1.0), (ic + k, 1.0), (ic + k + 1, 1.0)],
                0.0,
                &mut rhs,
            );
            cones.push(SecondOrderConeT(3));
        }
        let m = rhs.len();
        let a_matrix = CscMatrix::new_from_triplets(m, nv, rows, cols, vals);
        let p_matrix = CscMatrix::<f64>::zeros((nv, nv));
        let mut q = vec![0.0; nv];
        for k in 0..n {
            q[id + k] = 2.0 * ds[k];
        }
        let settings = DefaultSettings {
            verbose: false,
            ..DefaultSettings::default()
        };
        let mut solver = DefaultSolver::new(&p_matrix, &q, &a_matrix, &rhs, &cones, settings)
            .map_err(|e| TimingError::Setup(e.to_string()))?;
        solver.solve();
        let solution = &solver.solution;
        if !matches!(
            solution.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        ) {
            return Err(TimingError::NotSolved(format!("{:?}", solution.status)));
        }
        let mut b: Vec<f64> = (0..=n)
            .map(|k| solution.x[ib + k].clamp(0.0, b_max[k]))
            .collect();
        for &k in &stop_nodes {
            b[k] = 0.0;
        }
        // Remove solver tolerance: the largest violation of any limit with a recomputed from b.
        let mut worst: f64 = 1.0;
        for (k, (d0, d1, dd)) in ends.iter().enumerate() {
            let a = (b[k + 1] - b[k]) / (2.0 * ds[k]);
            for j in 0..dof {
                for (node, d) in [(k, d0[j]), (k + 1, d1[j])] {
                    let acc = (d * a + dd[j] * b[node]).abs() / max_acceleration[j];
                    worst = worst.max(acc.sqrt());
                    let m = (d0[j] * d0[j]).max(d1[j] * d1[j]);
                    let vel = (m * b[node]).sqrt() / max_velocity[j];
                    worst = worst.max(vel);
                }
            }
        }
        let slowdown = worst * (1.0 + 1e-9);
        if worst > 1.0 {
            for v in &mut b {
                *v /= slowdown * slowdown;
            }
        }
        let mut t = vec![0.0; n + 1];
        for k in 0..n {
            let v = b[k].sqrt() + b[k + 1].sqrt();
            if v.is_nan() || v <= 0.0 {
                return Err(TimingError::NotSolved(
                    "the path speed is zero inside the path".into(),
                ));
            }
            t[k + 1] = t[k] + 2.0 * ds[k] / v;
        }
        let stats = SolveStats {
            solve_s: started.elapsed().as_secs_f64(),
            iterations: solution.iterations,
            intervals: n,
            slowdown: if worst > 1.0 { slowdown } else { 1.0 },
        };
        Ok((
            Self {
                path,
                intervals,
                s,
                b,
                t,
            },
            stats,
        ))
    }

    /// Total duration (s).
    pub fn duration(&self) -> f64 {
        self.t.last().copied().unwrap_or(0.0)
    }

    /// Joint positions, velocities and accelerations at time `t` (clamped to the timing).
    pub fn state(&self, t: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let n = self.intervals.len();
        let t = t.clamp(0.0, self.duration());
        if t >= self.duration() {
            // At rest at the end, exactly at the goal.
            if let Some(last) = self.path.pieces.last() {
                let q = last.eval(last.length()).0;
                let zero = vec![0.0; q.len()];
                return (q, zero.clone(), zero);
            }
        }
        // The interval holding t.
        let k = self.t[1..].partition_point(|&tk| tk < t).min(n - 1);
        let tau = t - self.t[k];
        let ds = self.s[k + 1] - self.s[k];
        let sqrt_b = self.b[k].sqrt();
        let a = (self.b[k + 1] - self.b[k]) / (2.0 * ds);
        let advance = (sqrt_b * tau + 0.5 * a * tau * tau).clamp(0.0, ds);
        let speed = (sqrt_b + a * tau).max(0.0);
        let (p, sigma) = self.intervals[k];
        let (q, d, dd) = self.path.pieces[p].eval(sigma + advance);
        let qd = d.iter().map(|x| x * speed).collect();
        let qdd = d
            .iter()
            .zip(&dd)
            .map(|(x, y)| x * a + y * speed * speed)
            .collect();
        (q, qd, qdd)
    }

    /// The path it times.
    pub fn path(&self) -> &BlendedPath {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Closed form for one joint moving `d` rest-to-rest: trapezoid or triangle.
    fn bang_bang(d: f64, v: f64, a: f64) -> f64 {
        if v * v / a <= d {
            d / v + v / a
        } else {
            2.0 * (d / a).sqrt()
        }
    }

    #[test]
    fn single_joint_line_matches_the_closed_form() {
        for (d, v, a) in [(2.0, 1.0, 2.0), (0.1, 1.0, 2.0), (1.0, 3.0, 0.5)] {
            let path = BlendedPath::new(&[vec![0.0], vec![d]], &[]);
            let (timing, stats) =
                PathTiming::solve(path, &[v], &[a], &TimingConfig::default()).expect("solves");
            let exact = bang_bang(d, v, a);
            // The grid only loses time (b is linear between nodes), and little.
            assert!(timing.duration() >= exact - 1e-9, "{}", timing.duration());
            assert!(
                timing.duration() <= exact * 1.01,
                "{} vs {exact}",
                timing.duration()
            );
            assert!(stats.iterations > 0 && stats.solve_s > 0.0);
            assert!((timing.state(1e9).0[0] - d).abs() < 1e-12);
            assert_eq!(timing.state(0.0).0[0], 0.0);
        }
    }

    #[test]
    fn limits_hold_at_samples_and_blends_are_smooth() {
        let w = vec![
            vec![0.0, 0.0, 0.0],
            vec![1.0, 0.2, -0.3],
            vec![1.2, 1.5, 0.0],
            vec![0.3, 1.0, 0.4],
        ];
        let blends = BlendedPath::max_blends(&w, 0.45, 0.5);
        let path = BlendedPath::new(&w, &blends);
        assert_eq!(path.blend_count(), 2);
        let vmax = [1.0, 0.7, 1.5];
        let amax = [2.0, 1.0, 3.0];
        let (timing, _) =
            PathTiming::solve(path, &vmax, &amax, &TimingConfig::default()).expect("solves");
        let total = timing.duration();
        let samples = 20_000;
        let mut prev_q = timing.state(0.0).0;
        for i in 1..=samples {
            let t = total * i as f64 / samples as f64;
            let (q, qd, qdd) = timing.state(t);
            for j in 0..3 {
                assert!(qd[j].abs() <= vmax[j] * (1.0 + 1e-9), "velocity at {t}");
                assert!(
                    qdd[j].abs() <= amax[j] * (1.0 + 1e-9),
                    "acceleration at {t}"
                );
                // Positions follow the velocities (no jumps).
                let fd = (q[j] - prev_q[j]) / (total / samples as f64);
                assert!(fd.abs() <= vmax[j] * (1.0 + 1e-6));
            }
            prev_q = q;
        }
        assert_eq!(timing.state(total).0, w[3]);
        // The blend samples run from before the corner to after it, near the corner.
        let samples = BlendedPath::blend_samples(&w, 1, blends[0], 0.01);
        assert!(samples.len() > 10);
        for q in &samples {
            assert!(dist(q, &w[1]) <= blends[0] + 1e-12);
        }
        assert!(BlendedPath::blend_samples(&w, 0, 0.1, 0.01).is_empty());
        assert_eq!(timing.path().blend_count(), 2);
    }

    #[test]
    fn sharp_corners_stop_and_bad_input_is_refused() {
        let w = vec![vec![0.0, 0.0], vec![1.0, 0.0], vec![1.0, 1.0]];
        let path = BlendedPath::new(&w, &[0.0]);
        assert_eq!(path.blend_count(), 0);
        let (timing, _) =
            PathTiming::solve(path.clone(), &[1.0, 1.0], &[1.0, 1.0], &Default::default())
                .expect("solves");
        // Two rest-to-rest unit moves at v = a = 1: 2 s each.
        assert!(
            (timing.duration() - 4.0).abs() < 0.04,
            "{}",
            timing.duration()
        );
        assert!(matches!(
            PathTiming::solve(path.clone(), &[1.0], &[1.0, 1.0], &Default::default()),
            Err(TimingError::Input(_))
        ));
        assert!(matches!(
            PathTiming::solve(path, &[1.0, 0.0], &[1.0, 1.0], &Default::default()),
            Err(TimingError::Input(_))
        ));
        let empty = BlendedPath::new(&[vec![0.0, 0.0]], &[]);
        assert!(PathTiming::solve(empty, &[1.0, 1.0], &[1.0, 1.0], &Default::default()).is_err());
    }
}
