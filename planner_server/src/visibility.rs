//! Stage 8: which candidate views see which surface points, `I(p, v)`.
//!
//! A point is seen by a view when
//! 1. its voxel centre projects inside the image (the FOV test),
//! 2. it is the first occupied voxel that some ray from the camera meets: one ray is cast from
//!    the camera centre towards every surface voxel inside the image (exact 3-D DDA through the
//!    lattice) and the first occupied voxel each ray meets counts as seen — the public code's use
//!    of OctoMap's `castRay` (a voxel whose own centre ray clips a neighbour's corner is still
//!    seen when a ray towards a voxel behind it reaches it first), and
//! 3. (back-face policy, on by default) the point's outward mesh normal faces the camera:
//!    the angle between the normal and the direction to the camera is below
//!    `max_incidence` (default 90°). Points whose normal is undefined (samples from opposite
//!    sides of a thin sheet in one voxel) skip this test.
//!
//! The back-face test is the documented improvement over `castRay`: on a closed shell the inner
//! layer of voxels is seen through gaps between the outer layer's voxel corners by grazing rays;
//! those sightings are not real (a camera sees the outside of a surface) and the test removes them.

use nalgebra::{Point3, Vector3};
use protocol::{Camera, Intrinsics};

use crate::surface_set::SurfaceSet;
use crate::view_space::ViewSpace;

/// Visibility parameters.
#[derive(Clone, Copy, Debug)]
pub struct VisibilityParams {
    /// Camera intrinsics for the FOV test.
    pub intrinsics: Intrinsics,
    /// Largest angle between a point's outward normal and its direction to the camera for the
    /// point to count as seen; `None` disables the back-face test (pure `castRay` behaviour).
    pub max_incidence: Option<f64>,
}

impl Default for VisibilityParams {
    fn default() -> Self {
        Self {
            intrinsics: Intrinsics::default(),
            max_incidence: Some(std::f64::consts::FRAC_PI_2),
        }
    }
}

/// The indicator `I(p, v)` as one bit row per point.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Visibility {
    n_views: usize,
    n_points: usize,
    words: usize,
    bits: Vec<u64>,
}

impl Visibility {
    /// An all-zero matrix.
    pub fn new(n_points: usize, n_views: usize) -> Self {
        let words = n_views.div_ceil(64).max(1);
        Self {
            n_views,
            n_points,
            words,
            bits: vec![0; words * n_points],
        }
    }

    /// Number of views (columns).
    pub fn n_views(&self) -> usize {
        self.n_views
    }

    /// Number of points (rows).
    pub fn n_points(&self) -> usize {
        self.n_points
    }

    /// 64-bit words per row.
    pub fn words(&self) -> usize {
        self.words
    }

    /// Marks `view` as seeing `point`.
    pub fn set(&mut self, point: usize, view: usize) {
        self.bits[point * self.words + view / 64] |= 1u64 << (view % 64);
    }

    /// `I(point, view)`.
    pub fn sees(&self, point: usize, view: usize) -> bool {
        self.bits[point * self.words + view / 64] & (1u64 << (view % 64)) != 0
    }

    /// The bit row of a point.
    pub fn row(&self, point: usize) -> &[u64] {
        &self.bits[point * self.words..(point + 1) * self.words]
    }

    /// Number of views that see a point.
    pub fn count(&self, point: usize) -> usize {
        self.row(point)
            .iter()
            .map(|w| w.count_ones() as usize)
            .sum()
    }

    /// The views that see a point, ascending.
    pub fn views_of(&self, point: usize) -> Vec<usize> {
        let mut out = Vec::new();
        for (w, &word) in self.row(point).iter().enumerate() {
            let mut bits = word;
            while bits != 0 {
                out.push(w * 64 + bits.trailing_zeros() as usize);
                bits &= bits - 1;
            }
        }
        out
    }

    /// The points a view sees, ascending.
    pub fn points_of(&self, view: usize) -> Vec<usize> {
        (0..self.n_points).filter(|&p| self.sees(p, view)).collect()
    }
}

/// Computes `I(p, v)` for every surface point and candidate view.
pub fn compute(surface: &SurfaceSet, views: &ViewSpace, params: &VisibilityParams) -> Visibility {
    use rayon::prelude::*;
    let occupancy = Occupancy::new(surface);
    let points_box = points_box_corners(surface);
    let cos_limit = params.max_incidence.map(f64::cos);
    let columns: Vec<Vec<u32>> = views
        .views
        .par_iter()
        .map(|view| {
            let camera = Camera {
                intrinsics: params.intrinsics,
                world_from_camera: view.world_from_camera,
            };
            let eye = view.position;
            // The camera's rotation as a matrix: one matrix product per point instead of a
            // quaternion rotation.
            let camera_from_world = camera.world_from_camera.inverse();
            let rotation = camera_from_world.rotation.to_rotation_matrix().into_inner();
            let translation = camera_from_world.translation.vector;
            let in_image = |p_world: &Point3<f64>| {
                camera
                    .intrinsics
                    .project(&Point3::from(rotation * p_world.coords + translation))
                    .is_some_and(|px| camera.intrinsics.contains(&px))
            };
            // The image region is convex, so when the box of the points projects inside the
            // image every point does: the per-point test is then skipped.
            let whole_box_in_view = points_box.iter().all(in_image);
            let lattice = occupancy.lattice.then(|| occupancy.lattice_axes(&eye));
            let mut hit = vec![false; surface.len()];
            for p in &surface.points {
                // The hit voxel lies on the same ray, so it projects to the same pixel.
                if !whole_box_in_view && !in_image(&p.position) {
                    continue;
                }
                let first = match &lattice {
                    Some(axes) => {
                        let [kx, ky, kz] = p.key.map(|k| k as usize);
                        occupancy.walk(&eye, [&axes[0][kx], &axes[1][ky], &axes[2][kz]], true)
                    }
                    None => occupancy.first_hit(&eye, &p.position),
                };
                if let Some(li) = first {
                    hit[surface.index[li] as usize] = true;
                }
            }
            let mut seen = Vec::new();
            for (i, p) in surface.points.iter().enumerate() {
                if !hit[i] {
                    continue;
                }
                if let Some(cos_limit) = cos_limit {
                    let to_camera = eye - p.position;
                    if p.normal != Vector3::zeros()
                        && p.normal.dot(&to_camera) <= cos_limit * to_camera.norm()
                    {
                        continue;
                    }
                }
                seen.push(i as u32);
            }
            seen
        })
        .collect();
    let mut vis = Visibility::new(surface.len(), views.len());
    for (v, pts) in columns.iter().enumerate() {
        for &p in pts {
            vis.set(p as usize, v);
        }
    }
    vis
}

/// The eight corners of the box of the points' positions, widened by a millionth of a voxel
/// so that rounding in the projection cannot put a point on its faces outside an image that
/// its corners are inside: the FOV shortcut's bound.
fn points_box_corners(surface: &SurfaceSet) -> [Point3<f64>; 8] {
    let hair = Vector3::repeat(1e-6 * surface.grid.voxel_size);
    let positions = surface.points.iter().map(|p| p.position);
    let (Some(a), Some(b)) = (
        positions.clone().reduce(|a, b| a.inf(&b)),
        positions.reduce(|a, b| a.sup(&b)),
    ) else {
        // No points: nothing to test.
        return [surface.grid.origin; 8];
    };
    let (a, b) = (a - hair, b + hair);
    [0, 1, 2, 3, 4, 5, 6, 7].map(|i| {
        Point3::new(
            if i & 1 == 0 { a.x } else { b.x },
            if i & 2 == 0 { a.y } else { b.y },
            if i & 4 == 0 { a.z } else { b.z },
        )
    })
}

mod occupancy;

use occupancy::Occupancy;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::surface_set::SurfaceParams;
    use protocol::shapes;

    pub(super) fn cube_case() -> (SurfaceSet, ViewSpace) {
        let mesh = shapes::cuboid([1.0, 1.0, 1.0]);
        let surface = SurfaceSet::from_mesh(
            &mesh,
            Point3::origin(),
            0.75,
            &SurfaceParams {
                grid: 15,
                samples: 100_000,
                seed: 3,
            },
        )
        .expect("ok");
        // Three views straight down the +x, +y and +z axes.
        let dirs = [Vector3::x(), Vector3::y(), Vector3::z()];
        (
            surface,
            ViewSpace::from_directions(Point3::origin(), 4.0, &dirs),
        )
    }

    #[test]
    fn an_axis_view_of_a_cube_sees_exactly_the_facing_side() {
        let (surface, views) = cube_case();
        let vis = compute(&surface, &views, &VisibilityParams::default());
        for (v, axis) in [(0usize, 0usize), (1, 1), (2, 2)] {
            let seen = vis.points_of(v);
            // The facing side is the 11×11 layer of voxels at key 12 on that axis.
            assert_eq!(seen.len(), 121, "view {v}");
            assert!(seen.iter().all(|&p| surface.points[p].key[axis] == 12));
        }
    }

    #[test]
    fn without_the_back_face_test_an_axis_view_still_sees_only_the_outer_layer() {
        let (surface, views) = cube_case();
        let vis = compute(
            &surface,
            &views,
            &VisibilityParams {
                max_incidence: None,
                ..Default::default()
            },
        );
        // Head-on rays hit the outer layer first; the remaining side voxels of the shell are hit
        // along their own rows (the shell's side walls at the rim).
        for v in 0..3 {
            let seen = vis.points_of(v);
            assert!(seen.len() >= 121, "{}", seen.len());
            assert!(seen.iter().all(|&p| surface.points[p].key[v] >= 2));
        }
    }

    #[test]
    fn a_sphere_hides_the_one_behind_it() {
        // Small sphere at the origin, big sphere behind it along −x, camera on +x.
        let mut mesh = shapes::uv_sphere(Point3::new(0.3, 0.0, 0.0), 0.2, 32, 16, [1.0, 0.0, 0.0]);
        mesh.append(&shapes::uv_sphere(
            Point3::new(-0.4, 0.0, 0.0),
            0.3,
            32,
            16,
            [0.0, 0.0, 1.0],
        ));
        let surface = SurfaceSet::from_mesh(
            &mesh,
            Point3::origin(),
            1.0,
            &SurfaceParams {
                grid: 40,
                samples: 200_000,
                seed: 5,
            },
        )
        .expect("ok");
        let views = ViewSpace::from_directions(
            Point3::origin(),
            5.0,
            &[Vector3::x(), -Vector3::x(), Vector3::z()],
        );
        let vis = compute(&surface, &views, &VisibilityParams::default());
        let is_back = |p: usize| surface.points[p].position.x < -0.05;
        let behind_centre = |p: usize| {
            let q = surface.points[p].position;
            is_back(p) && q.y.hypot(q.z) < 0.08
        };
        // From +x the centre of the back sphere is hidden by the front one...
        assert!(!vis.points_of(0).iter().any(|&p| behind_centre(p)));
        // ...but its rim is seen around it, and from −x it is seen in full.
        assert!(vis.points_of(0).iter().any(|&p| is_back(p)));
        assert!(vis.points_of(1).iter().any(|&p| behind_centre(p)));
        // From −x nothing of the front sphere's far (+x) side is seen.
        assert!(!vis
            .points_of(1)
            .iter()
            .any(|&p| surface.points[p].position.x > 0.35));
    }

    #[test]
    fn compute_equals_a_reference_that_tests_every_point_and_steps_every_voxel() {
        use rand::{Rng, SeedableRng};
        let (on_lattice, _) = cube_case();
        // The same voxels with every point moved inside its voxel: the per-ray path.
        let mut off_lattice = on_lattice.clone();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let voxel = on_lattice.grid.voxel_size;
        for p in &mut off_lattice.points {
            for a in 0..3 {
                p.position[a] += (rng.random::<f64>() - 0.5) * 0.8 * voxel;
            }
        }
        let dirs: Vec<Vector3<f64>> = (0..24)
            .map(|_| {
                Vector3::new(
                    rng.random::<f64>() - 0.5,
                    rng.random::<f64>() - 0.5,
                    rng.random::<f64>() - 0.5,
                )
            })
            .collect();
        let params = VisibilityParams {
            intrinsics: Intrinsics::from_fov(64, 48, 70f64.to_radians()),
            max_incidence: None,
        };
        for surface in [&on_lattice, &off_lattice] {
            let occupancy = Occupancy::new(surface);
            let (mut partly, mut wholly) = (0, 0);
            // Near cameras see part of the cube, far ones all of it: both FOV paths.
            for radius in [1.1, 1.6, 3.5] {
                let views = ViewSpace::from_directions(Point3::origin(), radius, &dirs);
                let vis = compute(surface, &views, &params);
                for (v, view) in views.views.iter().enumerate() {
                    let camera_from_world = view.world_from_camera.inverse();
                    let rotation = camera_from_world.rotation.to_rotation_matrix().into_inner();
                    let translation = camera_from_world.translation.vector;
                    let mut hit = vec![false; surface.len()];
                    let mut outside = 0;
                    for p in &surface.points {
                        let pixel = params
                            .intrinsics
                            .project(&Point3::from(rotation * p.position.coords + translation));
                        if !pixel.is_some_and(|px| params.intrinsics.contains(&px)) {
                            outside += 1;
                            continue;
                        }
                        if let Some(li) = occupancy.traverse(&view.position, &p.position, false) {
                            hit[surface.index[li] as usize] = true;
                        }
                    }
                    if outside > 0 {
                        partly += 1;
                    } else {
                        wholly += 1;
                    }
                    let expected: Vec<usize> = (0..surface.len()).filter(|&i| hit[i]).collect();
                    assert_eq!(
                        vis.points_of(v),
                        expected,
                        "lattice {} radius {radius} view {v}",
                        occupancy.lattice
                    );
                }
            }
            assert!(partly > 10 && wholly > 10, "{partly} {wholly}");
        }
        assert!(!Occupancy::new(&off_lattice).lattice);
    }

    #[test]
    fn the_fov_test_drops_points_outside_the_image() {
        let (surface, _) = cube_case();
        // A camera close to the +x face sees only the part of it inside its narrow view.
        let views = ViewSpace::from_directions(Point3::origin(), 1.0, &[Vector3::x()]);
        let narrow = VisibilityParams {
            intrinsics: Intrinsics::from_fov(64, 64, 20f64.to_radians()),
            ..Default::default()
        };
        let vis = compute(&surface, &views, &narrow);
        let seen = vis.points_of(0);
        assert!(!seen.is_empty() && seen.len() < 121 / 2, "{}", seen.len());
        for &p in &seen {
            let q = surface.points[p].position;
            // tan(10°) × distance 0.5 ≈ 0.088 plus one voxel.
            assert!(q.y.abs() < 0.2 && q.z.abs() < 0.2);
        }
    }
}
