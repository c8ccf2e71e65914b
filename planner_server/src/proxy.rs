//! Stage 6: proxy models — the coloured mesh the covering is planned on, built from the
//! reference images. Backends share the [`ProxyBackend`] trait:
//! - [`HullProxy`] (built-in default): space carving from the carving and reference silhouettes
//!   around the localized object, coloured by projecting the reference images onto the visible
//!   surface (occlusion by the carved hull itself); a reference without a mask (a robot that
//!   could not segment it) colours but does not carve;
//! - [`OracleProxy`] (simulation): the true mesh, optionally degraded by a seeded model of a
//!   generative network's errors (smooth surface displacement, a missing part, blurred texture).
//!
//! A remote generative worker (EscherNet + NeuS2 on a GPU host) implements the same trait on
//! the server side of the fleet protocol.

use std::sync::Arc;

use nalgebra::{Point3, Vector3};
use protocol::{Camera, Mask, Mesh, RgbImage, Texture};
use rand::{Rng, SeedableRng};

use crate::localization::{
    carve, CarvingConfig, CarvingRegion, Localization, LocalizationError, Silhouette, VoxelHull,
};

/// A posed reference capture with its object mask, if any.
#[derive(Clone, Debug)]
pub struct PosedImage {
    /// Camera at capture.
    pub camera: Camera,
    /// The image.
    pub image: RgbImage,
    /// Object mask; `None` for a reference capture the robot could not segment (its camera
    /// gives no masks and no background was taken at that pose): it colours the hull but
    /// does not carve it.
    pub mask: Option<Mask>,
}

/// Everything a proxy backend may use.
#[derive(Clone, Copy, Debug)]
pub struct ProxyInput<'a> {
    /// The carving views' silhouettes.
    pub carving: &'a [Silhouette],
    /// The reference captures.
    pub reference: &'a [PosedImage],
    /// Localization from the carving views.
    pub localization: &'a Localization,
}

/// Why a proxy could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ProxyError {
    /// Carving failed.
    #[error("proxy carving: {0}")]
    Carving(#[from] LocalizationError),
    /// The inputs are unusable.
    #[error("invalid proxy input: {0}")]
    Input(String),
    /// A remote backend failed.
    #[error("proxy backend {backend} failed: {reason}")]
    Backend {
        /// Backend name.
        backend: String,
        /// Why.
        reason: String,
    },
}

/// A proxy-model backend.
pub trait ProxyBackend: Send + Sync {
    /// Name used in configs and plans.
    fn name(&self) -> &str;
    /// Builds the coloured proxy mesh in the world frame.
    fn build(&self, input: &ProxyInput<'_>) -> Result<Mesh, ProxyError>;
}

/// Visual-hull proxy (see the module documentation).
#[derive(Clone, Debug)]
pub struct HullProxy {
    /// Voxels across the object's diameter.
    pub voxels_per_diameter: f64,
    /// Carving box half-size as a multiple of the localized size.
    pub region_margin: f64,
}

impl Default for HullProxy {
    fn default() -> Self {
        Self {
            voxels_per_diameter: 80.0,
            region_margin: 1.25,
        }
    }
}

impl ProxyBackend for HullProxy {
    fn name(&self) -> &str {
        "hull"
    }

    fn build(&self, input: &ProxyInput<'_>) -> Result<Mesh, ProxyError> {
        let loc = input.localization;
        if !(loc.size > 0.0 && loc.size.is_finite()) {
            return Err(ProxyError::Input(format!("localized size {}", loc.size)));
        }
        let half = Vector3::repeat(loc.size * self.region_margin);
        // The object stands on the carved hull's lowest point; nothing below it is object.
        let floor = loc
            .carved_mesh
            .positions
            .iter()
            .map(|p| p.z)
            .fold(f64::MAX, f64::min);
        let mut min = loc.sphere_center - half;
        min.z = min.z.max(floor - loc.hull.voxel_size);
        let region = CarvingRegion {
            min,
            max: loc.sphere_center + half,
        };
        let config = CarvingConfig {
            voxel_size: 2.0 * loc.size / self.voxels_per_diameter.max(8.0),
            ..CarvingConfig::default()
        };
        let mut silhouettes: Vec<Silhouette> = input.carving.to_vec();
        silhouettes.extend(input.reference.iter().filter_map(|r| {
            Some(Silhouette {
                camera: r.camera,
                mask: r.mask.clone()?,
            })
        }));
        let (hull, _) = carve(&silhouettes, &region, &config)?;
        let mut mesh = hull.mesh();
        color_from_references(&mut mesh, &hull, input.reference);
        Ok(mesh)
    }
}

/// Per-vertex normals (area-weighted face normals), oriented away from the hull's voxels.
fn vertex_normals(mesh: &Mesh, hull: &VoxelHull) -> Vec<Vector3<f64>> {
    let mut normals = vec![Vector3::zeros(); mesh.positions.len()];
    for (t, tri) in mesh.triangles.iter().enumerate() {
        let n = mesh.triangle_cross(t);
        for &i in tri {
            normals[i as usize] += n;
        }
    }
    normals
        .iter()
        .zip(&mesh.positions)
        .map(|(n, p)| {
            let n = n.try_normalize(1e-300).unwrap_or_else(Vector3::z);
            if hull.contains(&(p + n * hull.voxel_size))
                && !hull.contains(&(p - n * hull.voxel_size))
            {
                -n
            } else {
                n
            }
        })
        .collect()
}

/// Whether the segment from `p` to `eye` passes through a kept voxel (sampled at a third of a
/// voxel, starting 1.5 voxels off the surface).
fn occluded(hull: &VoxelHull, p: &Point3<f64>, n: &Vector3<f64>, eye: &Point3<f64>) -> bool {
    let start = p + n * (1.5 * hull.voxel_size);
    let d = eye - start;
    let len = d.norm();
    let step = hull.voxel_size / 3.0;
    let steps = (len / step).ceil() as usize;
    (1..steps).any(|k| hull.contains(&(start + d * (k as f64 / steps as f64))))
}

/// Colours vertices by the cosine-weighted mean of the reference pixels that see them; vertices
/// no reference sees get the mean colour of the seen ones.
fn color_from_references(mesh: &mut Mesh, hull: &VoxelHull, reference: &[PosedImage]) {
    let normals = vertex_normals(mesh, hull);
    let mut colors = vec![[0.0f32; 3]; mesh.positions.len()];
    let mut seen = vec![false; mesh.positions.len()];
    let (mut sum, mut count) = ([0.0f64; 3], 0usize);
    for (i, (p, n)) in mesh.positions.iter().zip(&normals).enumerate() {
        let mut acc = [0.0f64; 3];
        let mut weight = 0.0;
        for r in reference {
            let eye = Point3::from(r.camera.world_from_camera.translation.vector);
            let to_eye = (eye - p).normalize();
            let cos = n.dot(&to_eye);
            if cos <= 0.1 {
                continue;
            }
            let Some(px) = r.camera.project_world(p) else {
                continue;
            };
            if !r.camera.intrinsics.contains(&px) {
                continue;
            }
            let (x, y) = (px.x as u32, px.y as u32);
            // Without a mask the hull and the occlusion test alone say what the pixel shows.
            let off_mask = r.mask.as_ref().is_some_and(|m| !m.is_set(x, y));
            if off_mask || occluded(hull, p, n, &eye) {
                continue;
            }
            let Some(c) = r.image.get(x, y) else {
                continue;
            };
            for ch in 0..3 {
                acc[ch] += cos * f64::from(c[ch]) / 255.0;
            }
            weight += cos;
        }
        if weight > 0.0 {
            colors[i] = acc.map(|a| (a / weight) as f32);
            seen[i] = true;
            for ch in 0..3 {
                sum[ch] += f64::from(colors[i][ch]);
            }
            count += 1;
        }
    }
    let fallback = if count > 0 {
        sum.map(|s| (s / count as f64) as f32)
    } else {
        protocol::mesh::DEFAULT_COLOR
    };
    for (c, s) in colors.iter_mut().zip(&seen) {
        if !s {
            *c = fallback;
        }
    }
    mesh.vertex_colors = colors;
}

/// A seeded model of a generative proxy's errors, all relative to the object size.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Degradation {
    /// Amplitude of a smooth random surface displacement along the radial direction (fraction
    /// of the size).
    pub displacement: f64,
    /// Fraction of triangles removed as one contiguous missing part.
    pub missing_fraction: f64,
    /// Texture blur radius as a fraction of the texture width.
    pub blur: f64,
    /// Seed.
    pub seed: u64,
}

/// Oracle proxy: the true mesh, optionally degraded.
#[derive(Clone, Debug)]
pub struct OracleProxy {
    /// The true mesh in the world frame.
    pub mesh: Mesh,
    /// Optional degradation.
    pub degradation: Degradation,
}

impl ProxyBackend for OracleProxy {
    fn name(&self) -> &str {
        "oracle"
    }

    fn build(&self, _input: &ProxyInput<'_>) -> Result<Mesh, ProxyError> {
        self.mesh
            .validate()
            .map_err(|e| ProxyError::Input(e.to_string()))?;
        Ok(degrade(&self.mesh, &self.degradation))
    }
}

/// Applies a [`Degradation`] to a mesh.
pub fn degrade(mesh: &Mesh, d: &Degradation) -> Mesh {
    let mut out = mesh.clone();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(d.seed);
    let (c, size) = crate::plan::center_and_size(mesh);
    if d.displacement > 0.0 && size > 0.0 {
        // Sum of a few random plane waves of wavelength ~ the object size: smooth bumps.
        let waves: Vec<(Vector3<f64>, f64)> = (0..6)
            .map(|_| {
                let k = Vector3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                )
                .normalize()
                    * (std::f64::consts::TAU / size);
                (k, rng.random_range(0.0..std::f64::consts::TAU))
            })
            .collect();
        for p in &mut out.positions {
            let field: f64 = waves
                .iter()
                .map(|(k, phase)| (k.dot(&p.coords) + phase).sin())
                .sum::<f64>()
                / (waves.len() as f64).sqrt();
            let radial = (*p - c).try_normalize(1e-12).unwrap_or_else(Vector3::z);
            *p += radial * (field * d.displacement * size);
        }
    }
    if d.missing_fraction > 0.0 && !out.triangles.is_empty() {
        let dir = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        )
        .try_normalize(1e-12)
        .unwrap_or_else(Vector3::x);
        let mut order: Vec<(f64, usize)> = (0..out.triangles.len())
            .map(|t| {
                let [a, b, cc] = out.corners(t);
                (
                    ((a.coords + b.coords + cc.coords) / 3.0 - c.coords).dot(&dir),
                    t,
                )
            })
            .collect();
        order.sort_by(|x, y| y.0.total_cmp(&x.0));
        let remove = ((d.missing_fraction.min(0.9)) * out.triangles.len() as f64) as usize;
        let mut keep = vec![true; out.triangles.len()];
        for &(_, t) in order.iter().take(remove) {
            keep[t] = false;
        }
        let mut k = keep.iter();
        out.triangles.retain(|_| *k.next().unwrap_or(&true));
        if !out.triangle_materials.is_empty() {
            let mut k = keep.iter();
            out.triangle_materials
                .retain(|_| *k.next().unwrap_or(&true));
        }
    }
    if d.blur > 0.0 {
        for m in &mut out.materials {
            if let Some(t) = &m.texture {
                m.texture = Some(Arc::new(box_blur(
                    t,
                    (d.blur * f64::from(t.width)).ceil() as usize,
                )));
            }
        }
    }
    out
}

/// Separable box blur with wrap-around (textures repeat).
fn box_blur(t: &Texture, radius: usize) -> Texture {
    let (w, h) = (t.width as usize, t.height as usize);
    if radius == 0 || w == 0 || h == 0 || t.rgb.len() < 3 * w * h {
        return t.clone();
    }
    let pass = |src: &[u8], horizontal: bool| -> Vec<u8> {
        let mut dst = vec![0u8; src.len()];
        let n = 2 * radius + 1;
        for y in 0..h {
            for x in 0..w {
                for ch in 0..3 {
                    let mut s = 0usize;
                    for k in 0..n {
                        let off = k as i64 - radius as i64;
                        let (xx, yy) = if horizontal {
                            ((x as i64 + off).rem_euclid(w as i64) as usize, y)
                        } else {
                            (x, (y as i64 + off).rem_euclid(h as i64) as usize)
                        };
                        s += usize::from(src[3 * (yy * w + xx) + ch]);
                    }
                    dst[3 * (y * w + x) + ch] = (s / n) as u8;
                }
            }
        }
        dst
    };
    let horizontal = pass(&t.rgb[..3 * w * h], true);
    Texture {
        width: t.width,
        height: t.height,
        rgb: pass(&horizontal, false),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn degradation_is_seeded_and_does_what_it_says() {
        let mesh = protocol::shapes::textured_blob(1.0);
        let none = degrade(&mesh, &Degradation::default());
        assert_eq!(none.positions, mesh.positions);
        let d = Degradation {
            displacement: 0.05,
            missing_fraction: 0.2,
            blur: 0.02,
            seed: 3,
        };
        let a = degrade(&mesh, &d);
        let b = degrade(&mesh, &d);
        assert_eq!(a.positions, b.positions, "seeded");
        let moved = a
            .positions
            .iter()
            .zip(&mesh.positions)
            .map(|(p, q)| (p - q).norm())
            .fold(0.0, f64::max);
        assert!(moved > 0.01 && moved <= 0.05 * 2.5 + 1e-9, "{moved}");
        let removed = mesh.triangles.len() - a.triangles.len();
        assert_eq!(removed, (0.2 * mesh.triangles.len() as f64) as usize);
        assert!(a.validate().is_ok());
    }
}
