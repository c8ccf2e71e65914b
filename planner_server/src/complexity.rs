//! Stage 9: point complexity `C(p) ∈ (0, 1]` from PFHRGB entropy.
//!
//! Exactly PCL's `PFHRGBEstimation` (radius search, neighbours strictly closer than the radius,
//! query included): for every ordered pair `(a, b)`, `a ≠ b`, of a point's neighbourhood the
//! Darboux-frame features `f1, f2, f3` and the colour ratios `f5, f6, f7` are binned 5 ways each
//! into a 125-bin geometric and a 125-bin colour histogram; pairs whose frame is undefined
//! (coincident points, or `d × n_a = 0`) are skipped as PCL skips them. Feature arithmetic is in
//! `f32` with Eigen's SSE summation order and binning in `f64`, as PCL does, so the same voxels,
//! normals and colours give the same bins.
//! `C_raw = H(geometric) + H(colour)` (natural-log entropy of each normalised half) and
//! `C = C_raw / max C_raw`, floored at a tiny positive value so every point keeps a requirement of
//! at least one view.
//!
//! Normals are PCA normals over the same radius (PCL `NormalEstimation`), flipped towards the
//! object centre (PCL's default viewpoint for a normalised object), as in the public code.
//! Pair features depend only on the two points, and on a lattice the offset between two
//! neighbours of a query is small, so each point's pair bins are computed once and cached per
//! offset; the histograms then cost one table lookup per ordered pair.

use std::sync::OnceLock;

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};

use crate::surface_set::SurfaceSet;

/// Complexity parameters.
#[derive(Clone, Copy, Debug)]
pub struct ComplexityParams {
    /// Neighbourhood radius in voxels (public code: 0.1 / 0.04 = 2.5).
    pub radius_voxels: f64,
}

impl Default for ComplexityParams {
    fn default() -> Self {
        Self { radius_voxels: 2.5 }
    }
}

/// Complexity of every surface point.
#[derive(Clone, Debug)]
pub struct Complexity {
    /// Normals used for the features (unit, PCL orientation).
    pub normals: Vec<[f32; 3]>,
    /// `H_geo + H_col` per point.
    pub raw: Vec<f64>,
    /// `C(p)` per point, in `(0, 1]`.
    pub normalized: Vec<f64>,
}

/// Smallest complexity assigned (so `⌈α C⌉ ≥ 1` for every point).
pub const MIN_COMPLEXITY: f64 = 1e-6;

/// Integer lattice offsets strictly inside `radius` voxels, the zero offset included.
pub fn neighbour_offsets(radius: f64) -> Vec<[i64; 3]> {
    let r = radius.ceil() as i64;
    let mut out = Vec::new();
    for dx in -r..=r {
        for dy in -r..=r {
            for dz in -r..=r {
                if ((dx * dx + dy * dy + dz * dz) as f64) < radius * radius {
                    out.push([dx, dy, dz]);
                }
            }
        }
    }
    out
}

/// The lattice offsets strictly inside a radius ([`neighbour_offsets`]) with their offsets in a
/// surface set's linear voxel index: a point at least `reach` voxels inside every face of the
/// grid finds its neighbours without a bounds test per offset.
struct Neighbourhood {
    offsets: Vec<[i64; 3]>,
    linear: Vec<isize>,
    /// The largest offset component.
    reach: i64,
}

impl Neighbourhood {
    fn new(surface: &SurfaceSet, radius_voxels: f64) -> Self {
        let offsets = neighbour_offsets(radius_voxels);
        let dims = surface.grid.dims.map(|d| d as isize);
        let linear = offsets
            .iter()
            .map(|o| (o[0] as isize * dims[1] + o[1] as isize) * dims[2] + o[2] as isize)
            .collect();
        let reach = offsets
            .iter()
            .flat_map(|o| o.iter().map(|c| c.abs()))
            .max()
            .unwrap_or(0);
        Self {
            offsets,
            linear,
            reach,
        }
    }

    /// Indices of the points within the radius of point `i` (itself included), in the order
    /// of the offsets.
    fn collect(&self, surface: &SurfaceSet, i: usize, out: &mut Vec<usize>) {
        out.clear();
        let k = surface.points[i].key;
        let inside = k
            .iter()
            .zip(&surface.grid.dims)
            .all(|(&c, &d)| i64::from(c) >= self.reach && i64::from(c) + self.reach < d as i64);
        if inside {
            let at = surface.grid.linear(k);
            for &o in &self.linear {
                let j = surface.index[at.wrapping_add_signed(o)];
                if j != u32::MAX {
                    out.push(j as usize);
                }
            }
            return;
        }
        for o in &self.offsets {
            if let Some(j) = surface.point_at([
                i64::from(k[0]) + o[0],
                i64::from(k[1]) + o[1],
                i64::from(k[2]) + o[2],
            ]) {
                out.push(j);
            }
        }
    }
}

/// PCA normals over the radius neighbourhood, flipped towards `viewpoint`.
pub fn pca_normals(
    surface: &SurfaceSet,
    radius_voxels: f64,
    viewpoint: &Point3<f64>,
) -> Vec<[f32; 3]> {
    let neighbourhood = Neighbourhood::new(surface, radius_voxels);
    let mut nb = Vec::new();
    (0..surface.len())
        .map(|i| {
            neighbourhood.collect(surface, i, &mut nb);
            let p = surface.points[i].position;
            if nb.len() < 3 {
                return [f32::NAN; 3];
            }
            let mean = nb.iter().fold(Vector3::zeros(), |acc, &j| {
                acc + surface.points[j].position.coords
            }) / nb.len() as f64;
            let mut cov = Matrix3::zeros();
            for &j in &nb {
                let d = surface.points[j].position.coords - mean;
                cov += d * d.transpose();
            }
            let eig = SymmetricEigen::new(cov);
            let (k, _) =
                eig.eigenvalues
                    .iter()
                    .enumerate()
                    .fold(
                        (0, f64::INFINITY),
                        |best, (k, &v)| if v < best.1 { (k, v) } else { best },
                    );
            let mut n: Vector3<f64> = eig.eigenvectors.column(k).into();
            if n.dot(&(viewpoint - p)) < 0.0 {
                n = -n;
            }
            [n.x as f32, n.y as f32, n.z as f32]
        })
        .collect()
}

#[inline]
fn dot4(a: [f32; 3], b: [f32; 3]) -> f32 {
    // Eigen's SSE reduction of a Vector4f (4th lane zero): (x + z) + (y + w).
    (a[0] * b[0] + a[2] * b[2]) + (a[1] * b[1])
}

#[inline]
fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[inline]
fn bin5(value: f64) -> u8 {
    // The floor then clamped to 0..=4, without libm's floor: clamping first and truncating
    // gives the same bin for every value (NaN included: 0).
    (5.0 * value).clamp(0.0, 4.0) as u8
}

/// PCL's bin of `f1 = atan2f(y, x)`: `⌊5 (f1 + π) / 2π⌋` clamped to 0..=4, with PCL's rounding.
/// The five bins are sectors of the plane split at ±36° and ±108°; away from those lines and
/// from the ±180° cut, the side of each line decides the bin without the arc tangent.
#[inline]
fn angle_bin(y: f32, x: f32) -> u8 {
    // cos and sin of 36° and 108°.
    const C36: f32 = 0.809_017;
    const S36: f32 = 0.587_785_24;
    const C108: f32 = -0.309_017;
    const S108: f32 = 0.951_056_5;
    // Sign of the cross product with each boundary direction (positive: counter-clockwise
    // of it, within half a turn).
    let l36 = C36 * y - S36 * x;
    let l108 = C108 * y - S108 * x;
    let lm36 = C36 * y + S36 * x;
    let lm108 = C108 * y + S108 * x;
    // Far from every boundary (more than 1e-4 rad; atan2f and the bin arithmetic are exact
    // to well under that), and not at the cut, where the sign of a zero decides.
    let margin = 1e-4 * (x.abs() + y.abs());
    let clear = l36.abs().min(l108.abs()).min(lm36.abs()).min(lm108.abs()) > margin
        && (x > 0.0 || y.abs() > margin);
    if !clear {
        let d_pi = f64::from(1.0f32 / (2.0f32 * std::f32::consts::PI));
        return bin5((f64::from(y.atan2(x)) + std::f64::consts::PI) * d_pi);
    }
    if y >= 0.0 && l108 >= 0.0 {
        4
    } else if l36 >= 0.0 && l108 < 0.0 {
        3
    } else if lm36 >= 0.0 && l36 < 0.0 {
        2
    } else if lm108 >= 0.0 && lm36 < 0.0 {
        1
    } else {
        0
    }
}

/// PCL's pair bins for the ordered pair `(a, b)`: `(geometric bin, colour bin − 125)`, or `None`
/// where PCL skips the pair.
pub fn pair_bins(
    pa: [f32; 3],
    na: [f32; 3],
    ca: [u8; 3],
    pb: [f32; 3],
    nb: [f32; 3],
    cb: [u8; 3],
) -> Option<(u8, u8)> {
    pair_bins_with(ratio_bins(), [pa, na, pb, nb], ca, cb)
}

/// [`pair_bins`] with the colour-ratio table ([`ratio_bins`]) passed in, so the histogram loop
/// looks the table up once instead of once per pair. Forced inline: with two callers the
/// compiler otherwise keeps it a call, which costs that loop more than the lookup.
#[inline(always)]
fn pair_bins_with(
    ratios: &[u8],
    [pa, na, pb, nb]: [[f32; 3]; 4],
    ca: [u8; 3],
    cb: [u8; 3],
) -> Option<(u8, u8)> {
    let d = [pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]];
    let f4 = dot4(d, d).sqrt();
    if f4 == 0.0 {
        return None;
    }
    let f3 = dot4(na, d) / f4;
    let v = cross(d, na);
    let v_norm = dot4(v, v).sqrt();
    if v_norm == 0.0 {
        return None;
    }
    let v = [v[0] / v_norm, v[1] / v_norm, v[2] / v_norm];
    let w = cross(na, v);
    let f2 = dot4(v, nb);
    let i1 = angle_bin(dot4(w, nb), dot4(na, nb));
    let i2 = bin5((f64::from(f2) + 1.0) * 0.5);
    let i3 = bin5((f64::from(f3) + 1.0) * 0.5);
    let c = |k: usize| ratios[usize::from(ca[k]) << 8 | usize::from(cb[k])];
    Some((i1 + 5 * i2 + 25 * i3, c(0) + 5 * c(1) + 25 * c(2)))
}

/// PCL's bin of one channel's colour ratio `f = x / y` (1 where `y = 0`; `−1 / f` where
/// `f > 1`), in `f32` as PCL computes it.
fn ratio_bin(x: u8, y: u8) -> u8 {
    let r = if y != 0 {
        f32::from(x) / f32::from(y)
    } else {
        1.0
    };
    let r = if r > 1.0 { -1.0 / r } else { r };
    bin5((f64::from(r) + 1.0) * 0.5)
}

/// [`ratio_bin`] of every channel pair, at `x << 8 | y`: a pair's colour half is three table
/// reads instead of three divisions and their binning (the same function fills the table).
fn ratio_bins() -> &'static [u8] {
    static TABLE: OnceLock<Vec<u8>> = OnceLock::new();
    TABLE.get_or_init(|| {
        (0..=u8::MAX)
            .flat_map(|x| (0..=u8::MAX).map(move |y| ratio_bin(x, y)))
            .collect()
    })
}

/// Cached pair bins per point `a`, one slot for every offset `b − a` two neighbours of one
/// query can have (the differences of two neighbourhood offsets) that comes after zero in
/// key order: a query's neighbours come in key order (the offsets' order), so each unordered
/// pair is looked up once, at its first point, and its entry holds both orders' bins. Keeping
/// only those slots (a small part of the enclosing cube) keeps the table small enough for the
/// caches, which is what the histogram loop waits on.
struct PairCache {
    reach: i64,
    side: usize,
    /// Compact slot of each offset in the enclosing cube (`u32::MAX`: impossible offset, or one
    /// that does not come after zero).
    slot_of: Vec<u32>,
    slots: usize,
    entries: Vec<u32>,
}

// A cache entry holds, from its low byte up, the geometric and the colour bin of the pair
// `(a, b)` (`a` first in key order) and those of `(b, a)`, each below 125 or `SKIPPED_BIN`
// where PCL skips that order; `NOT_COMPUTED` marks an entry not computed yet.
const NOT_COMPUTED: u32 = u32::MAX;
const SKIPPED_BIN: u8 = u8::MAX - 1;

impl PairCache {
    fn new(points: usize, neighbourhood: &Neighbourhood) -> Self {
        let offsets = &neighbourhood.offsets;
        // Two neighbours of one query differ by at most twice a neighbour's offset.
        let reach = 2 * neighbourhood.reach;
        let side = (2 * reach + 1) as usize;
        let cube = |d: [i64; 3]| {
            ((d[0] + reach) as usize * side + (d[1] + reach) as usize) * side
                + (d[2] + reach) as usize
        };
        let centre = cube([0, 0, 0]);
        let mut slot_of = vec![u32::MAX; side * side * side];
        let mut slots = 0usize;
        for oa in offsets {
            for ob in offsets {
                let at = cube([ob[0] - oa[0], ob[1] - oa[1], ob[2] - oa[2]]);
                // The cube index grows with the offset in key order.
                if at > centre && slot_of[at] == u32::MAX {
                    slot_of[at] = slots as u32;
                    slots += 1;
                }
            }
        }
        Self {
            reach,
            side,
            slot_of,
            slots,
            entries: vec![NOT_COMPUTED; points * slots],
        }
    }

    /// A voxel key's code on the enclosing cube's strides: the cube index of the offset
    /// `kb − ka` is `code(kb) − code(ka) + centre()`, one subtraction per pair.
    fn code(&self, key: [u32; 3]) -> i64 {
        let s = self.side as i64;
        (i64::from(key[0]) * s + i64::from(key[1])) * s + i64::from(key[2])
    }

    /// The cube index of the zero offset.
    fn centre(&self) -> i64 {
        let s = self.side as i64;
        (self.reach * s + self.reach) * s + self.reach
    }
}

/// PFHRGB histograms over one surface set: PCL's float point data, the neighbourhood offsets and
/// the pair-bin cache, shared by every query.
struct Pfhrgb<'a> {
    surface: &'a SurfaceSet,
    normals: &'a [[f32; 3]],
    positions: Vec<[f32; 3]>,
    neighbourhood: Neighbourhood,
    cache: PairCache,
    neighbours: Vec<usize>,
    /// The neighbours' key codes ([`PairCache::code`]).
    codes: Vec<i64>,
}

impl<'a> Pfhrgb<'a> {
    fn new(surface: &'a SurfaceSet, normals: &'a [[f32; 3]], radius_voxels: f64) -> Self {
        let neighbourhood = Neighbourhood::new(surface, radius_voxels);
        Self {
            surface,
            normals,
            positions: surface
                .points
                .iter()
                .map(|p| {
                    [
                        p.position.x as f32,
                        p.position.y as f32,
                        p.position.z as f32,
                    ]
                })
                .collect(),
            cache: PairCache::new(surface.len(), &neighbourhood),
            neighbourhood,
            neighbours: Vec::new(),
            codes: Vec::new(),
        }
    }

    /// Pair counts of query `q` over its neighbours with defined normals; `false` (and an empty
    /// histogram) when the query's own normal is undefined.
    fn histogram(&mut self, q: usize, hist: &mut [u32; 250]) -> bool {
        hist.fill(0);
        let finite = |n: &[f32; 3]| n.iter().all(|c| c.is_finite());
        if !finite(&self.normals[q]) {
            return false;
        }
        self.neighbourhood
            .collect(self.surface, q, &mut self.neighbours);
        let normals = self.normals;
        self.neighbours.retain(|&j| finite(&normals[j]));
        let surface_points = &self.surface.points;
        self.codes.clear();
        self.codes.extend(
            self.neighbours
                .iter()
                .map(|&j| self.cache.code(surface_points[j].key)),
        );
        // The pair cache's slots are for offsets after zero only.
        debug_assert!(
            self.codes.windows(2).all(|w| w[0] < w[1]),
            "neighbours in key order"
        );
        let centre = self.cache.centre();
        let slots = self.cache.slots;
        let ratios = ratio_bins();
        // Counts per byte of the cached entry, so no count needs a test: the bins below 125 are
        // PCL's, and a skipped pair's bytes land above them. A point paired with itself (PCL
        // skips it) is never looked up.
        // The two orders of a pair count into separate tables (summed at the end), so a pair
        // whose orders share a bin does not wait on its own first increment.
        let mut geometric = [[0u32; 256]; 2];
        let mut colour = [[0u32; 256]; 2];
        for (i, (&a, &code_a)) in self.neighbours.iter().zip(&self.codes).enumerate() {
            let to_slot = centre - code_a;
            let row = &mut self.cache.entries[a * slots..(a + 1) * slots];
            // The neighbours after `a` in key order: `b − a` comes after zero.
            for (&b, &code_b) in self.neighbours[i + 1..].iter().zip(&self.codes[i + 1..]) {
                let slot = self.cache.slot_of[(code_b + to_slot) as usize] as usize;
                let mut entry = row[slot];
                if entry == NOT_COMPUTED {
                    let bins = |p: usize, q: usize| {
                        let points = [self.positions[p], normals[p], self.positions[q], normals[q]];
                        pair_bins_with(
                            ratios,
                            points,
                            surface_points[p].color,
                            surface_points[q].color,
                        )
                        .unwrap_or((SKIPPED_BIN, SKIPPED_BIN))
                    };
                    let ((g_ab, c_ab), (g_ba, c_ba)) = (bins(a, b), bins(b, a));
                    entry = u32::from_le_bytes([g_ab, c_ab, g_ba, c_ba]);
                    row[slot] = entry;
                }
                let [g_ab, c_ab, g_ba, c_ba] = entry.to_le_bytes();
                geometric[0][usize::from(g_ab)] += 1;
                colour[0][usize::from(c_ab)] += 1;
                geometric[1][usize::from(g_ba)] += 1;
                colour[1][usize::from(c_ba)] += 1;
            }
        }
        for (h, (ab, ba)) in hist[..125]
            .iter_mut()
            .zip(geometric[0].iter().zip(&geometric[1]))
        {
            *h = ab + ba;
        }
        for (h, (ab, ba)) in hist[125..].iter_mut().zip(colour[0].iter().zip(&colour[1])) {
            *h = ab + ba;
        }
        true
    }
}

fn entropy(counts: &[u32]) -> f64 {
    let total: u64 = counts.iter().map(|&c| u64::from(c)).sum();
    if total == 0 {
        return 0.0;
    }
    let t = total as f64;
    -counts
        .iter()
        .filter(|&&c| c > 0)
        .map(|&c| {
            let q = f64::from(c) / t;
            q * q.ln()
        })
        .sum::<f64>()
}

/// PFHRGB pair counts (250 bins) for the given query points, with the given normals.
/// PCL's histogram values are these counts × `100 / (k (k − 1) / 2)`.
pub fn pfhrgb_counts(
    surface: &SurfaceSet,
    normals: &[[f32; 3]],
    radius_voxels: f64,
    queries: &[usize],
) -> Vec<[u32; 250]> {
    let mut pfhrgb = Pfhrgb::new(surface, normals, radius_voxels);
    queries
        .iter()
        .map(|&q| {
            let mut h = [0u32; 250];
            pfhrgb.histogram(q, &mut h);
            h
        })
        .collect()
}

/// Complexity with the given normals (e.g. from a golden file).
pub fn complexity_with_normals(
    surface: &SurfaceSet,
    normals: Vec<[f32; 3]>,
    params: &ComplexityParams,
) -> Complexity {
    let mut hist = [0u32; 250];
    let raw: Vec<f64> = {
        let mut pfhrgb = Pfhrgb::new(surface, &normals, params.radius_voxels);
        (0..surface.len())
            .map(|i| {
                if pfhrgb.histogram(i, &mut hist) {
                    entropy(&hist[..125]) + entropy(&hist[125..])
                } else {
                    0.0
                }
            })
            .collect()
    };
    let max = raw.iter().copied().fold(0.0, f64::max);
    let normalized = raw
        .iter()
        .map(|&r| {
            if max > 0.0 {
                (r / max).max(MIN_COMPLEXITY)
            } else {
                1.0
            }
        })
        .collect();
    Complexity {
        normals,
        raw,
        normalized,
    }
}

/// Stage 9 on a surface set: PCA normals flipped towards `center`, then PFHRGB entropy.
pub fn complexity(
    surface: &SurfaceSet,
    center: &Point3<f64>,
    params: &ComplexityParams,
) -> Complexity {
    let normals = pca_normals(surface, params.radius_voxels, center);
    complexity_with_normals(surface, normals, params)
}

/// `⌈α C(p)⌉`, robust to rounding (`α C` within 1e-9 of an integer counts as that integer).
pub fn requirement(alpha: f64, c: f64) -> u32 {
    (alpha * c - 1e-9).ceil().max(0.0) as u32
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::surface_set::VoxelGrid;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn patch(color: impl Fn(i64, i64) -> [u8; 3], height: impl Fn(i64, i64) -> i64) -> SurfaceSet {
        let grid = VoxelGrid::cube(Point3::origin(), 1.0, 50);
        let mut pts = Vec::new();
        for x in 15..35i64 {
            for y in 15..35i64 {
                let key = [x as u32, y as u32, (25 + height(x, y)) as u32];
                pts.push((grid.center(key), color(x, y), Vector3::zeros()));
            }
        }
        SurfaceSet::from_points(grid, &pts).expect("points")
    }

    #[test]
    fn neighbourhoods_are_the_points_at_every_offset_near_the_grid_faces_too() {
        // Points on the grid's faces, edges and corners (the checked path) and inside it (the
        // unchecked one), against a lookup of every offset.
        let grid = VoxelGrid::cube(Point3::origin(), 1.0, 9);
        let mut pts = Vec::new();
        for x in 0..9u32 {
            for y in 0..9u32 {
                for z in 0..9u32 {
                    if (x * 7 + y * 3 + z * 5) % 4 != 0 {
                        pts.push((grid.center([x, y, z]), [0, 0, 0], Vector3::zeros()));
                    }
                }
            }
        }
        let surface = SurfaceSet::from_points(grid, &pts).expect("points");
        let neighbourhood = Neighbourhood::new(&surface, 2.5);
        let mut got = Vec::new();
        for i in 0..surface.len() {
            neighbourhood.collect(&surface, i, &mut got);
            let k = surface.points[i].key.map(i64::from);
            let expected: Vec<usize> = neighbour_offsets(2.5)
                .iter()
                .filter_map(|o| surface.point_at([k[0] + o[0], k[1] + o[1], k[2] + o[2]]))
                .collect();
            assert_eq!(got, expected, "point {i} at {k:?}");
        }
    }

    #[test]
    fn flat_uniform_patch_is_simple_and_noisy_multicolour_patch_is_complex() {
        let flat = patch(|_, _| [200, 100, 50], |_, _| 0);
        let c_flat = complexity(
            &flat,
            &Point3::new(0.0, 0.0, -1.0),
            &ComplexityParams::default(),
        );
        // Flat: every pair has the same normal; colour ratios are all 1.
        let centre = flat.point_at([25, 25, 25]).expect("centre");
        assert!(c_flat.raw[centre] < 1.0, "{}", c_flat.raw[centre]);
        let colour_hist = pfhrgb_counts(&flat, &c_flat.normals, 2.5, &[centre]);
        assert_eq!(
            colour_hist[0][125..].iter().filter(|&&c| c > 0).count(),
            1,
            "one colour bin"
        );

        // Hash-like pseudo-random colours and heights.
        let h = |x: i64, y: i64| ((x * 73856093) ^ (y * 19349663)).rem_euclid(1000);
        let noisy = patch(
            |x, y| {
                let v = h(x, y);
                [
                    (v * 7 % 256) as u8,
                    (v * 13 % 256) as u8,
                    (v * 29 % 256) as u8,
                ]
            },
            |x, y| h(x, y) % 3 - 1,
        );
        let c_noisy = complexity(
            &noisy,
            &Point3::new(0.0, 0.0, -1.0),
            &ComplexityParams::default(),
        );
        let centre_noisy = noisy
            .points
            .iter()
            .position(|p| p.key[0] == 25 && p.key[1] == 25)
            .expect("centre");
        assert!(
            c_noisy.raw[centre_noisy] > c_flat.raw[centre] + 3.0,
            "{} vs {}",
            c_noisy.raw[centre_noisy],
            c_flat.raw[centre]
        );
        assert!(c_noisy.normalized.iter().all(|&c| c > 0.0 && c <= 1.0));
    }

    #[test]
    fn hand_computed_pair() {
        // a at origin with normal +z, b one voxel along +x with the same normal and colours 2:1.
        let (g, c) = pair_bins(
            [0.0; 3],
            [0.0, 0.0, 1.0],
            [100, 50, 0],
            [0.04, 0.0, 0.0],
            [0.0, 0.0, 1.0],
            [50, 100, 0],
        )
        .expect("defined");
        // f3 = n·d/|d| = 0 → bin 2; v = d × n = (0, −0.04·1, 0) → (0,−1,0); f2 = v·n_b = 0 → bin 2;
        // w = n × v = (1, 0, 0); f1 = atan2(0, 1) = 0 → bin ⌊5·0.5⌋ = 2.
        assert_eq!(g, 2 + 5 * 2 + 25 * 2);
        // R: 100/50 = 2 > 1 → −0.5 → bin ⌊5·0.25⌋ = 1; G: 0.5 → bin 3; B: 0/0 → 1.0 → bin 4 (clamped).
        assert_eq!(c, 1 + 5 * 3 + 25 * 4);
        // Normal parallel to the offset: undefined frame, skipped.
        assert!(pair_bins(
            [0.0; 3],
            [1.0, 0.0, 0.0],
            [1; 3],
            [0.04, 0.0, 0.0],
            [0.0, 0.0, 1.0],
            [1; 3]
        )
        .is_none());
    }

    #[test]
    fn bins_are_the_clamped_floor() {
        for value in [
            -3.0f64, -0.5, -0.0, 0.0, 0.1999, 0.2, 0.5, 0.7999, 0.8, 0.99, 1.0, 1.2, 9.0,
        ] {
            let expected = (5.0 * value).floor().clamp(0.0, 4.0) as u8;
            assert_eq!(bin5(value), expected, "{value}");
        }
        assert_eq!(bin5(f64::NAN), 0);
        assert_eq!(bin5(f64::INFINITY), 4);
        assert_eq!(bin5(f64::NEG_INFINITY), 0);
    }

    #[test]
    fn the_angle_bin_equals_the_binned_arc_tangent() {
        let exact = |y: f32, x: f32| {
            let d_pi = f64::from(1.0f32 / (2.0f32 * std::f32::consts::PI));
            bin5((f64::from(y.atan2(x)) + std::f64::consts::PI) * d_pi)
        };
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut cases: Vec<(f32, f32)> = (0..200_000)
            .map(|_| (rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)))
            .collect();
        // On and next to each bin boundary and the ±180° cut, at several lengths.
        for k in 0..=10 {
            let boundary = -std::f64::consts::PI + std::f64::consts::TAU * f64::from(k) / 10.0;
            for offset in [-1e-3, -1e-4, -2e-5, -1e-7, 0.0, 1e-7, 2e-5, 1e-4, 1e-3] {
                for length in [1e-3f64, 0.3, 1.0, 7.0] {
                    let a = boundary + offset;
                    cases.push(((length * a.sin()) as f32, (length * a.cos()) as f32));
                }
            }
        }
        for special in [
            0.0f32,
            -0.0,
            1.0,
            -1.0,
            f32::NAN,
            f32::INFINITY,
            f32::MIN_POSITIVE,
        ] {
            for other in [0.0f32, -0.0, 1.0, -1.0, f32::NAN, 1e-30] {
                cases.push((special, other));
                cases.push((other, special));
            }
        }
        for (y, x) in cases {
            assert_eq!(angle_bin(y, x), exact(y, x), "atan2({y}, {x})");
        }
    }

    #[test]
    fn offsets_are_strictly_inside() {
        let o = neighbour_offsets(2.5);
        assert!(o.contains(&[0, 0, 0]) && o.contains(&[2, 1, 0]) && !o.contains(&[2, 2, 0]));
        assert_eq!(
            o.len(),
            neighbour_offsets(2.5)
                .iter()
                .filter(|v| v[0] * v[0] + v[1] * v[1] + v[2] * v[2] < 7)
                .count()
        );
    }

    #[test]
    fn requirement_rounds_up_robustly() {
        assert_eq!(requirement(6.0, 0.5), 3);
        assert_eq!(requirement(6.0, 0.5000001), 4);
        assert_eq!(requirement(6.0, MIN_COMPLEXITY), 1);
        assert_eq!(requirement(10.0, 1.0), 10);
    }
}
