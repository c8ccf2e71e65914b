//! URDF: the visual mesh of an object's first link, with its scale, origin and material colour
//! (the mesh file itself is read by the other loaders).

use std::fs;
use std::path::Path;

use nalgebra::{Point3, Similarity3, Translation3, UnitQuaternion, Vector3};

use super::{load_mesh_with_limits, parse_err, LoadLimits, MeshIoError};
use crate::mesh::{Material, Mesh};

/// Parses three whitespace-separated numbers.
fn parse_triple(s: &str) -> Option<[f64; 3]> {
    let v: Vec<f64> = s
        .split_whitespace()
        .filter_map(|t| t.parse().ok())
        .collect();
    (v.len() == 3 && v.iter().all(|x| x.is_finite())).then(|| [v[0], v[1], v[2]])
}

pub(super) fn load_urdf(path: &Path, limits: &LoadLimits) -> Result<Mesh, MeshIoError> {
    let text = fs::read_to_string(path).map_err(|reason| MeshIoError::Io {
        path: path.to_path_buf(),
        reason,
    })?;
    let doc = roxmltree::Document::parse(&text).map_err(|e| parse_err(path, "URDF", e))?;
    let dir = path.parent().unwrap_or_else(|| Path::new("."));
    let mut mesh = Mesh::default();
    for visual in doc.descendants().filter(|n| n.has_tag_name("visual")) {
        let Some(mesh_node) = visual.descendants().find(|n| n.has_tag_name("mesh")) else {
            continue;
        };
        let file = mesh_node
            .attribute("filename")
            .ok_or_else(|| parse_err(path, "URDF", "mesh without filename"))?;
        let file = file
            .strip_prefix("package://")
            .map_or(file, |f| f.split_once('/').map_or(f, |(_, rest)| rest));
        let scale = mesh_node
            .attribute("scale")
            .map_or(Some([1.0; 3]), parse_triple)
            .ok_or_else(|| parse_err(path, "URDF", "bad scale"))?;
        let origin = visual.children().find(|n| n.has_tag_name("origin"));
        let xyz = origin
            .and_then(|o| o.attribute("xyz"))
            .map_or(Some([0.0; 3]), parse_triple)
            .ok_or_else(|| parse_err(path, "URDF", "bad origin xyz"))?;
        let rpy = origin
            .and_then(|o| o.attribute("rpy"))
            .map_or(Some([0.0; 3]), parse_triple)
            .ok_or_else(|| parse_err(path, "URDF", "bad origin rpy"))?;
        let color = visual
            .descendants()
            .find(|n| n.has_tag_name("color"))
            .and_then(|c| c.attribute("rgba"))
            .map(|s| {
                s.split_whitespace()
                    .filter_map(|t| t.parse::<f32>().ok())
                    .collect::<Vec<_>>()
            });
        if file.to_ascii_lowercase().ends_with(".urdf") {
            return Err(parse_err(
                path,
                "URDF",
                "a visual mesh cannot be another URDF",
            ));
        }
        let mut part = load_mesh_with_limits(&dir.join(file), limits)?;
        for p in &mut part.positions {
            *p = Point3::new(p.x * scale[0], p.y * scale[1], p.z * scale[2]);
        }
        let link_from_visual = Similarity3::from_parts(
            Translation3::from(Vector3::from(xyz)),
            UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
            1.0,
        );
        part.transform(&link_from_visual);
        if let Some(c) = color.filter(|c| c.len() >= 3) {
            // The URDF colour applies where the mesh file gives none.
            if part.materials.is_empty() {
                part.materials.push(Material {
                    name: "urdf".into(),
                    diffuse: [c[0], c[1], c[2]],
                    texture: None,
                });
                part.triangle_materials = vec![0; part.triangles.len()];
            } else {
                for m in &mut part.materials {
                    if m.texture.is_none() {
                        m.diffuse = [c[0], c[1], c[2]];
                    }
                }
            }
        }
        mesh.append(&part);
        // Only the first link's visuals: an object URDF describes one rigid body.
        break;
    }
    if mesh.triangles.is_empty() {
        return Err(parse_err(path, "URDF", "no visual mesh"));
    }
    Ok(mesh)
}
