//! Procedural meshes for tests and for runs without the fetched assets.

use std::f64::consts::PI;
use std::sync::Arc;

use nalgebra::{Point3, Vector3};

use crate::mesh::{Material, Mesh, Texture};

/// Face colours of [`cuboid`], in the order +x, −x, +y, −y, +z, −z.
pub const CUBOID_FACE_COLORS: [[f32; 3]; 6] = [
    [1.0, 0.0, 0.0],
    [0.0, 1.0, 1.0],
    [0.0, 1.0, 0.0],
    [1.0, 0.0, 1.0],
    [0.0, 0.0, 1.0],
    [1.0, 1.0, 0.0],
];

/// An axis-aligned box centred at the origin with the given edge lengths, each face its own
/// material (colours [`CUBOID_FACE_COLORS`]) and UVs spanning `[0, 1]²` on every face.
pub fn cuboid(size: [f64; 3]) -> Mesh {
    let h = Vector3::new(size[0] / 2.0, size[1] / 2.0, size[2] / 2.0);
    let mut mesh = Mesh::default();
    let names = ["+x", "-x", "+y", "-y", "+z", "-z"];
    for (face, name) in names.iter().enumerate() {
        let axis = face / 2;
        let sign = if face % 2 == 0 { 1.0 } else { -1.0 };
        let mut n = Vector3::zeros();
        n[axis] = sign;
        // Two tangents with t1 × t2 = n, so the winding is counter-clockwise from outside.
        let t1 = {
            let mut t = Vector3::zeros();
            t[(axis + 1) % 3] = 1.0;
            t
        };
        let t2 = n.cross(&t1);
        let base = mesh.positions.len() as u32;
        for (u, v) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            let p = n.component_mul(&h) + t1.component_mul(&h) * u + t2.component_mul(&h) * v;
            mesh.positions.push(Point3::from(p));
            mesh.tex_coords
                .push([(0.5 * (u + 1.0)) as f32, (0.5 * (v + 1.0)) as f32]);
        }
        mesh.triangles.push([base, base + 1, base + 2]);
        mesh.triangles.push([base, base + 2, base + 3]);
        mesh.triangle_materials.extend([face as u32, face as u32]);
        mesh.materials.push(Material {
            name: (*name).into(),
            diffuse: CUBOID_FACE_COLORS[face],
            texture: None,
        });
    }
    mesh
}

/// A UV sphere of the given radius centred at `center`, with `segments` around z and `rings`
/// from pole to pole, one uniformly coloured material.
pub fn uv_sphere(
    center: Point3<f64>,
    radius: f64,
    segments: usize,
    rings: usize,
    color: [f32; 3],
) -> Mesh {
    let segments = segments.max(3);
    let rings = rings.max(2);
    let mut mesh = Mesh::default();
    for r in 0..=rings {
        let theta = PI * r as f64 / rings as f64;
        for s in 0..=segments {
            let phi = 2.0 * PI * s as f64 / segments as f64;
            let dir = Vector3::new(
                theta.sin() * phi.cos(),
                theta.sin() * phi.sin(),
                theta.cos(),
            );
            mesh.positions.push(center + dir * radius);
            mesh.tex_coords
                .push([s as f32 / segments as f32, 1.0 - r as f32 / rings as f32]);
        }
    }
    let row = segments as u32 + 1;
    for r in 0..rings as u32 {
        for s in 0..segments as u32 {
            let a = r * row + s;
            let b = a + row;
            if r != 0 {
                mesh.triangles.push([a, b, a + 1]);
            }
            if r + 1 != rings as u32 {
                mesh.triangles.push([a + 1, b, b + 1]);
            }
        }
    }
    mesh.triangle_materials = vec![0; mesh.triangles.len()];
    mesh.materials.push(Material {
        name: "sphere".into(),
        diffuse: color,
        texture: None,
    });
    mesh
}

/// A checkerboard texture of `cells × cells` squares alternating between two colours.
pub fn checker_texture(size: u32, cells: u32, a: [u8; 3], b: [u8; 3]) -> Texture {
    let mut rgb = Vec::with_capacity(3 * size as usize * size as usize);
    let cell = (size / cells.max(1)).max(1);
    for y in 0..size {
        for x in 0..size {
            let c = if ((x / cell) + (y / cell)) % 2 == 0 {
                a
            } else {
                b
            };
            rgb.extend_from_slice(&c);
        }
    }
    Texture {
        width: size,
        height: size,
        rgb,
    }
}

/// A textured test object: a sphere with a multi-colour checker texture on one hemisphere and
/// plain colour on the other, so complexity varies over the surface.
pub fn textured_blob(radius: f64) -> Mesh {
    let mut mesh = uv_sphere(Point3::origin(), radius, 48, 24, [0.8, 0.8, 0.8]);
    let mut tex = checker_texture(128, 16, [230, 40, 40], [20, 60, 220]);
    // Plain right half (u > 0.5) so part of the surface is simple.
    for y in 0..128usize {
        for x in 64..128usize {
            let i = 3 * (y * 128 + x);
            tex.rgb[i..i + 3].copy_from_slice(&[200, 200, 200]);
        }
    }
    mesh.materials[0].texture = Some(Arc::new(tex));
    mesh
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cuboid_is_closed_outward_and_valid() {
        let m = cuboid([1.0, 2.0, 3.0]);
        m.validate().expect("valid");
        assert!((m.surface_area() - 2.0 * (2.0 + 3.0 + 6.0)).abs() < 1e-12);
        for t in 0..m.triangles.len() {
            let [a, b, c] = m.corners(t);
            let centroid = (a.coords + b.coords + c.coords) / 3.0;
            assert!(
                m.triangle_cross(t).dot(&centroid) > 0.0,
                "triangle {t} faces inward"
            );
        }
    }

    #[test]
    fn sphere_faces_outward_and_has_nearly_the_right_area() {
        let m = uv_sphere(Point3::new(1.0, 0.0, 0.0), 2.0, 64, 32, [1.0, 1.0, 1.0]);
        m.validate().expect("valid");
        let area = m.surface_area();
        assert!((area / (4.0 * PI * 4.0) - 1.0).abs() < 0.01, "{area}");
        for t in 0..m.triangles.len() {
            let [a, b, c] = m.corners(t);
            let centroid = (a.coords + b.coords + c.coords) / 3.0 - Vector3::new(1.0, 0.0, 0.0);
            assert!(m.triangle_cross(t).dot(&centroid) > 0.0);
        }
    }
}
