//! Stage 7: the voxelised coloured surface set `P_surf`.
//!
//! The mesh surface is sampled densely (area-weighted, colour from the mesh's colour source) and
//! voxelised on a `grid³` lattice over the object's bounding cube (side `2 × size`, centred on the
//! object centre; for a normalised object and `grid = 50` this is OctoMap's 0.04 lattice aligned
//! at the origin). Each occupied voxel becomes one surface point at the voxel centre with the mean
//! colour of its samples and the mean outward face normal (zero when the samples' normals cancel,
//! e.g. both sides of a thin sheet in one voxel).

use nalgebra::{Point3, Vector3};
use protocol::Mesh;

/// A regular voxel lattice.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VoxelGrid {
    /// Minimum corner.
    pub origin: Point3<f64>,
    /// Edge length of one voxel.
    pub voxel_size: f64,
    /// Voxels per axis.
    pub dims: [usize; 3],
}

impl VoxelGrid {
    /// A cube of `n³` voxels with side `2 × half_extent` centred on `center`.
    pub fn cube(center: Point3<f64>, half_extent: f64, n: usize) -> Self {
        Self {
            origin: center - Vector3::repeat(half_extent),
            voxel_size: 2.0 * half_extent / n as f64,
            dims: [n, n, n],
        }
    }

    /// The voxel containing `p`, if inside the grid.
    pub fn key_of(&self, p: &Point3<f64>) -> Option<[u32; 3]> {
        let mut key = [0u32; 3];
        for a in 0..3 {
            // Truncation is the floor for non-negative values (and avoids libm's floor, hot
            // in surface sampling).
            let f = (p[a] - self.origin[a]) / self.voxel_size;
            if !(f >= 0.0 && f < self.dims[a] as f64) {
                return None;
            }
            key[a] = f as u32;
        }
        Some(key)
    }

    /// The voxel containing `p`, clamped into the grid (for points on the boundary).
    pub fn key_clamped(&self, p: &Point3<f64>) -> [u32; 3] {
        let mut key = [0u32; 3];
        for a in 0..3 {
            // Truncation equals the floor once clamped at 0.
            let f = (p[a] - self.origin[a]) / self.voxel_size;
            key[a] = f.clamp(0.0, (self.dims[a] - 1) as f64) as u32;
        }
        key
    }

    /// Centre of a voxel.
    pub fn center(&self, key: [u32; 3]) -> Point3<f64> {
        Point3::new(
            self.origin.x + (f64::from(key[0]) + 0.5) * self.voxel_size,
            self.origin.y + (f64::from(key[1]) + 0.5) * self.voxel_size,
            self.origin.z + (f64::from(key[2]) + 0.5) * self.voxel_size,
        )
    }

    /// Linear index (x slowest, z fastest).
    pub fn linear(&self, key: [u32; 3]) -> usize {
        (key[0] as usize * self.dims[1] + key[1] as usize) * self.dims[2] + key[2] as usize
    }

    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// Whether the grid has no voxels.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// One surface point (an occupied voxel).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfacePoint {
    /// Voxel key.
    pub key: [u32; 3],
    /// Voxel centre.
    pub position: Point3<f64>,
    /// Mean colour of the samples, RGB8.
    pub color: [u8; 3],
    /// Mean outward mesh normal (unit), or zero when undefined.
    pub normal: Vector3<f64>,
}

/// The surface set with its lattice and an index from voxels to points.
#[derive(Clone, Debug)]
pub struct SurfaceSet {
    /// The lattice.
    pub grid: VoxelGrid,
    /// Points sorted by voxel key (x, then y, then z).
    pub points: Vec<SurfacePoint>,
    /// For every voxel (linear index) the point index, or `u32::MAX` when empty.
    pub index: Vec<u32>,
    /// Mesh samples that fell outside the grid and were dropped.
    pub clipped_samples: usize,
}

/// Surface-set parameters.
#[derive(Clone, Copy, Debug)]
pub struct SurfaceParams {
    /// Voxels per axis (paper: 50).
    pub grid: usize,
    /// Surface samples drawn from the mesh (public code: 500 000).
    pub samples: usize,
    /// Seed of the sampler.
    pub seed: u64,
}

impl Default for SurfaceParams {
    fn default() -> Self {
        Self {
            grid: 50,
            samples: 500_000,
            seed: 0,
        }
    }
}

/// Why a surface set cannot be built.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SurfaceError {
    /// Grid too small or too large.
    #[error("grid must be between 4 and 512 voxels per axis, got {0}")]
    BadGrid(usize),
    /// No sample fell inside the grid.
    #[error("the mesh has no surface inside the object's bounding cube")]
    Empty,
    /// Size not positive.
    #[error("object size must be positive and finite, got {0}")]
    BadSize(f64),
}

impl SurfaceSet {
    /// Samples and voxelises `mesh` over the cube of half-extent `size` around `center`.
    pub fn from_mesh(
        mesh: &Mesh,
        center: Point3<f64>,
        size: f64,
        params: &SurfaceParams,
    ) -> Result<Self, SurfaceError> {
        if !(4..=512).contains(&params.grid) {
            return Err(SurfaceError::BadGrid(params.grid));
        }
        if !(size.is_finite() && size > 0.0) {
            return Err(SurfaceError::BadSize(size));
        }
        let grid = VoxelGrid::cube(center, size, params.grid);
        let mut index = vec![u32::MAX; grid.len()];
        struct Acc {
            key: [u32; 3],
            color: [f64; 3],
            normal: Vector3<f64>,
            count: u32,
        }
        let mut acc: Vec<Acc> = Vec::new();
        let mut clipped_samples = 0;
        // Voxelised as they are drawn: the samples are never held all at once.
        mesh.for_each_surface_sample(params.samples.max(1), params.seed, |s| {
            // Samples exactly on the cube's far faces belong to the last voxel.
            let Some(key) = grid.key_of(&s.position).or_else(|| {
                let inside = (0..3).all(|a| {
                    let lo = grid.origin[a];
                    let hi = lo + grid.voxel_size * grid.dims[a] as f64;
                    s.position[a] >= lo - 1e-9 && s.position[a] <= hi + 1e-9
                });
                inside.then(|| grid.key_clamped(&s.position))
            }) else {
                clipped_samples += 1;
                return;
            };
            let li = grid.linear(key);
            let slot = if index[li] == u32::MAX {
                index[li] = acc.len() as u32;
                acc.push(Acc {
                    key,
                    color: [0.0; 3],
                    normal: Vector3::zeros(),
                    count: 0,
                });
                acc.len() - 1
            } else {
                index[li] as usize
            };
            let a = &mut acc[slot];
            for c in 0..3 {
                a.color[c] += f64::from(s.color[c]);
            }
            a.normal += s.normal;
            a.count += 1;
        });
        if acc.is_empty() {
            return Err(SurfaceError::Empty);
        }
        acc.sort_by_key(|a| a.key);
        let points: Vec<SurfacePoint> = acc
            .iter()
            .map(|a| {
                let n = f64::from(a.count);
                let color =
                    [0, 1, 2].map(|c| (a.color[c] / n * 255.0).round().clamp(0.0, 255.0) as u8);
                let mean = a.normal / n;
                // Normals that mostly cancel carry no facing information.
                let normal = if mean.norm() > 0.3 {
                    mean.normalize()
                } else {
                    Vector3::zeros()
                };
                SurfacePoint {
                    key: a.key,
                    position: grid.center(a.key),
                    color,
                    normal,
                }
            })
            .collect();
        index.fill(u32::MAX);
        for (i, p) in points.iter().enumerate() {
            index[grid.linear(p.key)] = i as u32;
        }
        Ok(Self {
            grid,
            points,
            index,
            clipped_samples,
        })
    }

    /// Builds a set from given voxel centres, colours and normals (e.g. a golden file); points
    /// outside the grid are rejected.
    pub fn from_points(
        grid: VoxelGrid,
        pts: &[(Point3<f64>, [u8; 3], Vector3<f64>)],
    ) -> Result<Self, SurfaceError> {
        let mut points = Vec::with_capacity(pts.len());
        for (p, color, normal) in pts {
            let key = grid.key_of(p).ok_or(SurfaceError::Empty)?;
            points.push(SurfacePoint {
                key,
                position: grid.center(key),
                color: *color,
                normal: *normal,
            });
        }
        if points.is_empty() {
            return Err(SurfaceError::Empty);
        }
        let mut index = vec![u32::MAX; grid.len()];
        for (i, p) in points.iter().enumerate() {
            index[grid.linear(p.key)] = i as u32;
        }
        Ok(Self {
            grid,
            points,
            index,
            clipped_samples: 0,
        })
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The point in voxel `key`, if occupied (keys outside the grid are empty).
    pub fn point_at(&self, key: [i64; 3]) -> Option<usize> {
        if key
            .iter()
            .zip(&self.grid.dims)
            .any(|(&k, &d)| k < 0 || k >= d as i64)
        {
            return None;
        }
        let li = self
            .grid
            .linear([key[0] as u32, key[1] as u32, key[2] as u32]);
        let i = self.index[li];
        (i != u32::MAX).then_some(i as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::shapes;

    #[test]
    fn lattice_matches_octomap_for_a_normalised_object() {
        let g = VoxelGrid::cube(Point3::origin(), 1.0, 50);
        assert!((g.voxel_size - 0.04).abs() < 1e-12);
        let c = g.center(g.key_of(&Point3::new(0.01, -0.01, 0.05)).expect("inside"));
        assert!((c - Point3::new(0.02, -0.02, 0.06)).norm() < 1e-12);
    }

    #[test]
    fn a_cube_surface_occupies_its_shell_only() {
        let mesh = shapes::cuboid([1.0, 1.0, 1.0]);
        let set = SurfaceSet::from_mesh(
            &mesh,
            Point3::origin(),
            0.75,
            &SurfaceParams {
                grid: 15,
                samples: 100_000,
                seed: 1,
            },
        )
        .expect("ok");
        // Voxels are 0.1 over [-0.75, 0.75]: faces at ±0.5 lie inside voxels 2 and 12.
        for p in &set.points {
            assert!(p.key.iter().any(|&k| k == 2 || k == 12), "{:?}", p.key);
            assert!(p.key.iter().all(|&k| (2..=12).contains(&k)));
        }
        // Every shell voxel is hit.
        assert_eq!(set.len(), 11 * 11 * 11 - 9 * 9 * 9);
        // Face-centre voxels carry that face's colour and outward normal.
        let i = set.point_at([12, 7, 7]).expect("on +x face");
        assert_eq!(set.points[i].color, [255, 0, 0]);
        assert!((set.points[i].normal - Vector3::x()).norm() < 1e-9);
    }

    #[test]
    fn bad_parameters_are_errors() {
        let mesh = shapes::cuboid([1.0, 1.0, 1.0]);
        assert_eq!(
            SurfaceSet::from_mesh(
                &mesh,
                Point3::origin(),
                1.0,
                &SurfaceParams {
                    grid: 2,
                    ..Default::default()
                }
            )
            .expect_err("an error"),
            SurfaceError::BadGrid(2)
        );
        assert_eq!(
            SurfaceSet::from_mesh(&mesh, Point3::origin(), 0.0, &SurfaceParams::default())
                .expect_err("an error"),
            SurfaceError::BadSize(0.0)
        );
        assert_eq!(
            SurfaceSet::from_mesh(
                &mesh,
                Point3::new(10.0, 0.0, 0.0),
                1.0,
                &SurfaceParams::default()
            )
            .expect_err("an error"),
            SurfaceError::Empty
        );
    }
}
