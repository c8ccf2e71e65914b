//! Reading coloured meshes from files: OBJ (+MTL, PNG/JPEG/GIF textures), PLY (vertex colours),
//! glTF/GLB (base-colour textures, vertex colours, material colours) and URDF (the visual mesh
//! of the first link, with its scale, origin and material colour).
//!
//! Every loader checks the file size before reading and validates the result, so a bad file
//! gives a [`MeshIoError`] and never a panic.

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::Point3;

use crate::mesh::{Material, Mesh, MeshError, Texture, DEFAULT_COLOR};

mod urdf;

/// Size limits enforced before anything is allocated for a file.
#[derive(Clone, Copy, Debug)]
pub struct LoadLimits {
    /// Largest mesh file accepted, bytes.
    pub max_file_bytes: u64,
    /// Largest texture accepted, pixels.
    pub max_texture_pixels: u64,
    /// Most triangles accepted.
    pub max_triangles: usize,
}

impl Default for LoadLimits {
    fn default() -> Self {
        Self {
            max_file_bytes: 1 << 30,
            max_texture_pixels: 64 << 20,
            max_triangles: 20_000_000,
        }
    }
}

/// Why a mesh file could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum MeshIoError {
    /// The file could not be read.
    #[error("cannot read {path}: {reason}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        reason: std::io::Error,
    },
    /// The extension names no supported format.
    #[error("{0}: unsupported mesh format (expected .obj, .ply, .glb, .gltf or .urdf)")]
    UnsupportedFormat(PathBuf),
    /// The file is larger than the limit.
    #[error("{path}: {bytes} bytes exceeds the limit of {limit} bytes")]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Its size.
        bytes: u64,
        /// The limit.
        limit: u64,
    },
    /// The file's contents do not parse.
    #[error("{path}: malformed {format}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// Format name.
        format: &'static str,
        /// What is wrong.
        message: String,
    },
    /// A texture referenced by the mesh could not be loaded.
    #[error("{path}: texture: {message}")]
    Texture {
        /// The texture file (or the mesh for embedded ones).
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The mesh parsed but is unusable.
    #[error("{path}: {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The problem.
        reason: MeshError,
    },
}

fn parse_err(path: &Path, format: &'static str, message: impl ToString) -> MeshIoError {
    MeshIoError::Parse {
        path: path.to_path_buf(),
        format,
        message: message.to_string(),
    }
}

fn check_size(path: &Path, limits: &LoadLimits) -> Result<(), MeshIoError> {
    let meta = fs::metadata(path).map_err(|reason| MeshIoError::Io {
        path: path.to_path_buf(),
        reason,
    })?;
    if meta.len() > limits.max_file_bytes {
        return Err(MeshIoError::TooLarge {
            path: path.to_path_buf(),
            bytes: meta.len(),
            limit: limits.max_file_bytes,
        });
    }
    Ok(())
}

/// Loads a mesh with the default limits; the format follows the file extension.
pub fn load_mesh(path: &Path) -> Result<Mesh, MeshIoError> {
    load_mesh_with_limits(path, &LoadLimits::default())
}

/// Loads a mesh, enforcing `limits`.
pub fn load_mesh_with_limits(path: &Path, limits: &LoadLimits) -> Result<Mesh, MeshIoError> {
    check_size(path, limits)?;
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    let mesh = match ext.as_str() {
        "obj" => load_obj(path, limits)?,
        "ply" => load_ply(path, limits)?,
        "glb" | "gltf" => load_gltf(path, limits)?,
        "urdf" => urdf::load_urdf(path, limits)?,
        _ => return Err(MeshIoError::UnsupportedFormat(path.to_path_buf())),
    };
    if mesh.triangles.len() > limits.max_triangles {
        return Err(parse_err(
            path,
            "mesh",
            format!(
                "{} triangles exceed the limit of {}",
                mesh.triangles.len(),
                limits.max_triangles
            ),
        ));
    }
    mesh.validate().map_err(|reason| MeshIoError::Invalid {
        path: path.to_path_buf(),
        reason,
    })?;
    Ok(mesh)
}

/// Decodes an image file into an RGB8 texture.
pub fn load_texture(path: &Path, limits: &LoadLimits) -> Result<Texture, MeshIoError> {
    let tex_err = |message: String| MeshIoError::Texture {
        path: path.to_path_buf(),
        message,
    };
    check_size(path, limits).map_err(|e| tex_err(e.to_string()))?;
    let reader = image::ImageReader::open(path)
        .map_err(|e| tex_err(e.to_string()))?
        .with_guessed_format()
        .map_err(|e| tex_err(e.to_string()))?;
    decode_texture(reader, limits).map_err(tex_err)
}

fn decode_texture<R: std::io::BufRead + std::io::Seek>(
    mut reader: image::ImageReader<R>,
    limits: &LoadLimits,
) -> Result<Texture, String> {
    let mut image_limits = image::Limits::default();
    image_limits.max_alloc = Some(limits.max_texture_pixels.saturating_mul(4));
    reader.limits(image_limits);
    let img = reader.decode().map_err(|e| e.to_string())?;
    if u64::from(img.width()) * u64::from(img.height()) > limits.max_texture_pixels {
        return Err(format!(
            "{}x{} exceeds the texture limit",
            img.width(),
            img.height()
        ));
    }
    let rgb = img.to_rgb8();
    Ok(Texture {
        width: rgb.width(),
        height: rgb.height(),
        rgb: rgb.into_raw(),
    })
}

fn load_obj(path: &Path, limits: &LoadLimits) -> Result<Mesh, MeshIoError> {
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ignore_points: true,
        ignore_lines: true,
    };
    let (models, materials) =
        tobj::load_obj(path, &options).map_err(|e| parse_err(path, "OBJ", e))?;
    let dir = path.parent().unwrap_or_else(|| Path::new("."));
    // A missing MTL file is not fatal: the mesh is then uncoloured.
    let obj_materials = materials.unwrap_or_default();
    let mut textures: HashMap<String, Arc<Texture>> = HashMap::new();
    let mut mats = Vec::with_capacity(obj_materials.len());
    for m in &obj_materials {
        let texture = match &m.diffuse_texture {
            Some(name) if !name.trim().is_empty() => {
                let name = name.trim().to_string();
                if let Some(t) = textures.get(&name) {
                    Some(t.clone())
                } else {
                    let t = Arc::new(load_texture(&dir.join(&name), limits)?);
                    textures.insert(name, t.clone());
                    Some(t)
                }
            }
            _ => None,
        };
        mats.push(Material {
            name: m.name.clone(),
            diffuse: m.diffuse.unwrap_or(DEFAULT_COLOR),
            texture,
        });
    }
    let mut mesh = Mesh::default();
    for model in &models {
        let m = &model.mesh;
        if m.indices.is_empty() {
            continue;
        }
        if m.positions.len() % 3 != 0 || m.indices.len() % 3 != 0 {
            return Err(parse_err(path, "OBJ", "ragged position or index arrays"));
        }
        let n = m.positions.len() / 3;
        let mut part = Mesh {
            positions: m
                .positions
                .chunks_exact(3)
                .map(|c| Point3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2])))
                .collect(),
            triangles: m
                .indices
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect(),
            ..Default::default()
        };
        if m.texcoords.len() == 2 * n {
            part.tex_coords = m.texcoords.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
        }
        if m.vertex_color.len() == 3 * n {
            part.vertex_colors = m
                .vertex_color
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect();
        }
        if let Some(id) = m.material_id.filter(|&id| id < mats.len()) {
            part.materials = vec![mats[id].clone()];
            part.triangle_materials = vec![0; part.triangles.len()];
        }
        part.validate().map_err(|reason| MeshIoError::Invalid {
            path: path.to_path_buf(),
            reason,
        })?;
        mesh.append(&part);
    }
    Ok(mesh)
}

/// A PLY property as a number (integer and float kinds; lists are not numbers).
pub(crate) fn ply_scalar(p: &ply_rs_bw::ply::Property) -> Option<f64> {
    use ply_rs_bw::ply::Property as P;
    Some(match p {
        P::Char(v) => f64::from(*v),
        P::UChar(v) => f64::from(*v),
        P::Short(v) => f64::from(*v),
        P::UShort(v) => f64::from(*v),
        P::Int(v) => f64::from(*v),
        P::UInt(v) => f64::from(*v),
        P::Float(v) => f64::from(*v),
        P::Double(v) => *v,
        _ => return None,
    })
}

fn ply_index_list(p: &ply_rs_bw::ply::Property) -> Option<Vec<i64>> {
    use ply_rs_bw::ply::Property as P;
    Some(match p {
        P::ListChar(v) => v.iter().map(|&x| i64::from(x)).collect(),
        P::ListUChar(v) => v.iter().map(|&x| i64::from(x)).collect(),
        P::ListShort(v) => v.iter().map(|&x| i64::from(x)).collect(),
        P::ListUShort(v) => v.iter().map(|&x| i64::from(x)).collect(),
        P::ListInt(v) => v.iter().map(|&x| i64::from(x)).collect(),
        P::ListUInt(v) => v.iter().map(|&x| i64::from(x)).collect(),
        _ => return None,
    })
}

fn load_ply(path: &Path, _limits: &LoadLimits) -> Result<Mesh, MeshIoError> {
    use ply_rs_bw::parser::Parser;
    use ply_rs_bw::ply::DefaultElement;
    let bytes = fs::read(path).map_err(|reason| MeshIoError::Io {
        path: path.to_path_buf(),
        reason,
    })?;
    let parser = Parser::<DefaultElement>::new();
    let header = parser
        .read_ply_header(&mut bytes.as_slice())
        .map_err(|e| parse_err(path, "PLY", e))?;
    // Refuse element counts the file cannot hold before the parser reserves memory for them.
    let declared: u64 = header.elements.values().map(|e| e.count as u64).sum();
    if declared > bytes.len() as u64 {
        return Err(parse_err(
            path,
            "PLY",
            format!(
                "header declares {declared} elements in a {}-byte file",
                bytes.len()
            ),
        ));
    }
    let ply = parser
        .read_ply(&mut bytes.as_slice())
        .map_err(|e| parse_err(path, "PLY", e))?;
    let vertices = ply
        .payload
        .get("vertex")
        .ok_or_else(|| parse_err(path, "PLY", "no vertex element"))?;
    let faces = ply
        .payload
        .get("face")
        .ok_or_else(|| parse_err(path, "PLY", "no face element (point clouds are not meshes)"))?;
    let mut mesh = Mesh::default();
    let mut colors = Vec::new();
    let mut uvs = Vec::new();
    for (i, v) in vertices.iter().enumerate() {
        let coord = |k: &str| {
            v.get(k)
                .and_then(ply_scalar)
                .ok_or_else(|| parse_err(path, "PLY", format!("vertex {i} lacks {k}")))
        };
        mesh.positions
            .push(Point3::new(coord("x")?, coord("y")?, coord("z")?));
        let channel = |names: [&str; 2]| names.iter().find_map(|k| v.get(*k)).map(|p| (p, ()));
        if let (Some((r, _)), Some((g, _)), Some((b, _))) = (
            channel(["red", "r"]),
            channel(["green", "g"]),
            channel(["blue", "b"]),
        ) {
            let integer = !matches!(
                r,
                ply_rs_bw::ply::Property::Float(_) | ply_rs_bw::ply::Property::Double(_)
            );
            let scale = if integer { 1.0 / 255.0 } else { 1.0 };
            let c = |p: &ply_rs_bw::ply::Property| {
                (ply_scalar(p).unwrap_or(0.0) * scale).clamp(0.0, 1.0) as f32
            };
            colors.push([c(r), c(g), c(b)]);
        }
        let u = channel(["s", "u"]).or_else(|| channel(["texture_u", "texture_s"]));
        let w = channel(["t", "v"]).or_else(|| channel(["texture_v", "texture_t"]));
        if let (Some((u, _)), Some((w, _))) = (u, w) {
            uvs.push([
                ply_scalar(u).unwrap_or(0.0) as f32,
                ply_scalar(w).unwrap_or(0.0) as f32,
            ]);
        }
    }
    for (i, f) in faces.iter().enumerate() {
        let list = f
            .get("vertex_indices")
            .or_else(|| f.get("vertex_index"))
            .and_then(ply_index_list)
            .ok_or_else(|| {
                parse_err(path, "PLY", format!("face {i} lacks a vertex_indices list"))
            })?;
        if list.len() < 3 {
            return Err(parse_err(
                path,
                "PLY",
                format!("face {i} has {} vertices", list.len()),
            ));
        }
        let n = mesh.positions.len() as i64;
        if let Some(&bad) = list.iter().find(|&&x| x < 0 || x >= n) {
            return Err(parse_err(
                path,
                "PLY",
                format!("face {i} refers to vertex {bad}, but there are {n}"),
            ));
        }
        // Fan triangulation of polygons.
        for k in 1..list.len() - 1 {
            mesh.triangles
                .push([list[0] as u32, list[k] as u32, list[k + 1] as u32]);
        }
    }
    if colors.len() == mesh.positions.len() {
        mesh.vertex_colors = colors;
    }
    if uvs.len() == mesh.positions.len() {
        mesh.tex_coords = uvs;
    }
    Ok(mesh)
}

fn load_gltf(path: &Path, limits: &LoadLimits) -> Result<Mesh, MeshIoError> {
    // gltf 1.4's validation indexes accessors without a bounds check (a POSITION attribute
    // naming a missing accessor panics; found by the fuzz test): contain it here as an error.
    let imported = std::panic::catch_unwind(|| gltf::import(path)).map_err(|_| {
        parse_err(
            path,
            "glTF",
            "malformed document (the glTF validator failed)",
        )
    })?;
    let (document, buffers, images) = imported.map_err(|e| parse_err(path, "glTF", e))?;
    let mut textures: HashMap<usize, Arc<Texture>> = HashMap::new();
    let mut texture_for = |index: usize| -> Result<Arc<Texture>, MeshIoError> {
        if let Some(t) = textures.get(&index) {
            return Ok(t.clone());
        }
        let data = images
            .get(index)
            .ok_or_else(|| parse_err(path, "glTF", format!("image {index} missing")))?;
        if u64::from(data.width) * u64::from(data.height) > limits.max_texture_pixels {
            return Err(MeshIoError::Texture {
                path: path.to_path_buf(),
                message: "embedded texture exceeds the limit".into(),
            });
        }
        let px = (data.width * data.height) as usize;
        let rgb: Vec<u8> = match data.format {
            gltf::image::Format::R8G8B8 => data.pixels.clone(),
            gltf::image::Format::R8G8B8A8 => data
                .pixels
                .chunks_exact(4)
                .flat_map(|c| [c[0], c[1], c[2]])
                .collect(),
            gltf::image::Format::R8 => data.pixels.iter().flat_map(|&g| [g, g, g]).collect(),
            gltf::image::Format::R8G8 => data
                .pixels
                .chunks_exact(2)
                .flat_map(|c| [c[0], c[0], c[0]])
                .collect(),
            other => {
                return Err(MeshIoError::Texture {
                    path: path.to_path_buf(),
                    message: format!("unsupported pixel format {other:?}"),
                })
            }
        };
        if rgb.len() != 3 * px {
            return Err(MeshIoError::Texture {
                path: path.to_path_buf(),
                message: "pixel buffer size mismatch".into(),
            });
        }
        let t = Arc::new(Texture {
            width: data.width,
            height: data.height,
            rgb,
        });
        textures.insert(index, t.clone());
        Ok(t)
    };
    let mut mesh = Mesh::default();
    let scene = document
        .default_scene()
        .or_else(|| document.scenes().next());
    let mut stack: Vec<(gltf::Node, nalgebra::Matrix4<f64>)> = match &scene {
        Some(s) => s
            .nodes()
            .map(|n| (n, nalgebra::Matrix4::identity()))
            .collect(),
        None => document
            .nodes()
            .map(|n| (n, nalgebra::Matrix4::identity()))
            .collect(),
    };
    while let Some((node, parent)) = stack.pop() {
        let local = nalgebra::Matrix4::from_fn(|r, c| f64::from(node.transform().matrix()[c][r]));
        let world = parent * local;
        for child in node.children() {
            stack.push((child, world));
        }
        let Some(gmesh) = node.mesh() else { continue };
        for primitive in gmesh.primitives() {
            if primitive.mode() != gltf::mesh::Mode::Triangles {
                continue;
            }
            let reader = primitive.reader(|b| buffers.get(b.index()).map(|d| d.0.as_slice()));
            let Some(positions) = reader.read_positions() else {
                continue;
            };
            let positions: Vec<Point3<f64>> = positions
                .map(|p| {
                    let v = world
                        * nalgebra::Vector4::new(
                            f64::from(p[0]),
                            f64::from(p[1]),
                            f64::from(p[2]),
                            1.0,
                        );
                    Point3::new(v.x, v.y, v.z)
                })
                .collect();
            let n = positions.len();
            let indices: Vec<u32> = match reader.read_indices() {
                Some(i) => i.into_u32().collect(),
                None => (0..n as u32).collect(),
            };
            let mut part = Mesh {
                positions,
                triangles: indices
                    .chunks_exact(3)
                    .map(|c| [c[0], c[1], c[2]])
                    .collect(),
                ..Default::default()
            };
            let pbr = primitive.material().pbr_metallic_roughness();
            let base = pbr.base_color_factor();
            let mut material = Material {
                name: primitive.material().name().unwrap_or("gltf").to_string(),
                diffuse: [base[0], base[1], base[2]],
                texture: None,
            };
            if let Some(info) = pbr.base_color_texture() {
                if let Some(uvs) = reader.read_tex_coords(info.tex_coord()) {
                    // glTF UVs have v pointing down the image; the mesh convention has v up.
                    part.tex_coords = uvs.into_f32().map(|uv| [uv[0], 1.0 - uv[1]]).collect();
                    material.texture = Some(texture_for(info.texture().source().index())?);
                }
            }
            if let Some(colors) = reader.read_colors(0) {
                part.vertex_colors = colors.into_rgb_f32().collect();
            }
            part.materials = vec![material];
            part.triangle_materials = vec![0; part.triangles.len()];
            part.validate().map_err(|reason| MeshIoError::Invalid {
                path: path.to_path_buf(),
                reason,
            })?;
            mesh.append(&part);
        }
    }
    Ok(mesh)
}

/// Writes a mesh as OBJ with an MTL file beside it and one PNG per textured material
/// (`<stem>_<k>.png`). Vertex colours are written as OBJ's `v x y z r g b` extension.
pub fn write_obj(mesh: &Mesh, path: &Path) -> Result<(), MeshIoError> {
    use std::fmt::Write as _;
    let io = |reason: std::io::Error| MeshIoError::Io {
        path: path.to_path_buf(),
        reason,
    };
    let stem = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("mesh")
        .to_string();
    let dir = path.parent().unwrap_or_else(|| Path::new("."));
    let mtl_name = format!("{stem}.mtl");
    let mut mtl = String::new();
    for (k, m) in mesh.materials.iter().enumerate() {
        let _ = writeln!(
            mtl,
            "newmtl m{k}\nKd {} {} {}",
            m.diffuse[0], m.diffuse[1], m.diffuse[2]
        );
        if let Some(t) = &m.texture {
            let tex_name = format!("{stem}_{k}.png");
            let img =
                image::RgbImage::from_raw(t.width, t.height, t.rgb.clone()).ok_or_else(|| {
                    MeshIoError::Texture {
                        path: dir.join(&tex_name),
                        message: "inconsistent texture size".into(),
                    }
                })?;
            img.save(dir.join(&tex_name))
                .map_err(|e| MeshIoError::Texture {
                    path: dir.join(&tex_name),
                    message: e.to_string(),
                })?;
            let _ = writeln!(mtl, "map_Kd {tex_name}");
        }
    }
    let mut obj = String::with_capacity(64 * mesh.positions.len());
    let _ = writeln!(obj, "# written by osvp\nmtllib {mtl_name}");
    for (i, p) in mesh.positions.iter().enumerate() {
        match mesh.vertex_colors.get(i) {
            Some(c) => {
                let _ = writeln!(obj, "v {} {} {} {} {} {}", p.x, p.y, p.z, c[0], c[1], c[2]);
            }
            None => {
                let _ = writeln!(obj, "v {} {} {}", p.x, p.y, p.z);
            }
        }
    }
    for t in &mesh.tex_coords {
        let _ = writeln!(obj, "vt {} {}", t[0], t[1]);
    }
    let has_uv = !mesh.tex_coords.is_empty();
    let mut current = None;
    for (t, tri) in mesh.triangles.iter().enumerate() {
        let m = mesh.triangle_materials.get(t).copied().unwrap_or(0);
        if !mesh.materials.is_empty() && current != Some(m) {
            let _ = writeln!(obj, "usemtl m{m}");
            current = Some(m);
        }
        let [a, b, c] = tri.map(|i| i + 1);
        if has_uv {
            let _ = writeln!(obj, "f {a}/{a} {b}/{b} {c}/{c}");
        } else {
            let _ = writeln!(obj, "f {a} {b} {c}");
        }
    }
    fs::write(dir.join(&mtl_name), mtl).map_err(io)?;
    fs::write(path, obj).map_err(io)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn write(dir: &Path, name: &str, content: &[u8]) -> PathBuf {
        let p = dir.join(name);
        let mut f = fs::File::create(&p).expect("create");
        f.write_all(content).expect("write");
        p
    }

    #[test]
    fn obj_with_mtl_and_png_texture() {
        let dir = tempfile::tempdir().expect("tempdir");
        let img = image::RgbImage::from_fn(4, 4, |x, _| {
            if x < 2 {
                image::Rgb([255, 0, 0])
            } else {
                image::Rgb([0, 0, 255])
            }
        });
        img.save(dir.path().join("tex.png")).expect("png");
        write(
            dir.path(),
            "m.mtl",
            b"newmtl a\nKd 0.5 0.5 0.5\nmap_Kd tex.png\n",
        );
        let obj = write(dir.path(), "m.obj", b"mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0.2 0.5\nvt 0.8 0.5\nvt 0.2 0.6\nusemtl a\nf 1/1 2/2 3/3\n");
        let mesh = load_mesh(&obj).expect("loads");
        assert_eq!(mesh.triangles.len(), 1);
        assert_eq!(mesh.color_source(), crate::mesh::ColorSource::Texture);
        let near_first = mesh.color_at(0, [1.0, 0.0, 0.0]);
        assert!(near_first[0] > 0.9 && near_first[2] < 0.1, "{near_first:?}");
        let near_second = mesh.color_at(0, [0.0, 1.0, 0.0]);
        assert!(near_second[2] > 0.9, "{near_second:?}");
    }

    #[test]
    fn written_obj_reads_back_with_its_texture() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mesh = crate::shapes::textured_blob(0.5);
        let path = dir.path().join("blob.obj");
        write_obj(&mesh, &path).expect("writes");
        let back = load_mesh(&path).expect("reads");
        assert_eq!(back.triangles.len(), mesh.triangles.len());
        assert_eq!(back.color_source(), crate::mesh::ColorSource::Texture);
        for t in [0, 100, 500] {
            let (a, b) = (
                mesh.color_at(t, [0.3, 0.3, 0.4]),
                back.color_at(t, [0.3, 0.3, 0.4]),
            );
            assert!((0..3).all(|c| (a[c] - b[c]).abs() < 1e-3), "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn obj_missing_texture_is_a_clear_error() {
        let dir = tempfile::tempdir().expect("tempdir");
        write(dir.path(), "m.mtl", b"newmtl a\nmap_Kd nowhere.png\n");
        let obj = write(
            dir.path(),
            "m.obj",
            b"mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nusemtl a\nf 1/1 2/1 3/1\n",
        );
        let err = load_mesh(&obj).expect_err("missing texture");
        assert!(matches!(err, MeshIoError::Texture { .. }), "{err}");
    }

    #[test]
    fn ply_ascii_with_vertex_colours_and_quads() {
        let dir = tempfile::tempdir().expect("tempdir");
        let ply = write(
            dir.path(),
            "q.ply",
            b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0 255 0 0\n1 0 0 255 0 0\n1 1 0 0 255 0\n0 1 0 0 255 0\n4 0 1 2 3\n",
        );
        let mesh = load_mesh(&ply).expect("loads");
        assert_eq!(mesh.triangles.len(), 2);
        assert_eq!(mesh.color_source(), crate::mesh::ColorSource::VertexColor);
        assert_eq!(mesh.color_at(0, [1.0, 0.0, 0.0]), [1.0, 0.0, 0.0]);
    }

    #[test]
    fn ply_with_a_bad_index_or_garbage_is_an_error() {
        let dir = tempfile::tempdir().expect("tempdir");
        let ply = write(dir.path(), "b.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n");
        assert!(matches!(load_mesh(&ply), Err(MeshIoError::Parse { .. })));
        let junk = write(dir.path(), "j.ply", b"this is not a ply file at all");
        assert!(matches!(load_mesh(&junk), Err(MeshIoError::Parse { .. })));
        let huge = write(
            dir.path(),
            "h.ply",
            b"ply\nformat ascii 1.0\nelement vertex 4000000000\nproperty float x\nend_header\n",
        );
        assert!(matches!(load_mesh(&huge), Err(MeshIoError::Parse { .. })));
    }

    #[test]
    fn unsupported_missing_and_empty_files() {
        let dir = tempfile::tempdir().expect("tempdir");
        let txt = write(dir.path(), "a.txt", b"x");
        assert!(matches!(
            load_mesh(&txt),
            Err(MeshIoError::UnsupportedFormat(_))
        ));
        assert!(matches!(
            load_mesh(&dir.path().join("none.obj")),
            Err(MeshIoError::Io { .. })
        ));
        let empty = write(dir.path(), "e.obj", b"# nothing\n");
        assert!(matches!(
            load_mesh(&empty),
            Err(MeshIoError::Invalid { .. }) | Err(MeshIoError::Parse { .. })
        ));
        let limits = LoadLimits {
            max_file_bytes: 4,
            ..Default::default()
        };
        let big = write(dir.path(), "b.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n");
        assert!(matches!(
            load_mesh_with_limits(&big, &limits),
            Err(MeshIoError::TooLarge { .. })
        ));
    }

    #[test]
    fn urdf_applies_scale_origin_and_colour() {
        let dir = tempfile::tempdir().expect("tempdir");
        write(dir.path(), "t.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n");
        let urdf = write(
            dir.path(),
            "t.urdf",
            br#"<robot name="t"><link name="l"><visual><origin xyz="0 0 1" rpy="0 0 0"/><geometry><mesh filename="t.obj" scale="2 2 2"/></geometry><material name="m"><color rgba="1 0 0 1"/></material></visual></link></robot>"#,
        );
        let mesh = load_mesh(&urdf).expect("loads");
        assert!((mesh.positions[1] - Point3::new(2.0, 0.0, 1.0)).norm() < 1e-12);
        assert_eq!(mesh.color_at(0, [1.0, 0.0, 0.0]), [1.0, 0.0, 0.0]);
    }
}
