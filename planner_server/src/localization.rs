//! Stage 2: object localization by voxel carving. Each carving view's silhouette is
//! back-projected as a view cone; the voxelised table-top box keeps only the voxels inside every
//! cone; the kept voxels are meshed (Naive Surface Nets from `fast-surface-nets`, the dual of
//! marching cubes: a closed mesh with one vertex per boundary cell) into the carved mesh.
//! Centre = centroid of the carved mesh's surface points, size = radius of their minimum
//! enclosing sphere (Welzl's algorithm, exact).
//!
//! Rules:
//! - A voxel is carved by a view when its centre projects outside that view's silhouette, or
//!   behind the camera. A voxel projecting outside the image is carved too (the object is
//!   assumed wholly in view), except beyond an image border that the silhouette touches: there
//!   the object may continue out of frame, so those voxels are kept (conservative) and the
//!   result is flagged `truncated`.
//! - A silhouette with no object pixel, a non-finite camera pose or a region the camera does
//!   not see at all are errors, not empty results.
//!
//! Silhouettes come from the robot's masks, or for real cameras from the agent's segmentation
//! against empty-cell images (`robot_agent::segmentation`).

use nalgebra::{Matrix3, Point3, Vector3};
use protocol::{Camera, Mask, Mesh};
use rayon::prelude::*;
use serde::Serialize;

/// The carving region and the overview poses are shared with the agents (their background
/// calibration looks from the same poses).
pub use protocol::carving::{base_heading, overview_poses, CarvingRegion};

/// One carving view: the camera and the object's silhouette in its image.
#[derive(Clone, Debug)]
pub struct Silhouette {
    /// Camera (intrinsics must match the mask size).
    pub camera: Camera,
    /// Object mask.
    pub mask: Mask,
}

/// Carving options.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CarvingConfig {
    /// Voxel edge (m).
    pub voxel_size: f64,
    /// Refuse grids larger than this many voxels.
    pub max_voxels: usize,
}

impl Default for CarvingConfig {
    fn default() -> Self {
        Self {
            voxel_size: 0.004,
            max_voxels: 40_000_000,
        }
    }
}

/// Why localization failed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LocalizationError {
    /// No carving view was given.
    #[error("localization needs at least one carving view")]
    NoViews,
    /// A silhouette is empty.
    #[error("carving view {0}: the object is not in view (empty silhouette)")]
    ObjectNotInView(usize),
    /// A camera pose or intrinsics are unusable.
    #[error("carving view {view}: degenerate camera: {reason}")]
    DegenerateCamera {
        /// The view.
        view: usize,
        /// What is wrong.
        reason: String,
    },
    /// The carving region is not seen by a view.
    #[error("carving view {0} does not see the carving region")]
    RegionNotInView(usize),
    /// The region or voxel size is unusable.
    #[error("invalid carving configuration: {0}")]
    Config(String),
    /// The silhouettes do not intersect.
    #[error("the silhouettes' view cones do not intersect inside the carving region")]
    NothingLeft,
}

/// The kept voxels.
#[derive(Clone, Debug)]
pub struct VoxelHull {
    /// Centre of voxel (0, 0, 0).
    pub origin: Point3<f64>,
    /// Voxel edge.
    pub voxel_size: f64,
    /// Voxels along x, y, z.
    pub dims: [usize; 3],
    /// Occupancy, x fastest.
    pub occupied: Vec<bool>,
}

impl VoxelHull {
    fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    /// Centre of voxel `(i, j, k)`.
    pub fn center(&self, i: usize, j: usize, k: usize) -> Point3<f64> {
        self.origin + Vector3::new(i as f64, j as f64, k as f64) * self.voxel_size
    }

    /// Number of kept voxels.
    pub fn count(&self) -> usize {
        self.occupied.iter().filter(|&&o| o).count()
    }

    /// Whether the world point lies in a kept voxel.
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        let rel = (p - self.origin) / self.voxel_size;
        let idx = [rel.x, rel.y, rel.z].map(|v| (v + 0.5).floor());
        if idx
            .iter()
            .zip(&self.dims)
            .any(|(&v, &d)| v < 0.0 || v >= d as f64)
        {
            return false;
        }
        self.occupied[self.index(idx[0] as usize, idx[1] as usize, idx[2] as usize)]
    }

    /// The closed surface around the kept voxels (Naive Surface Nets on the occupancy, padded
    /// by one empty voxel so the surface closes at the region's faces).
    pub fn mesh(&self) -> Mesh {
        use ndshape::Shape;
        let padded = [self.dims[0] + 2, self.dims[1] + 2, self.dims[2] + 2].map(|d| d as u32);
        let shape = ndshape::RuntimeShape::<u32, 3>::new(padded);
        let mut sdf = vec![1.0f32; shape.usize()];
        for k in 0..self.dims[2] {
            for j in 0..self.dims[1] {
                for i in 0..self.dims[0] {
                    if self.occupied[self.index(i, j, k)] {
                        sdf[shape.linearize([i as u32 + 1, j as u32 + 1, k as u32 + 1]) as usize] =
                            -1.0;
                    }
                }
            }
        }
        let mut buffer = fast_surface_nets::SurfaceNetsBuffer::default();
        fast_surface_nets::surface_nets(
            &sdf,
            &shape,
            [0; 3],
            [padded[0] - 1, padded[1] - 1, padded[2] - 1],
            &mut buffer,
        );
        // Padded lattice point (a, b, c) is voxel (a − 1, b − 1, c − 1).
        let positions = buffer
            .positions
            .iter()
            .map(|p| {
                self.origin
                    + Vector3::new(
                        f64::from(p[0]) - 1.0,
                        f64::from(p[1]) - 1.0,
                        f64::from(p[2]) - 1.0,
                    ) * self.voxel_size
            })
            .collect();
        let triangles = buffer
            .indices
            .chunks_exact(3)
            .map(|t| [t[0], t[1], t[2]])
            .collect();
        Mesh {
            positions,
            triangles,
            ..Mesh::default()
        }
    }
}

/// Result of localization.
#[derive(Clone, Debug)]
pub struct Localization {
    /// The carved mesh (world frame).
    pub carved_mesh: Mesh,
    /// The kept voxels.
    pub hull: VoxelHull,
    /// Object centre.
    pub center: Point3<f64>,
    /// Object size (radius of the minimum enclosing sphere).
    pub size: f64,
    /// Centre of that sphere.
    pub sphere_center: Point3<f64>,
    /// Whether a silhouette touched an image border (the object may extend out of frame).
    pub truncated: bool,
}

/// Which image borders a mask touches: left, right, top, bottom.
fn touched_borders(mask: &Mask) -> [bool; 4] {
    let (w, h) = (mask.width as usize, mask.height as usize);
    let at = |x: usize, y: usize| mask.data[y * w + x] != 0;
    [
        (0..h).any(|y| at(0, y)),
        (0..h).any(|y| at(w - 1, y)),
        (0..w).any(|x| at(x, 0)),
        (0..w).any(|x| at(x, h - 1)),
    ]
}

/// Carves the region with the silhouettes' view cones.
pub fn carve(
    silhouettes: &[Silhouette],
    region: &CarvingRegion,
    config: &CarvingConfig,
) -> Result<(VoxelHull, bool), LocalizationError> {
    if silhouettes.is_empty() {
        return Err(LocalizationError::NoViews);
    }
    let extent = region.max - region.min;
    let usable = config.voxel_size > 0.0
        && config.voxel_size.is_finite()
        && extent.iter().all(|e| e.is_finite() && *e > 0.0);
    if !usable {
        return Err(LocalizationError::Config(format!(
            "region {:?}..{:?} with voxel size {}",
            region.min, region.max, config.voxel_size
        )));
    }
    let dims =
        [extent.x, extent.y, extent.z].map(|e| ((e / config.voxel_size).ceil() as usize).max(1));
    let total = dims[0].saturating_mul(dims[1]).saturating_mul(dims[2]);
    if total > config.max_voxels {
        return Err(LocalizationError::Config(format!(
            "{total} voxels exceed the limit of {}",
            config.max_voxels
        )));
    }
    let mut borders = Vec::with_capacity(silhouettes.len());
    for (v, s) in silhouettes.iter().enumerate() {
        let intr = &s.camera.intrinsics;
        intr.validate()
            .map_err(|reason| LocalizationError::DegenerateCamera { view: v, reason })?;
        if s.mask.width != intr.width
            || s.mask.height != intr.height
            || s.mask.data.len() != (s.mask.width * s.mask.height) as usize
        {
            return Err(LocalizationError::DegenerateCamera {
                view: v,
                reason: "the mask size does not match the intrinsics".into(),
            });
        }
        let pose = &s.camera.world_from_camera;
        if !(pose.translation.vector.iter().all(|x| x.is_finite())
            && pose.rotation.coords.iter().all(|x| x.is_finite()))
        {
            return Err(LocalizationError::DegenerateCamera {
                view: v,
                reason: "non-finite pose".into(),
            });
        }
        if !s.mask.data.iter().any(|&m| m != 0) {
            return Err(LocalizationError::ObjectNotInView(v));
        }
        // Does any part of the region project into the image? (a 9³ lattice over the box)
        let sees = (0..729).any(|c| {
            let f = |i: usize| (i % 9) as f64 / 8.0;
            let p = Point3::new(
                region.min.x + extent.x * f(c),
                region.min.y + extent.y * f(c / 9),
                region.min.z + extent.z * f(c / 81),
            );
            s.camera
                .project_world(&p)
                .is_some_and(|px| intr.contains(&px))
        });
        if !sees {
            return Err(LocalizationError::RegionNotInView(v));
        }
        borders.push(touched_borders(&s.mask));
    }
    let truncated = borders.iter().any(|b| b.iter().any(|&t| t));
    let origin = region.min + Vector3::repeat(config.voxel_size * 0.5);
    let voxel = config.voxel_size;
    let slice = dims[0] * dims[1];
    let mut occupied = vec![false; total];
    occupied
        .par_chunks_mut(slice)
        .enumerate()
        .for_each(|(k, layer)| {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let p = origin + Vector3::new(i as f64, j as f64, k as f64) * voxel;
                    layer[i + dims[0] * j] = silhouettes
                        .iter()
                        .zip(&borders)
                        .all(|(s, b)| inside_cone(s, b, &p));
                }
            }
        });
    let hull = VoxelHull {
        origin,
        voxel_size: voxel,
        dims,
        occupied,
    };
    if hull.count() == 0 {
        return Err(LocalizationError::NothingLeft);
    }
    Ok((hull, truncated))
}

/// Whether `p` survives one view's cone (see the module rules).
fn inside_cone(s: &Silhouette, borders: &[bool; 4], p: &Point3<f64>) -> bool {
    let q = s.camera.world_from_camera.inverse_transform_point(p);
    if q.z <= 1e-9 {
        return false;
    }
    let intr = &s.camera.intrinsics;
    let u = intr.fx * q.x / q.z + intr.cx;
    let v = intr.fy * q.y / q.z + intr.cy;
    let (w, h) = (f64::from(intr.width), f64::from(intr.height));
    let outside = [u < 0.0, u >= w, v < 0.0, v >= h];
    if outside.iter().any(|&o| o) {
        return outside.iter().zip(borders).any(|(&o, &b)| o && b);
    }
    s.mask.data[v as usize * intr.width as usize + u as usize] != 0
}

/// Localizes the object from carving views (see the module documentation).
pub fn localize(
    silhouettes: &[Silhouette],
    region: &CarvingRegion,
    config: &CarvingConfig,
) -> Result<Localization, LocalizationError> {
    let (hull, truncated) = carve(silhouettes, region, config)?;
    let carved_mesh = hull.mesh();
    let points = &carved_mesh.positions;
    if points.is_empty() {
        return Err(LocalizationError::NothingLeft);
    }
    let center = Point3::from(
        points.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / points.len() as f64,
    );
    let (sphere_center, size) = min_enclosing_sphere(points);
    Ok(Localization {
        carved_mesh,
        hull,
        center,
        size,
        sphere_center,
        truncated,
    })
}

/// The minimum enclosing sphere of points (Welzl's algorithm in its move-to-front loop form,
/// on a deterministically shuffled copy; expected linear time). Returns (centre, radius).
pub fn min_enclosing_sphere(points: &[Point3<f64>]) -> (Point3<f64>, f64) {
    use rand::seq::SliceRandom;
    use rand::SeedableRng;
    if points.is_empty() {
        return (Point3::origin(), 0.0);
    }
    let mut pts = points.to_vec();
    pts.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(0x5eed));
    let scale = pts
        .iter()
        .map(|p| (p - pts[0]).norm())
        .fold(0.0, f64::max)
        .max(1e-300);
    let eps = 1e-9 * scale;
    let inside = |b: &(Point3<f64>, f64), p: &Point3<f64>| (p - b.0).norm() <= b.1 + eps;
    let mut ball = (pts[0], 0.0);
    for i in 1..pts.len() {
        if inside(&ball, &pts[i]) {
            continue;
        }
        ball = (pts[i], 0.0);
        for j in 0..i {
            if inside(&ball, &pts[j]) {
                continue;
            }
            ball = ball2(&pts[i], &pts[j]);
            for k in 0..j {
                if inside(&ball, &pts[k]) {
                    continue;
                }
                ball = ball3(&pts[i], &pts[j], &pts[k]);
                for l in 0..k {
                    if inside(&ball, &pts[l]) {
                        continue;
                    }
                    ball = ball4(&pts[i], &pts[j], &pts[k], &pts[l]);
                }
            }
        }
    }
    ball
}

fn ball2(a: &Point3<f64>, b: &Point3<f64>) -> (Point3<f64>, f64) {
    let c = nalgebra::center(a, b);
    (c, (a - c).norm())
}

/// Smallest ball with `a`, `b`, `c` on its boundary (their circumcircle's ball), or the
/// smallest two-point ball containing all three when they are collinear.
fn ball3(a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>) -> (Point3<f64>, f64) {
    let (u, v) = (b - a, c - a);
    let w = u.cross(&v);
    let w2 = w.norm_squared();
    if w2 <= 1e-24 * u.norm_squared().max(v.norm_squared()).powi(2) {
        return widest_pair(&[*a, *b, *c]);
    }
    let offset = (v.cross(&w) * u.norm_squared() + w.cross(&u) * v.norm_squared()) / (2.0 * w2);
    let center = a + offset;
    (center, offset.norm())
}

/// Ball with the four points on its boundary; degenerate (coplanar) sets fall back to the
/// smallest circumscribed ball of a triple that contains the fourth point.
fn ball4(a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>, d: &Point3<f64>) -> (Point3<f64>, f64) {
    let m = Matrix3::from_rows(&[
        (b - a).transpose() * 2.0,
        (c - a).transpose() * 2.0,
        (d - a).transpose() * 2.0,
    ]);
    let rhs = Vector3::new(
        b.coords.norm_squared() - a.coords.norm_squared(),
        c.coords.norm_squared() - a.coords.norm_squared(),
        d.coords.norm_squared() - a.coords.norm_squared(),
    );
    let scale = (b - a).norm().max((c - a).norm()).max((d - a).norm());
    if m.determinant().abs() > 1e-12 * scale.powi(3) {
        if let Some(x) = m.lu().solve(&rhs) {
            let center = Point3::from(x);
            return (center, (a - center).norm());
        }
    }
    let all = [*a, *b, *c, *d];
    let mut best: Option<(Point3<f64>, f64)> = None;
    for skip in 0..4 {
        let t: Vec<Point3<f64>> = (0..4).filter(|&i| i != skip).map(|i| all[i]).collect();
        let ball = ball3(&t[0], &t[1], &t[2]);
        if (all[skip] - ball.0).norm() <= ball.1 * (1.0 + 1e-9) + 1e-12
            && best.is_none_or(|b| ball.1 < b.1)
        {
            best = Some(ball);
        }
    }
    best.unwrap_or_else(|| widest_pair(&all))
}

fn widest_pair(pts: &[Point3<f64>]) -> (Point3<f64>, f64) {
    let mut best = (pts[0], 0.0);
    for i in 0..pts.len() {
        for j in i + 1..pts.len() {
            let b = ball2(&pts[i], &pts[j]);
            if b.1 > best.1 {
                best = b;
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::Intrinsics;
    use rand::{Rng, SeedableRng};

    #[test]
    fn welzl_matches_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for trial in 0..40 {
            let n = 3 + trial % 10;
            let pts: Vec<Point3<f64>> = (0..n)
                .map(|_| {
                    Point3::new(
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        if trial % 5 == 0 {
                            0.0
                        } else {
                            rng.random_range(-1.0..1.0)
                        },
                    )
                })
                .collect();
            let (c, r) = min_enclosing_sphere(&pts);
            assert!(pts.iter().all(|p| (p - c).norm() <= r + 1e-9));
            // Brute force over all 2-, 3- and 4-point boundary sets.
            let mut best = f64::MAX;
            let contains_all =
                |b: &(Point3<f64>, f64)| pts.iter().all(|p| (p - b.0).norm() <= b.1 + 1e-9);
            for i in 0..n {
                for j in i + 1..n {
                    let b = ball2(&pts[i], &pts[j]);
                    if contains_all(&b) {
                        best = best.min(b.1);
                    }
                    for k in j + 1..n {
                        let b = ball3(&pts[i], &pts[j], &pts[k]);
                        if contains_all(&b) {
                            best = best.min(b.1);
                        }
                        for l in k + 1..n {
                            let b = ball4(&pts[i], &pts[j], &pts[k], &pts[l]);
                            if contains_all(&b) {
                                best = best.min(b.1);
                            }
                        }
                    }
                }
            }
            assert!((r - best).abs() < 1e-7, "trial {trial}: {r} vs {best}");
        }
    }

    /// A silhouette of a ball: the mask of pixels whose ray passes within `radius` of `center`.
    fn ball_silhouette(camera: &Camera, center: &Point3<f64>, radius: f64) -> Mask {
        let intr = camera.intrinsics;
        let mut mask = Mask::new(intr.width, intr.height);
        for j in 0..intr.height {
            for i in 0..intr.width {
                let d = Vector3::new(
                    (f64::from(i) + 0.5 - intr.cx) / intr.fx,
                    (f64::from(j) + 0.5 - intr.cy) / intr.fy,
                    1.0,
                );
                let d = (camera.world_from_camera.rotation * d).normalize();
                let o = camera.world_from_camera.translation.vector;
                let t = (center.coords - o).dot(&d);
                if t > 0.0 && ((o + d * t) - center.coords).norm() <= radius {
                    mask.data[(j * intr.width + i) as usize] = 255;
                }
            }
        }
        mask
    }

    fn camera_at(eye: Point3<f64>, target: Point3<f64>) -> Camera {
        Camera {
            intrinsics: Intrinsics::default().scaled_to(320, 240),
            world_from_camera: protocol::geometry::look_at(&eye, &target, None),
        }
    }

    fn region() -> CarvingRegion {
        CarvingRegion {
            min: Point3::new(0.2, -0.3, 0.0),
            max: Point3::new(0.8, 0.3, 0.4),
        }
    }

    #[test]
    fn a_ball_is_localized_and_more_views_tighten_it() {
        let center = Point3::new(0.55, 0.05, 0.1);
        let radius = 0.1;
        // Overview poses: from above, from the front, then from both sides.
        let eyes = [
            Point3::new(0.5, 0.0, 1.0),
            Point3::new(-0.25, 0.0, 0.45),
            Point3::new(0.5, -0.75, 0.5),
            Point3::new(0.5, 0.75, 0.5),
        ];
        let target = Point3::new(0.5, 0.0, 0.1);
        let views: Vec<Silhouette> = eyes
            .iter()
            .map(|e| {
                let camera = camera_at(*e, target);
                Silhouette {
                    mask: ball_silhouette(&camera, &center, radius),
                    camera,
                }
            })
            .collect();
        let mut sizes = Vec::new();
        for k in 2..=4 {
            let loc =
                localize(&views[..k], &region(), &CarvingConfig::default()).expect("localizes");
            assert!(!loc.truncated);
            assert!(
                (loc.center - center).norm() < 0.1 * radius,
                "k={k}: {}",
                loc.center
            );
            // Two orthogonal cones bound a ball only to √2 of its radius (their intersection's
            // corners), perspective cones a little more; more views close in on it.
            let bound = if k == 2 { 1.6 } else { 1.5 };
            assert!(
                loc.size >= radius * 0.95 && loc.size < radius * bound,
                "k={k}: {}",
                loc.size
            );
            // The true ball is inside the carved hull.
            assert!(loc.hull.contains(&center));
            sizes.push(loc.size);
        }
        assert!(sizes[2] <= sizes[0] + 1e-9, "{sizes:?}");
    }

    #[test]
    fn empty_border_and_degenerate_inputs() {
        let camera = camera_at(Point3::new(-0.1, -0.5, 0.8), Point3::new(0.5, 0.0, 0.1));
        let empty = Silhouette {
            camera,
            mask: Mask::new(320, 240),
        };
        assert_eq!(
            localize(
                std::slice::from_ref(&empty),
                &region(),
                &CarvingConfig::default()
            )
            .err(),
            Some(LocalizationError::ObjectNotInView(0))
        );
        assert_eq!(
            localize(&[], &region(), &CarvingConfig::default()).err(),
            Some(LocalizationError::NoViews)
        );
        // A camera looking away from the region.
        let away = Silhouette {
            camera: camera_at(Point3::new(-0.1, -0.5, 0.8), Point3::new(-2.0, -3.0, 0.8)),
            mask: {
                let mut m = Mask::new(320, 240);
                m.data[1000] = 255;
                m
            },
        };
        assert_eq!(
            localize(&[away], &region(), &CarvingConfig::default()).err(),
            Some(LocalizationError::RegionNotInView(0))
        );
        let mut nan = empty.clone();
        nan.camera.world_from_camera.translation.vector.x = f64::NAN;
        nan.mask.data[5] = 255;
        assert!(matches!(
            localize(&[nan], &region(), &CarvingConfig::default()),
            Err(LocalizationError::DegenerateCamera { view: 0, .. })
        ));
        // An object cut by the image border: kept conservatively and flagged.
        let close = camera_at(Point3::new(0.55, -0.12, 0.18), Point3::new(0.55, 0.05, 0.1));
        let center = Point3::new(0.55, 0.05, 0.1);
        let far = camera_at(Point3::new(-0.1, 0.5, 0.8), Point3::new(0.5, 0.0, 0.1));
        let views = vec![
            Silhouette {
                mask: ball_silhouette(&close, &center, 0.1),
                camera: close,
            },
            Silhouette {
                mask: ball_silhouette(&far, &center, 0.1),
                camera: far,
            },
        ];
        assert!(touched_borders(&views[0].mask).iter().any(|&b| b));
        let loc = localize(&views, &region(), &CarvingConfig::default()).expect("localizes");
        assert!(loc.truncated);
        assert!(loc.hull.contains(&center));
        assert!(loc.size >= 0.095);
    }

    #[test]
    fn the_overview_poses_turn_with_the_base() {
        use nalgebra::{Isometry3, Translation3, UnitQuaternion};
        let region = region();
        let c = Point3::new(0.5, 0.0, 0.05);
        let fixed = overview_poses(&region, 0.0, 0.45, 4);
        // A base a quarter turn round (and pitched a little, which the heading ignores).
        let base = Isometry3::from_parts(
            Translation3::new(2.0, 1.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.02, std::f64::consts::FRAC_PI_2),
        );
        let heading = base_heading(&base);
        assert!((heading - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let turned = overview_poses(&region, heading, 0.45, 4);
        assert_eq!(turned.len(), 4);
        for (f, t) in fixed.iter().zip(&turned) {
            let (f, t) = (
                f.translation.vector - c.coords,
                t.translation.vector - c.coords,
            );
            // A quarter turn: (x, y) becomes (−y, x); the base's −y side is the world's +x.
            assert!(
                (t - Vector3::new(-f.y, f.x, f.z)).norm() < 1e-12,
                "{f} → {t}"
            );
        }
    }
}
