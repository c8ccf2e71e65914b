//! The candidate view space (the pipeline's stage 3).
//!
//! `N` view directions spread evenly over the upper hemisphere (z ≥ 0) by solving the Tammes
//! problem there (maximise the smallest angular separation), placed on a sphere of radius
//! `radius_factor × size` around the object centre, each camera looking at the centre
//! ([`crate::look_at`]: upright images, world +y up at the pole).
//!
//! The solver minimises a Riesz energy `Σ (δ/d_ij)^s` on the hemisphere with `s` raised in
//! stages (large `s` approaches the max–min objective), points projected back onto the sphere
//! and onto `z ≥ 0` after every step. Results are cached per `N` for the process.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use crate::look_at;
use nalgebra::{Isometry3, Point3, Vector3};
use serde::Serialize;

/// One candidate view.
#[derive(Clone, Debug, Serialize)]
pub struct CandidateView {
    /// Camera centre in the world.
    pub position: Point3<f64>,
    /// Camera pose, OpenCV axes, looking at the object centre.
    pub world_from_camera: Isometry3<f64>,
}

/// The candidate view space around one object.
#[derive(Clone, Debug)]
pub struct ViewSpace {
    /// Object centre (the sphere's centre).
    pub center: Point3<f64>,
    /// Sphere radius.
    pub radius: f64,
    /// Candidate views.
    pub views: Vec<CandidateView>,
    /// Distance from each view to its nearest other view (the paper's `d_min(v)`).
    pub nearest_distance: Vec<f64>,
}

/// Why a view space cannot be built.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ViewSpaceError {
    /// Fewer than two views were asked for.
    #[error("a view space needs at least 2 views, got {0}")]
    TooFewViews(usize),
    /// More views than the solver is meant for.
    #[error("{0} views is more than the supported maximum of 4096")]
    TooManyViews(usize),
    /// Radius or centre not finite / not positive.
    #[error("view sphere radius must be positive and finite, got {0}")]
    BadRadius(f64),
}

impl ViewSpace {
    /// Builds `n` views on the hemisphere of radius `radius` around `center`.
    pub fn hemisphere(center: Point3<f64>, radius: f64, n: usize) -> Result<Self, ViewSpaceError> {
        if !(radius.is_finite() && radius > 0.0 && center.coords.iter().all(|c| c.is_finite())) {
            return Err(ViewSpaceError::BadRadius(radius));
        }
        let dirs = hemisphere_directions(n)?;
        Ok(Self::from_directions(center, radius, &dirs))
    }

    /// Builds views from given unit directions (e.g. a reference hemisphere).
    pub fn from_directions(center: Point3<f64>, radius: f64, dirs: &[Vector3<f64>]) -> Self {
        let views: Vec<CandidateView> = dirs
            .iter()
            .map(|d| {
                let position = center + d.normalize() * radius;
                CandidateView {
                    position,
                    world_from_camera: look_at(&position, &center, None),
                }
            })
            .collect();
        let nearest_distance = views
            .iter()
            .enumerate()
            .map(|(i, v)| {
                views
                    .iter()
                    .enumerate()
                    .filter(|&(j, _)| j != i)
                    .map(|(_, w)| (v.position - w.position).norm())
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        Self {
            center,
            radius,
            views,
            nearest_distance,
        }
    }

    /// Number of candidate views.
    pub fn len(&self) -> usize {
        self.views.len()
    }

    /// Whether there are no views.
    pub fn is_empty(&self) -> bool {
        self.views.is_empty()
    }

    /// Index of the allowed view whose direction from the centre is closest to `direction`
    /// (`allowed` empty: every view is allowed).
    pub fn nearest_to_direction(
        &self,
        direction: &Vector3<f64>,
        allowed: &[bool],
    ) -> Option<usize> {
        let d = direction.try_normalize(1e-12)?;
        self.views
            .iter()
            .enumerate()
            .filter(|(i, _)| allowed.get(*i).copied().unwrap_or(allowed.is_empty()))
            .map(|(i, v)| (i, (v.position - self.center).normalize().dot(&d)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _)| i)
    }

    /// Euclidean distance between two views.
    pub fn distance(&self, a: usize, b: usize) -> f64 {
        (self.views[a].position - self.views[b].position).norm()
    }
}

/// The public code's reference start direction: the view nearest (0, −0.866, 0.5).
pub fn default_start_direction() -> Vector3<f64> {
    Vector3::new(0.0, -0.866, 0.5)
}

/// Smallest angle (radians) between any two of the directions.
pub fn min_separation(dirs: &[Vector3<f64>]) -> f64 {
    let mut best = f64::INFINITY;
    for i in 0..dirs.len() {
        for j in i + 1..dirs.len() {
            best = best.min(crate::geometry::angle_between(&dirs[i], &dirs[j]));
        }
    }
    best
}

/// `n` unit directions with z ≥ 0 spread as evenly as the solver finds (cached per `n`).
pub fn hemisphere_directions(n: usize) -> Result<Arc<Vec<Vector3<f64>>>, ViewSpaceError> {
    if n < 2 {
        return Err(ViewSpaceError::TooFewViews(n));
    }
    if n > 4096 {
        return Err(ViewSpaceError::TooManyViews(n));
    }
    type Cache = Mutex<HashMap<usize, Arc<Vec<Vector3<f64>>>>>;
    static CACHE: OnceLock<Cache> = OnceLock::new();
    let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
    if let Some(d) = cache.lock().ok().and_then(|c| c.get(&n).cloned()) {
        return Ok(d);
    }
    let dirs = Arc::new(solve_tammes_hemisphere(n));
    if let Ok(mut c) = cache.lock() {
        c.insert(n, dirs.clone());
    }
    Ok(dirs)
}

fn project_hemisphere(p: &mut Vector3<f64>) {
    if p.z < 0.0 {
        p.z = 0.0;
    }
    let norm = p.norm();
    if norm < 1e-12 {
        *p = Vector3::z();
    } else {
        *p /= norm;
    }
}

/// Area-uniform spiral start: z uniform in (0, 1], golden-angle longitude.
fn spiral(n: usize) -> Vec<Vector3<f64>> {
    let golden = std::f64::consts::PI * (3.0 - 5.0f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let phi = golden * i as f64;
            Vector3::new(r * phi.cos(), r * phi.sin(), z)
        })
        .collect()
}

fn solve_tammes_hemisphere(n: usize) -> Vec<Vector3<f64>> {
    let mut pts = spiral(n);
    let mut best = pts.clone();
    let mut best_sep = min_separation(&pts);
    // Chord length of the densest hexagonal packing of the hemisphere, used to pick neighbour
    // cut-offs independent of n.
    let stages: [(f64, usize); 6] = [
        (12.0, 200),
        (24.0, 150),
        (48.0, 150),
        (96.0, 150),
        (192.0, 150),
        (384.0, 150),
    ];
    for (s, iterations) in stages {
        let mut step = 0.1;
        let (mut energy, mut delta) = riesz_energy(&pts, s);
        for it in 0..iterations {
            let cutoff_sq = (delta * cutoff_factor(s)).powi(2);
            let mut forces = vec![Vector3::zeros(); n];
            for i in 0..n {
                for j in i + 1..n {
                    let d = pts[i] - pts[j];
                    let dist_sq = d.norm_squared();
                    if dist_sq > cutoff_sq {
                        continue;
                    }
                    let dist = dist_sq.sqrt().max(1e-12);
                    // Relative to the current minimum so the weights stay in range for big s.
                    let w = (s * (delta / dist).ln()).exp() / dist;
                    let f = d * (w / dist);
                    forces[i] += f;
                    forces[j] -= f;
                }
            }
            // Tangential part only; scale so the largest move is `step × δ`.
            let mut max_f: f64 = 0.0;
            for (f, p) in forces.iter_mut().zip(&pts) {
                *f -= *p * f.dot(p);
                max_f = max_f.max(f.norm());
            }
            if max_f < 1e-15 {
                break;
            }
            let scale = step * delta / max_f;
            let mut trial = pts.clone();
            for (p, f) in trial.iter_mut().zip(&forces) {
                *p += f * scale;
                project_hemisphere(p);
            }
            let (e, trial_delta) = riesz_energy(&trial, s);
            if e < energy {
                pts = trial;
                energy = e;
                delta = trial_delta;
                step = (step * 1.2).min(0.5);
            } else {
                step *= 0.5;
                if step < 1e-6 {
                    break;
                }
            }
            if it % 25 == 0 || it + 1 == iterations {
                let sep = min_separation(&pts);
                if sep > best_sep {
                    best_sep = sep;
                    best = pts.clone();
                }
            }
        }
    }
    // Deterministic order: by decreasing z, then by longitude.
    best.sort_by(|a, b| {
        b.z.total_cmp(&a.z)
            .then(a.y.atan2(a.x).total_cmp(&b.y.atan2(b.x)))
    });
    best
}

/// Pairs farther than this multiple of the minimum chord contribute < 1e-6 of the closest pair's
/// term and are skipped.
fn cutoff_factor(s: f64) -> f64 {
    (1e6f64.ln() / s).exp()
}

fn min_chord(pts: &[Vector3<f64>]) -> f64 {
    let mut best = f64::INFINITY;
    for i in 0..pts.len() {
        for j in i + 1..pts.len() {
            best = best.min((pts[i] - pts[j]).norm_squared());
        }
    }
    best.sqrt()
}

/// `(ln Σ d^-s, δ)`, computed relative to the minimum chord `δ` so large `s` do not overflow.
fn riesz_energy(pts: &[Vector3<f64>], s: f64) -> (f64, f64) {
    let delta = min_chord(pts);
    let cutoff_sq = (delta * cutoff_factor(s)).powi(2);
    let mut e = 0.0;
    for i in 0..pts.len() {
        for j in i + 1..pts.len() {
            let dist_sq = (pts[i] - pts[j]).norm_squared();
            if dist_sq <= cutoff_sq {
                e += (s * (delta / dist_sq.sqrt().max(1e-12)).ln()).exp();
            }
        }
    }
    (e.ln() - s * delta.ln(), delta)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn directions_are_unit_upper_and_unique() {
        for n in [2, 3, 10, 37] {
            let d = hemisphere_directions(n).expect("ok");
            assert_eq!(d.len(), n);
            assert!(d
                .iter()
                .all(|v| (v.norm() - 1.0).abs() < 1e-9 && v.z >= 0.0));
            assert!(min_separation(&d) > 0.1);
        }
    }

    #[test]
    fn nearest_direction_respects_the_allowed_mask() {
        let vs = ViewSpace::hemisphere(Point3::origin(), 3.0, 30).expect("ok");
        let up = Vector3::z();
        let best = vs.nearest_to_direction(&up, &[]).expect("some view");
        let mut allowed = vec![true; 30];
        allowed[best] = false;
        let second = vs.nearest_to_direction(&up, &allowed).expect("some view");
        assert_ne!(best, second);
        assert!(vs.views[best].position.z >= vs.views[second].position.z);
        assert_eq!(vs.nearest_to_direction(&up, &[false; 30]), None);
    }

    #[test]
    fn too_few_views_is_an_error() {
        assert_eq!(
            hemisphere_directions(1).expect_err("an error"),
            ViewSpaceError::TooFewViews(1)
        );
        assert!(ViewSpace::hemisphere(Point3::origin(), -1.0, 10).is_err());
    }

    #[test]
    fn views_look_at_the_centre_from_the_radius() {
        let c = Point3::new(0.5, -0.2, 0.1);
        let vs = ViewSpace::hemisphere(c, 3.0, 20).expect("ok");
        for v in &vs.views {
            assert!(((v.position - c).norm() - 3.0).abs() < 1e-9);
            let forward = v.world_from_camera.rotation * Vector3::z();
            assert!((forward - (c - v.position).normalize()).norm() < 1e-9);
        }
        assert!(vs.nearest_distance.iter().all(|&d| d > 0.0));
    }
}
