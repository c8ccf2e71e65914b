//! Coloured triangle meshes and the colour lookup every stage shares.
//!
//! Colour precedence at a surface point: the material's texture at the point's UV, else the
//! vertex colours, else the material's diffuse colour, else a uniform default grey (then the
//! object's complexity is geometric only).

use std::sync::Arc;

use nalgebra::{Point3, Similarity3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The uniform colour used when a mesh carries none (linear RGB in `[0, 1]`).
pub const DEFAULT_COLOR: [f32; 3] = [0.7, 0.7, 0.7];

/// An RGB8 texture. UV `(0, 0)` is the bottom-left corner (OBJ / OpenGL convention); UVs outside
/// `[0, 1]` repeat.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Texture {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major RGB8, top row first, `3 * width * height` bytes.
    pub rgb: Vec<u8>,
}

impl Texture {
    /// Bilinear sample at `uv`, as linear RGB in `[0, 1]`.
    pub fn sample(&self, uv: [f32; 2]) -> [f32; 3] {
        let w = self.width as usize;
        let h = self.height as usize;
        if w == 0
            || h == 0
            || self.rgb.len() < 3 * w * h
            || !(uv[0].is_finite() && uv[1].is_finite())
        {
            return DEFAULT_COLOR;
        }
        // No libm floor and no integer division: u, v ∈ [0, 1] after the wrap, so the texel
        // coordinates are at least −0.5 and the neighbours at most one texel outside.
        let u = uv[0] - fast_floor(uv[0]);
        let v = uv[1] - fast_floor(uv[1]);
        let (x0, fx) = texel_below(u * w as f32 - 0.5);
        let (y0, fy) = texel_below((1.0 - v) * h as f32 - 0.5);
        let (x0, x1) = texel_pair(x0, w);
        let (y0, y1) = texel_pair(y0, h);
        // Bytes become floats by a table read: the same values as the conversion, without the
        // conversion instruction's dependency on its previous register contents.
        let texel = |row: usize, col: usize| -> [f32; 3] {
            let at = 3 * (row * w + col);
            let p = &self.rgb[at..at + 3];
            [0, 1, 2].map(|c| BYTE_AS_F32[usize::from(p[c])])
        };
        let (c00, c10, c01, c11) = (texel(y0, x0), texel(y0, x1), texel(y1, x0), texel(y1, x1));
        let mut out = [0.0; 3];
        for (c, o) in out.iter_mut().enumerate() {
            let top = c00[c] * (1.0 - fx) + c10[c] * fx;
            let bottom = c01[c] * (1.0 - fx) + c11[c] * fx;
            *o = (top * (1.0 - fy) + bottom * fy) * (1.0 / 255.0);
        }
        out
    }
}

/// For `x ≥ −0.5`: `⌊x⌋` (so −1 or more) and `x − ⌊x⌋`; below zero the floor is −1, above it
/// the truncation.
#[inline]
fn texel_below(x: f32) -> (i64, f32) {
    let k = if x < 0.0 { -1 } else { x as i64 };
    (k, x - k as f32)
}

/// Texel `k ∈ [−1, n − 1]` and the next one, wrapped into `[0, n)` (textures repeat).
#[inline]
fn texel_pair(k: i64, n: usize) -> (usize, usize) {
    if k < 0 {
        (n - 1, 0)
    } else {
        let k = k as usize;
        (k, if k + 1 == n { 0 } else { k + 1 })
    }
}

/// Every byte value as `f32` (exact).
static BYTE_AS_F32: [f32; 256] = {
    let mut table = [0.0; 256];
    let mut i = 0;
    while i < 256 {
        table[i] = i as f32;
        i += 1;
    }
    table
};

/// A texel index at most one texel outside `[0, n)` wrapped into it (textures repeat); the
/// samplers' neighbours never reach further, so a comparison replaces the division.
#[inline]
pub fn wrap_texel(i: i64, n: usize) -> usize {
    if i < 0 {
        n - 1
    } else if i as usize >= n {
        i as usize - n
    } else {
        i as usize
    }
}

/// `floor` without a libm call on targets lacking SSE4.1 (exact for |x| < 2²³, the only range
/// texture coordinates are meaningful in); the texture samplers' hot path.
#[inline]
pub fn fast_floor(x: f32) -> f32 {
    if x.abs() >= 8_388_608.0 {
        return x;
    }
    let t = x as i32 as f32;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

/// Where a triangle's colour comes from.
#[derive(Clone, Copy, Debug)]
pub enum TriangleColorRule<'a> {
    /// Sampled from the texture at the interpolated UV.
    Texture(&'a Arc<Texture>),
    /// Interpolated vertex colours.
    VertexColors,
    /// One colour (the material's, or the default grey).
    Flat([f32; 3]),
}

/// A surface material: a diffuse colour and an optional diffuse texture.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Material {
    /// Name from the source file.
    pub name: String,
    /// Diffuse colour, linear RGB in `[0, 1]`.
    pub diffuse: [f32; 3],
    /// Diffuse texture, shared between meshes that use the same image.
    pub texture: Option<Arc<Texture>>,
}

/// Where a mesh's colours come from (highest precedence present).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ColorSource {
    /// A UV texture.
    Texture,
    /// Per-vertex colours.
    VertexColor,
    /// Material diffuse colours.
    Material,
    /// Nothing: the uniform default.
    Uniform,
}

/// Whether every colour channel is a finite number in `[0, 1]` (the range of linear RGB
/// vertex colours on the wire and in [`Mesh::vertex_colors`]).
pub fn colors_in_unit_range(colors: &[[f32; 3]]) -> bool {
    colors
        .iter()
        .flatten()
        .all(|c| c.is_finite() && (0.0..=1.0).contains(c))
}

/// A triangle mesh with optional UVs, vertex colours and per-triangle materials.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<Point3<f64>>,
    /// Triangles as vertex indices, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
    /// Per-vertex texture coordinates; empty when the mesh has none.
    pub tex_coords: Vec<[f32; 2]>,
    /// Per-vertex linear RGB colours in `[0, 1]`; empty when the mesh has none.
    pub vertex_colors: Vec<[f32; 3]>,
    /// Material index per triangle; empty means every triangle uses material 0 (if any).
    pub triangle_materials: Vec<u32>,
    /// Materials referenced by `triangle_materials`.
    pub materials: Vec<Material>,
}

/// One point sampled on a mesh surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceSample {
    /// Position.
    pub position: Point3<f64>,
    /// Unit face normal (from the winding order).
    pub normal: Vector3<f64>,
    /// Linear RGB in `[0, 1]`.
    pub color: [f32; 3],
}

/// Why a mesh is unusable.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MeshError {
    /// No triangles.
    #[error("the mesh has no triangles")]
    Empty,
    /// A triangle refers to a vertex that does not exist.
    #[error("triangle {triangle} refers to vertex {index}, but the mesh has {vertices} vertices")]
    IndexOutOfRange {
        /// Triangle number.
        triangle: usize,
        /// The bad index.
        index: u32,
        /// Number of vertices.
        vertices: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("vertex {0} has a non-finite coordinate")]
    NonFinite(usize),
    /// Per-vertex or per-triangle arrays have the wrong length.
    #[error("{what} has {got} entries, expected {expected}")]
    LengthMismatch {
        /// Which array.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The length it must have.
        expected: usize,
    },
    /// A triangle uses a material that does not exist.
    #[error("triangle {triangle} uses material {material}, but there are {materials}")]
    MaterialOutOfRange {
        /// Triangle number.
        triangle: usize,
        /// The bad material.
        material: u32,
        /// Number of materials.
        materials: usize,
    },
    /// All triangles have zero area.
    #[error("the mesh has zero surface area")]
    ZeroArea,
}

impl Mesh {
    /// Checks indices, lengths and finiteness; every loader and receiver calls this.
    pub fn validate(&self) -> Result<(), MeshError> {
        if self.triangles.is_empty() {
            return Err(MeshError::Empty);
        }
        let n = self.positions.len();
        if let Some(i) = self
            .positions
            .iter()
            .position(|p| !p.coords.iter().all(|c| c.is_finite()))
        {
            return Err(MeshError::NonFinite(i));
        }
        for (t, tri) in self.triangles.iter().enumerate() {
            for &index in tri {
                if index as usize >= n {
                    return Err(MeshError::IndexOutOfRange {
                        triangle: t,
                        index,
                        vertices: n,
                    });
                }
            }
        }
        for (what, got) in [
            ("tex_coords", self.tex_coords.len()),
            ("vertex_colors", self.vertex_colors.len()),
        ] {
            if got != 0 && got != n {
                return Err(MeshError::LengthMismatch {
                    what,
                    got,
                    expected: n,
                });
            }
        }
        if !self.triangle_materials.is_empty() {
            if self.triangle_materials.len() != self.triangles.len() {
                return Err(MeshError::LengthMismatch {
                    what: "triangle_materials",
                    got: self.triangle_materials.len(),
                    expected: self.triangles.len(),
                });
            }
            if let Some((t, &m)) = self
                .triangle_materials
                .iter()
                .enumerate()
                .find(|(_, &m)| m as usize >= self.materials.len())
            {
                return Err(MeshError::MaterialOutOfRange {
                    triangle: t,
                    material: m,
                    materials: self.materials.len(),
                });
            }
        }
        if self.surface_area() <= 0.0 {
            return Err(MeshError::ZeroArea);
        }
        Ok(())
    }

    /// Mean of the vertex positions (the paper's normalisation centre).
    pub fn vertex_centroid(&self) -> Point3<f64> {
        let sum = self
            .positions
            .iter()
            .fold(Vector3::zeros(), |acc, p| acc + p.coords);
        Point3::from(sum / self.positions.len().max(1) as f64)
    }

    /// Axis-aligned bounds `(min, max)` of the vertices referenced by triangles.
    pub fn bounds(&self) -> (Point3<f64>, Point3<f64>) {
        let mut lo = Point3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY);
        let mut hi = Point3::new(f64::NEG_INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
        for tri in &self.triangles {
            for &i in tri {
                let p = self.positions[i as usize];
                lo = lo.inf(&p);
                hi = hi.sup(&p);
            }
        }
        (lo, hi)
    }

    /// The three corners of a triangle.
    pub fn corners(&self, triangle: usize) -> [Point3<f64>; 3] {
        let [a, b, c] = self.triangles[triangle];
        [
            self.positions[a as usize],
            self.positions[b as usize],
            self.positions[c as usize],
        ]
    }

    /// Twice-area-weighted (unnormalised) normal of a triangle.
    pub fn triangle_cross(&self, triangle: usize) -> Vector3<f64> {
        let [a, b, c] = self.corners(triangle);
        (b - a).cross(&(c - a))
    }

    /// Total surface area.
    pub fn surface_area(&self) -> f64 {
        (0..self.triangles.len())
            .map(|t| 0.5 * self.triangle_cross(t).norm())
            .sum()
    }

    /// Which colour source the lookup will use.
    pub fn color_source(&self) -> ColorSource {
        let textured =
            !self.tex_coords.is_empty() && self.materials.iter().any(|m| m.texture.is_some());
        if textured {
            ColorSource::Texture
        } else if !self.vertex_colors.is_empty() {
            ColorSource::VertexColor
        } else if !self.materials.is_empty() {
            ColorSource::Material
        } else {
            ColorSource::Uniform
        }
    }

    /// The material of a triangle, if the mesh has materials.
    pub fn material_of(&self, triangle: usize) -> Option<&Material> {
        let m = self.triangle_materials.get(triangle).copied().unwrap_or(0) as usize;
        self.materials.get(m)
    }

    /// Where one triangle's colour comes from, following the precedence in the module
    /// documentation (the renderer and [`Mesh::color_at`] share this rule).
    pub fn triangle_color_rule(&self, triangle: usize) -> TriangleColorRule<'_> {
        let material = self.material_of(triangle);
        if let Some(texture) = material.and_then(|m| m.texture.as_ref()) {
            if !self.tex_coords.is_empty() {
                // OBJ multiplies map_Kd by Kd; files in the wild use Kd = 0.64 or 0.8 with
                // textures meant to be seen as is, so the texture alone is used.
                return TriangleColorRule::Texture(texture);
            }
        }
        if !self.vertex_colors.is_empty() {
            return TriangleColorRule::VertexColors;
        }
        TriangleColorRule::Flat(material.map_or(DEFAULT_COLOR, |m| m.diffuse))
    }

    /// Colour at barycentric coordinates `bary` (weights of the three corners) of a triangle,
    /// following the precedence in the module documentation.
    pub fn color_at(&self, triangle: usize, bary: [f64; 3]) -> [f32; 3] {
        self.color_with(&self.triangle_color_rule(triangle), triangle, bary)
    }

    /// [`Mesh::color_at`] with the triangle's colour rule already looked up.
    fn color_with(
        &self,
        rule: &TriangleColorRule<'_>,
        triangle: usize,
        bary: [f64; 3],
    ) -> [f32; 3] {
        let tri = self.triangles[triangle];
        match *rule {
            TriangleColorRule::Texture(texture) => {
                let mut uv = [0.0f32; 2];
                for (k, &i) in tri.iter().enumerate() {
                    let t = self.tex_coords[i as usize];
                    uv[0] += bary[k] as f32 * t[0];
                    uv[1] += bary[k] as f32 * t[1];
                }
                texture.sample(uv)
            }
            TriangleColorRule::VertexColors => {
                let mut c = [0.0f32; 3];
                for (k, &i) in tri.iter().enumerate() {
                    let vc = self.vertex_colors[i as usize];
                    for ch in 0..3 {
                        c[ch] += bary[k] as f32 * vc[ch];
                    }
                }
                c
            }
            TriangleColorRule::Flat(c) => c,
        }
    }

    /// One colour per vertex: the mean over the vertex's triangles of the colour at that corner
    /// (texture at the vertex's UV, vertex colour, material or default). For meshes that must
    /// travel without textures (the proxy reply); detail between vertices is lost.
    pub fn baked_vertex_colors(&self) -> Vec<[f32; 3]> {
        let mut sum = vec![[0.0f32; 3]; self.positions.len()];
        let mut count = vec![0u32; self.positions.len()];
        for (t, tri) in self.triangles.iter().enumerate() {
            for (k, &i) in tri.iter().enumerate() {
                let mut bary = [0.0; 3];
                bary[k] = 1.0;
                let c = self.color_at(t, bary);
                let (s, n) = (&mut sum[i as usize], &mut count[i as usize]);
                for ch in 0..3 {
                    s[ch] += c[ch];
                }
                *n += 1;
            }
        }
        sum.iter()
            .zip(&count)
            .map(|(s, &n)| {
                if n == 0 {
                    DEFAULT_COLOR
                } else {
                    s.map(|v| v / n as f32)
                }
            })
            .collect()
    }

    /// Applies a similarity transform to the positions (in place).
    pub fn transform(&mut self, to_from_mesh: &Similarity3<f64>) {
        for p in &mut self.positions {
            *p = to_from_mesh * *p;
        }
    }

    /// A transformed copy.
    pub fn transformed(&self, to_from_mesh: &Similarity3<f64>) -> Mesh {
        let mut m = self.clone();
        m.transform(to_from_mesh);
        m
    }

    /// Materials and a per-triangle material index for every triangle, with a default grey
    /// material when the mesh has none.
    fn explicit_materials(&self) -> (Vec<Material>, Vec<u32>) {
        let materials = if self.materials.is_empty() {
            vec![Material {
                name: "default".into(),
                diffuse: DEFAULT_COLOR,
                texture: None,
            }]
        } else {
            self.materials.clone()
        };
        let per_triangle = if self.triangle_materials.is_empty() {
            vec![0; self.triangles.len()]
        } else {
            self.triangle_materials.clone()
        };
        (materials, per_triangle)
    }

    /// Appends another mesh; materials are concatenated and per-vertex arrays padded so both
    /// halves keep their colours.
    pub fn append(&mut self, other: &Mesh) {
        if self.triangles.is_empty() && self.positions.is_empty() {
            *self = other.clone();
            return;
        }
        let base = self.positions.len() as u32;
        let (mut materials, mut per_triangle) = self.explicit_materials();
        let (other_materials, other_per_triangle) = other.explicit_materials();
        let material_base = materials.len() as u32;
        materials.extend(other_materials);
        per_triangle.extend(other_per_triangle.iter().map(|m| m + material_base));

        let pad_uv = |m: &Mesh| {
            if m.tex_coords.is_empty() {
                vec![[0.0; 2]; m.positions.len()]
            } else {
                m.tex_coords.clone()
            }
        };
        if !self.tex_coords.is_empty() || !other.tex_coords.is_empty() {
            let mut uv = pad_uv(self);
            uv.extend(pad_uv(other));
            self.tex_coords = uv;
        }
        let pad_color = |m: &Mesh| {
            if m.vertex_colors.is_empty() {
                let fill = m.materials.first().map_or(DEFAULT_COLOR, |mat| mat.diffuse);
                vec![fill; m.positions.len()]
            } else {
                m.vertex_colors.clone()
            }
        };
        if !self.vertex_colors.is_empty() || !other.vertex_colors.is_empty() {
            let mut colors = pad_color(self);
            colors.extend(pad_color(other));
            self.vertex_colors = colors;
        }
        self.positions.extend_from_slice(&other.positions);
        self.triangles.extend(
            other
                .triangles
                .iter()
                .map(|t| [t[0] + base, t[1] + base, t[2] + base]),
        );
        self.materials = materials;
        self.triangle_materials = per_triangle;
    }

    /// Draws `count` points uniformly over the surface (area-weighted), deterministically for a
    /// given seed, each with its face normal and colour.
    pub fn sample_surface(&self, count: usize, seed: u64) -> Vec<SurfaceSample> {
        let mut out = Vec::with_capacity(count);
        self.for_each_surface_sample(count, seed, |s| out.push(*s));
        out
    }

    /// The samples of [`Mesh::sample_surface`], in the same order, handed to `visit` one at a
    /// time instead of collected (the surface set voxelises half a million of them as they
    /// come, without holding them all).
    pub fn for_each_surface_sample(
        &self,
        count: usize,
        seed: u64,
        mut visit: impl FnMut(&SurfaceSample),
    ) {
        let mut cumulative = Vec::with_capacity(self.triangles.len());
        let mut normals = Vec::with_capacity(self.triangles.len());
        let mut total = 0.0;
        for t in 0..self.triangles.len() {
            let cross = self.triangle_cross(t);
            total += 0.5 * cross.norm();
            cumulative.push(total);
            normals.push(cross.try_normalize(0.0).unwrap_or_else(Vector3::z));
        }
        if total <= 0.0 || count == 0 {
            return;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // Stratified over the cumulative area: one sample per equal-area slot keeps small
        // triangles from being missed by chance and makes the sampling nearly blue-noise.
        let slot = total / count as f64;
        let mut tri = 0usize;
        let mut rule = self.triangle_color_rule(0);
        let mut corners = self.corners(0);
        for k in 0..count {
            let target = (k as f64 + rng.random::<f64>()) * slot;
            let before = tri;
            while tri + 1 < cumulative.len() && cumulative[tri] < target {
                tri += 1;
            }
            if tri != before {
                rule = self.triangle_color_rule(tri);
                corners = self.corners(tri);
            }
            let (mut r1, mut r2) = (rng.random::<f64>(), rng.random::<f64>());
            if r1 + r2 > 1.0 {
                r1 = 1.0 - r1;
                r2 = 1.0 - r2;
            }
            let bary = [1.0 - r1 - r2, r1, r2];
            let [a, b, c] = corners;
            let position =
                Point3::from(a.coords * bary[0] + b.coords * bary[1] + c.coords * bary[2]);
            visit(&SurfaceSample {
                position,
                normal: normals[tri],
                color: self.color_with(&rule, tri, bary),
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes;

    #[test]
    fn validation_rejects_bad_indices_and_nan() {
        let mut m = shapes::cuboid([1.0, 1.0, 1.0]);
        assert!(m.validate().is_ok());
        m.triangles[0][1] = 999;
        assert!(matches!(
            m.validate(),
            Err(MeshError::IndexOutOfRange { .. })
        ));
        let mut m = shapes::cuboid([1.0, 1.0, 1.0]);
        m.positions[0].x = f64::NAN;
        assert_eq!(m.validate(), Err(MeshError::NonFinite(0)));
        assert_eq!(Mesh::default().validate(), Err(MeshError::Empty));
    }

    /// The sampler before its texel arithmetic was shortened: the same sums in the same order.
    fn reference_sample(t: &Texture, uv: [f32; 2]) -> [f32; 3] {
        let (w, h) = (t.width as usize, t.height as usize);
        let u = uv[0] - fast_floor(uv[0]);
        let v = uv[1] - fast_floor(uv[1]);
        let x = u * w as f32 - 0.5;
        let y = (1.0 - v) * h as f32 - 0.5;
        let (x0f, y0f) = (fast_floor(x), fast_floor(y));
        let (fx, fy) = (x - x0f, y - y0f);
        let (x0, x1) = (wrap_texel(x0f as i64, w), wrap_texel(x0f as i64 + 1, w));
        let (y0, y1) = (wrap_texel(y0f as i64, h), wrap_texel(y0f as i64 + 1, h));
        let at = |row: usize, col: usize, c: usize| f32::from(t.rgb[3 * (row * w + col) + c]);
        [0, 1, 2].map(|c| {
            let top = at(y0, x0, c) * (1.0 - fx) + at(y0, x1, c) * fx;
            let bottom = at(y1, x0, c) * (1.0 - fx) + at(y1, x1, c) * fx;
            (top * (1.0 - fy) + bottom * fy) * (1.0 / 255.0)
        })
    }

    #[test]
    fn texture_sampling_gives_the_reference_bits_at_any_uv() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for (width, height) in [(1u32, 1u32), (2, 1), (7, 5), (64, 33)] {
            let t = Texture {
                width,
                height,
                rgb: (0..3 * width * height)
                    .map(|_| rng.random::<u8>())
                    .collect(),
            };
            let edges = [0.0f32, 1.0, -1.0, 0.5, -1e-9, 1.0 - 1e-7, 3.0, -2.5];
            for k in 0..4000 {
                let uv = if k < edges.len() * edges.len() {
                    [edges[k % edges.len()], edges[k / edges.len()]]
                } else {
                    [rng.random_range(-4.0..4.0), rng.random_range(-4.0..4.0)]
                };
                let (ours, theirs) = (t.sample(uv), reference_sample(&t, uv));
                assert_eq!(ours.map(f32::to_bits), theirs.map(f32::to_bits), "{uv:?}");
            }
        }
    }

    #[test]
    fn texture_sampling_is_bilinear_with_v_up() {
        // 2×1 texture: left red, right blue; the top row is v = 1.
        let t = Texture {
            width: 2,
            height: 1,
            rgb: vec![255, 0, 0, 0, 0, 255],
        };
        let left = t.sample([0.25, 0.5]);
        assert!((left[0] - 1.0).abs() < 1e-6 && left[2].abs() < 1e-6);
        let mid = t.sample([0.5, 0.5]);
        assert!((mid[0] - 0.5).abs() < 1e-6 && (mid[2] - 0.5).abs() < 1e-6);
        let t = Texture {
            width: 1,
            height: 2,
            rgb: vec![255, 255, 255, 0, 0, 0],
        };
        assert!(
            t.sample([0.5, 0.75])[0] > 0.99,
            "v near 1 reads the top row"
        );
        assert!(
            t.sample([0.5, 0.25])[0] < 0.01,
            "v near 0 reads the bottom row"
        );
    }

    #[test]
    fn sampling_is_area_weighted_and_deterministic() {
        let m = shapes::cuboid([2.0, 1.0, 1.0]);
        let a = m.sample_surface(20_000, 7);
        assert_eq!(a, m.sample_surface(20_000, 7));
        // Faces normal to x have area 1 each out of a total of 10.
        let on_x = a.iter().filter(|s| s.normal.x.abs() > 0.9).count() as f64 / a.len() as f64;
        assert!((on_x - 0.2).abs() < 0.01, "{on_x}");
        assert!(a.iter().all(|s| (s.position.x.abs() - 1.0).abs() < 1e-9
            || (s.position.y.abs() - 0.5).abs() < 1e-9
            || (s.position.z.abs() - 0.5).abs() < 1e-9));
    }

    #[test]
    fn color_precedence() {
        let mut m = shapes::cuboid([1.0, 1.0, 1.0]);
        m.materials.clear();
        m.triangle_materials.clear();
        assert_eq!(m.color_source(), ColorSource::Uniform);
        assert_eq!(m.color_at(0, [1.0, 0.0, 0.0]), DEFAULT_COLOR);
        m.vertex_colors = vec![[1.0, 0.0, 0.0]; m.positions.len()];
        assert_eq!(m.color_source(), ColorSource::VertexColor);
        assert_eq!(m.color_at(0, [0.2, 0.3, 0.5]), [1.0, 0.0, 0.0]);
    }
}
