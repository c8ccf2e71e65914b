//! The ray traversal of [`super::compute`]: occupied voxels with a Chebyshev distance field,
//! and the exact 3-D DDA that jumps through empty space.

use nalgebra::Point3;

use crate::surface_set::{SurfaceSet, VoxelGrid};

/// Occupied voxels with a Chebyshev distance field for fast ray traversal.
///
/// `clearance[li]` is the L∞ distance (in voxels, capped) from voxel `li` to the nearest
/// occupied voxel: every voxel closer than that is empty, so from where a ray leaves voxel `li`
/// it may jump nearly `clearance − 1` voxels along its longest axis without passing an occupied
/// voxel. The traversal then meets exactly the same first occupied voxel as a step-by-step one,
/// in a fraction of the steps (most of a ray's path lies in the empty margin between the grid
/// box and the surface).
pub(super) struct Occupancy<'a> {
    surface: &'a SurfaceSet,
    /// Every point sits at its voxel's centre (as `SurfaceSet` builds them), so a ray towards
    /// it is known per axis from the key alone: see [`Occupancy::lattice_axes`].
    pub(super) lattice: bool,
    clearance: Vec<u8>,
    /// Box of the occupied voxels, world frame (rays are clipped to it).
    box_min: Point3<f64>,
    box_max: Point3<f64>,
}

impl<'a> Occupancy<'a> {
    pub(super) fn new(surface: &'a SurfaceSet) -> Self {
        let g = &surface.grid;
        let dims = g.dims;
        let mut key_min = [u32::MAX; 3];
        let mut key_max = [0u32; 3];
        for p in &surface.points {
            for a in 0..3 {
                key_min[a] = key_min[a].min(p.key[a]);
                key_max[a] = key_max[a].max(p.key[a]);
            }
        }
        let clearance = chessboard_distance(dims, surface.points.iter().map(|p| p.key));
        let (box_min, box_max) = if surface.points.is_empty() {
            (g.origin, g.origin)
        } else {
            let corner = |k: [u32; 3], off: f64| {
                Point3::new(
                    g.origin.x + (f64::from(k[0]) + off) * g.voxel_size,
                    g.origin.y + (f64::from(k[1]) + off) * g.voxel_size,
                    g.origin.z + (f64::from(k[2]) + off) * g.voxel_size,
                )
            };
            (corner(key_min, 0.0), corner(key_max, 1.0))
        };
        let lattice = surface.points.iter().all(|p| g.center(p.key) == p.position);
        Self {
            surface,
            lattice,
            clearance,
            box_min,
            box_max,
        }
    }

    /// Linear index of the first occupied voxel on the segment from `from` to `to` (inclusive of
    /// the voxel containing `to`), by Amanatides–Woo traversal with empty-space jumps.
    pub(super) fn first_hit(&self, from: &Point3<f64>, to: &Point3<f64>) -> Option<usize> {
        self.traverse(from, to, true)
    }

    /// The traversal; `jumps = false` steps through every voxel (the reference in tests).
    pub(super) fn traverse(
        &self,
        from: &Point3<f64>,
        to: &Point3<f64>,
        jumps: bool,
    ) -> Option<usize> {
        let dir = to - from;
        let axes = [0, 1, 2].map(|a| self.ray_axis(a, dir[a], from[a]));
        self.walk(from, [&axes[0], &axes[1], &axes[2]], jumps)
    }

    /// One axis of the ray from `from` with direction component `dir` along axis `a`.
    fn ray_axis(&self, a: usize, dir: f64, from: f64) -> Axis {
        let g = &self.surface.grid;
        // Per axis and per ray: the step, the reciprocal direction, the parameter length of
        // one voxel and the signed stride of the linear index (multiplications by reciprocals
        // instead of divisions per voxel boundary). Only the entry voxel and its boundaries
        // depend on where a (re)start begins.
        let stride = [g.dims[1] * g.dims[2], g.dims[2], 1];
        Axis::new(
            g,
            a,
            dir,
            stride[a],
            from,
            (self.box_min[a], self.box_max[a]),
        )
    }

    /// For a camera at `eye` and every voxel key along each axis, the ray axis towards that
    /// key's voxel centres: a target's direction component depends on its key along that axis
    /// only, so a view's rays take their per-axis constants (and their clip to the box) from
    /// three short tables instead of computing them per ray, with the same values.
    pub(super) fn lattice_axes(&self, eye: &Point3<f64>) -> [Vec<Axis>; 3] {
        let g = &self.surface.grid;
        [0, 1, 2].map(|a| {
            (0..g.dims[a])
                .map(|k| {
                    let mut key = [0u32; 3];
                    key[a] = k as u32;
                    let to = g.center(key)[a];
                    self.ray_axis(a, to - eye[a], eye[a])
                })
                .collect()
        })
    }

    /// The traversal of the ray from `from` whose axes are `axes`.
    pub(super) fn walk(&self, from: &Point3<f64>, axes: [&Axis; 3], jumps: bool) -> Option<usize> {
        let [ax, ay, az] = axes;
        // Clip the segment to the box of occupied voxels. Plain comparisons: a ray between two
        // finite points has no NaN bound (an axis it runs along has infinite ones).
        let t0 = max2(max2(0.0, ax.near), max2(ay.near, az.near));
        let t1 = min2(min2(1.0, ax.far), min2(ay.far, az.far));
        if t0 > t1 {
            return None;
        }
        // Parameter length of one voxel along the longest axis (the smallest per-axis one:
        // dividing by the largest component rounds to the smallest quotient).
        let t_per_voxel = min2(ax.t_voxel, min2(ay.t_voxel, az.t_voxel));
        let t_last = t1 + 1e-12;
        let mut t_start = t0;
        'restart: loop {
            let (mut kx, mut tx) = ax.enter(from[0] + ax.dir * t_start, from[0]);
            let (mut ky, mut ty) = ay.enter(from[1] + ay.dir * t_start, from[1]);
            let (mut kz, mut tz) = az.enter(from[2] + az.dir * t_start, from[2]);
            let mut li = kx as usize * ax.len_stride
                + ky as usize * ay.len_stride
                + kz as usize * az.len_stride;
            loop {
                let clearance = self.clearance[li];
                if clearance == 0 {
                    return Some(li);
                }
                if jumps && clearance >= MIN_JUMP_CLEARANCE {
                    // Every voxel within L∞ distance clearance − 1 is empty. From where the ray
                    // leaves this voxel it may move clearance − 1 voxels along every axis and
                    // stay in that box; an eighth of a voxel less, so rounding cannot carry it
                    // past.
                    let t_exit = min2(tx, min2(ty, tz));
                    t_start = t_exit + (f64::from(clearance) - 1.125) * t_per_voxel;
                    if t_start > t1 {
                        return None;
                    }
                    continue 'restart;
                }
                // Advance along the axis whose boundary comes first (ties go to the later
                // axis). One branch per axis, so each keeps its state in registers.
                let moved = if tx < ty && tx < tz {
                    ax.advance(&mut kx, &mut tx, &mut li, t_last)
                } else if tx >= ty && ty < tz {
                    ay.advance(&mut ky, &mut ty, &mut li, t_last)
                } else {
                    az.advance(&mut kz, &mut tz, &mut li, t_last)
                };
                if !moved {
                    return None;
                }
            }
        }
    }
}

/// The least clearance from which a ray jumps: a restart computes the voxel and the next
/// boundary on every axis again, which costs more than the two or three single steps that a
/// jump from a clearance of 3 saves.
const MIN_JUMP_CLEARANCE: u8 = 4;

/// The larger of two numbers (neither NaN).
#[inline]
fn max2(a: f64, b: f64) -> f64 {
    if b > a {
        b
    } else {
        a
    }
}

/// The smaller of two numbers (neither NaN).
#[inline]
fn min2(a: f64, b: f64) -> f64 {
    if b < a {
        b
    } else {
        a
    }
}

/// The L∞ distance in voxels (at most `u8::MAX`) from every voxel of a grid of `dims` to the
/// nearest `occupied` one, by the two-pass chamfer transform with the 26-neighbourhood at
/// unit weights: a forward raster pass takes each voxel's 13 neighbours before it, a backward
/// pass the 13 after it. That is exact for this metric (the steps of a shortest path can be
/// reordered so that every step forward comes before every step back). The passes run on a
/// copy padded by one voxel of `u8::MAX`, so no neighbour needs a bounds test.
///
/// Per row of voxels along z, 12 of the 13 neighbours lie in four rows already final (forward:
/// the previous plane's three and the previous row; backward: the next plane's three and the
/// next row), so their minimum is taken a whole row at a time (byte-wise, which vectorises);
/// only the neighbour along the row itself needs a scan.
fn chessboard_distance(dims: [usize; 3], occupied: impl Iterator<Item = [u32; 3]>) -> Vec<u8> {
    let padded = [dims[0] + 2, dims[1] + 2, dims[2] + 2];
    let stride = [padded[1] * padded[2], padded[2], 1];
    let at = |x: usize, y: usize, z: usize| (x + 1) * stride[0] + (y + 1) * stride[1] + z + 1;
    let mut field = vec![u8::MAX; padded[0] * padded[1] * padded[2]];
    for key in occupied {
        field[at(key[0] as usize, key[1] as usize, key[2] as usize)] = 0;
    }
    let n = dims[2];
    let mut nearest = vec![u8::MAX; n];
    // One row's pass: `rows` are the four final neighbouring rows (their first voxel's index),
    // `row` the row itself; `forward` scans it towards +z.
    let mut pass = |field: &mut [u8], row: usize, rows: [usize; 4], forward: bool| {
        nearest.fill(u8::MAX);
        for r in rows {
            let (lo, mid, hi) = (
                &field[r - 1..r - 1 + n],
                &field[r..r + n],
                &field[r + 1..r + 1 + n],
            );
            for (((m, &a), &b), &c) in nearest.iter_mut().zip(lo).zip(mid).zip(hi) {
                *m = (*m).min(a).min(b).min(c);
            }
        }
        let cells = &mut field[row..row + n];
        let mut previous = u8::MAX;
        let mut relax = |cell: &mut u8, near: u8| {
            *cell = (*cell)
                .min(near.saturating_add(1))
                .min(previous.saturating_add(1));
            previous = *cell;
        };
        if forward {
            for (cell, &near) in cells.iter_mut().zip(nearest.iter()) {
                relax(cell, near);
            }
        } else {
            for (cell, &near) in cells.iter_mut().zip(nearest.iter()).rev() {
                relax(cell, near);
            }
        }
    };
    let (sx, sy) = (stride[0], stride[1]);
    for x in 0..dims[0] {
        for y in 0..dims[1] {
            let row = at(x, y, 0);
            pass(
                &mut field,
                row,
                [row - sx - sy, row - sx, row - sx + sy, row - sy],
                true,
            );
        }
    }
    for x in (0..dims[0]).rev() {
        for y in (0..dims[1]).rev() {
            let row = at(x, y, 0);
            pass(
                &mut field,
                row,
                [row + sx - sy, row + sx, row + sx + sy, row + sy],
                false,
            );
        }
    }
    let mut out = Vec::with_capacity(dims[0] * dims[1] * dims[2]);
    for x in 0..dims[0] {
        for y in 0..dims[1] {
            let row = at(x, y, 0);
            out.extend_from_slice(&field[row..row + n]);
        }
    }
    out
}

/// One axis of a ray's traversal: constant along the ray.
pub(super) struct Axis {
    /// The ray's direction component (`to − from`).
    dir: f64,
    /// The parameters where the ray enters and leaves the box's slab along this axis: `−∞, ∞`
    /// where it runs along the slab inside it, `∞, −∞` where it runs outside (it misses).
    near: f64,
    far: f64,
    /// Parameter length of one voxel along this axis (infinite where the ray does not move
    /// along it).
    t_voxel: f64,
    /// The unsigned stride of the linear index.
    len_stride: usize,
    step: i64,
    /// `1 / dir` (0 where the ray does not move along the axis).
    inv: f64,
    t_delta: f64,
    stride: isize,
    len: i64,
    origin: f64,
    voxel: f64,
    inv_voxel: f64,
}

impl Axis {
    fn new(
        g: &VoxelGrid,
        a: usize,
        dir: f64,
        stride: usize,
        from: f64,
        (lo, hi): (f64, f64),
    ) -> Self {
        let (step, inv) = if dir > 0.0 {
            (1, 1.0 / dir)
        } else if dir < 0.0 {
            (-1, 1.0 / dir)
        } else {
            (0, 0.0)
        };
        let (near, far) = if dir.abs() < 1e-15 {
            if from < lo || from > hi {
                (f64::INFINITY, f64::NEG_INFINITY)
            } else {
                (f64::NEG_INFINITY, f64::INFINITY)
            }
        } else {
            let ta = (lo - from) * inv;
            let tb = (hi - from) * inv;
            (ta.min(tb), ta.max(tb))
        };
        Self {
            dir,
            near,
            far,
            t_voxel: g.voxel_size / dir.abs(),
            len_stride: stride,
            step,
            inv,
            t_delta: if step == 0 {
                f64::INFINITY
            } else {
                g.voxel_size * inv.abs()
            },
            stride: step as isize * stride as isize,
            len: g.dims[a] as i64,
            origin: g.origin[a],
            voxel: g.voxel_size,
            inv_voxel: 1.0 / g.voxel_size,
        }
    }

    /// The voxel key containing `start` on this axis and the parameter of its next boundary
    /// (the ray starts at `from`).
    #[inline]
    fn enter(&self, start: f64, from: f64) -> (i64, f64) {
        // Truncation equals the floor once clamped at 0 (libm's floor is a call).
        let f = (start - self.origin) * self.inv_voxel;
        let key = (f as i64).clamp(0, self.len - 1);
        let t_max = match self.step {
            1 => (self.origin + (key + 1) as f64 * self.voxel - from) * self.inv,
            -1 => (self.origin + key as f64 * self.voxel - from) * self.inv,
            _ => f64::INFINITY,
        };
        (key, t_max)
    }

    /// Moves the ray across the boundary at `t_max` into the next voxel along this axis;
    /// false where that boundary lies past the segment's end or the grid's side.
    #[inline(always)]
    fn advance(&self, key: &mut i64, t_max: &mut f64, li: &mut usize, t_last: f64) -> bool {
        if *t_max > t_last {
            return false;
        }
        *key += self.step;
        if *key < 0 || *key >= self.len {
            return false;
        }
        *t_max += self.t_delta;
        *li = li.wrapping_add_signed(self.stride);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::surface_set::SurfaceParams;
    use crate::visibility::tests::cube_case;
    use nalgebra::Vector3;
    use protocol::shapes;

    #[test]
    fn empty_space_jumps_meet_the_same_first_voxel_as_single_steps() {
        use rand::{Rng, SeedableRng};
        // Two spheres and a box: concave gaps, thin parts and large empty regions.
        let mut mesh = shapes::uv_sphere(Point3::new(0.3, 0.0, 0.1), 0.25, 24, 12, [1.0, 0.0, 0.0]);
        mesh.append(&shapes::uv_sphere(
            Point3::new(-0.35, 0.2, -0.1),
            0.15,
            24,
            12,
            [0.0, 1.0, 0.0],
        ));
        let slab = shapes::cuboid([0.8, 0.1, 0.05]).transformed(&nalgebra::Similarity3::new(
            Vector3::new(0.0, -0.3, -0.2),
            Vector3::zeros(),
            1.0,
        ));
        mesh.append(&slab);
        let surface = SurfaceSet::from_mesh(
            &mesh,
            Point3::origin(),
            0.6,
            &SurfaceParams {
                grid: 40,
                samples: 100_000,
                seed: 1,
            },
        )
        .expect("ok");
        let occupancy = Occupancy::new(&surface);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut hits = 0;
        for _ in 0..40 {
            let d = Vector3::new(
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
            )
            .normalize();
            let eye = Point3::from(d * 2.5);
            for p in surface.points.iter().step_by(3) {
                let jumped = occupancy.traverse(&eye, &p.position, true);
                let stepped = occupancy.traverse(&eye, &p.position, false);
                assert_eq!(jumped, stepped, "eye {eye:?} target {:?}", p.position);
                hits += usize::from(jumped.is_some());
            }
        }
        assert!(hits > 1000, "{hits}");
    }

    #[test]
    fn the_chamfer_transform_gives_the_chessboard_distance_to_the_nearest_occupied_voxel() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for case in 0..30 {
            let dims = [
                rng.random_range(1..9usize),
                rng.random_range(1..9usize),
                rng.random_range(1..9usize),
            ];
            let count = if case == 0 {
                0
            } else {
                rng.random_range(1..6usize)
            };
            let occupied: Vec<[u32; 3]> = (0..count)
                .map(|_| dims.map(|d| rng.random_range(0..d) as u32))
                .collect();
            let field = chessboard_distance(dims, occupied.iter().copied());
            let mut i = 0;
            for x in 0..dims[0] {
                for y in 0..dims[1] {
                    for z in 0..dims[2] {
                        let expected = occupied
                            .iter()
                            .map(|k| {
                                [x, y, z]
                                    .iter()
                                    .zip(k)
                                    .map(|(&a, &b)| a.abs_diff(b as usize))
                                    .max()
                                    .unwrap_or(0)
                            })
                            .min()
                            .map_or(u8::MAX, |d| d.min(255) as u8);
                        assert_eq!(field[i], expected, "case {case} at {x} {y} {z}");
                        i += 1;
                    }
                }
            }
        }
    }

    #[test]
    fn a_views_axis_tables_give_the_rays_computed_per_ray() {
        let (surface, _) = cube_case();
        let occupancy = Occupancy::new(&surface);
        assert!(occupancy.lattice);
        // Eyes on the grid's lattice planes too, where a ray runs along an axis.
        let eyes = [
            Point3::new(2.0, 0.3, -0.7),
            Point3::new(0.0, 0.0, 3.0),
            Point3::new(surface.points[0].position.x, -2.5, 0.4),
            Point3::new(-1.1, 1.7, 1.3),
        ];
        let mut hits = 0;
        for eye in eyes {
            let axes = occupancy.lattice_axes(&eye);
            for p in &surface.points {
                let [kx, ky, kz] = p.key.map(|k| k as usize);
                for jumps in [true, false] {
                    let tabled =
                        occupancy.walk(&eye, [&axes[0][kx], &axes[1][ky], &axes[2][kz]], jumps);
                    let per_ray = occupancy.traverse(&eye, &p.position, jumps);
                    assert_eq!(tabled, per_ray, "eye {eye:?} target {:?}", p.position);
                    hits += usize::from(tabled.is_some());
                }
            }
        }
        assert!(hits > surface.len(), "{hits}");
        // Points off their voxel centres take the per-ray path.
        let mut moved = surface.clone();
        moved.points[0].position.x += 1e-3;
        assert!(!Occupancy::new(&moved).lattice);
    }
}
