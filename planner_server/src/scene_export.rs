//! A plan as a scene people can look at: the proxy mesh, every candidate view as a small
//! marker, the selected views as camera frusta and the path as a polyline, written as glTF 2.0
//! binary (GLB) with the `gltf` crate's JSON types. [`PlanScene::triangles`] gives the same scene
//! as one triangle mesh (lines as thin prisms) for renderers that draw triangles only.
//!
//! glTF is y-up; the scene's root node turns the world's z-up into it.

use std::borrow::Cow;

use gltf::json;
use json::validation::Checked::Valid;
use json::validation::USize64;
use nalgebra::{Point3, Vector3};
use protocol::geometry::isometry_from_row_major;
use protocol::Mesh;

use crate::plan::Plan;

/// Colours (linear RGB) of the scene's parts.
pub const CANDIDATE_COLOR: [f32; 3] = [0.55, 0.55, 0.6];
/// Selected views' frusta.
pub const FRUSTUM_COLOR: [f32; 3] = [0.1, 0.45, 0.95];
/// The path.
pub const PATH_COLOR: [f32; 3] = [0.95, 0.35, 0.05];

/// Why the export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The plan or mesh is unusable.
    #[error("scene export: {0}")]
    Invalid(String),
}

/// The parts of a plan's scene, world frame.
#[derive(Clone, Debug)]
pub struct PlanScene {
    /// The proxy mesh with one colour per vertex.
    pub proxy: Mesh,
    /// Octahedra at the candidate positions.
    pub markers: Mesh,
    /// Frustum edges of the selected views.
    pub frusta: Vec<[Point3<f64>; 2]>,
    /// Camera centres in visiting order.
    pub path: Vec<Point3<f64>>,
    /// Object size (scales markers and line widths).
    pub size: f64,
}

fn octahedron(center: Point3<f64>, r: f64, color: [f32; 3]) -> Mesh {
    let d = [
        Vector3::x(),
        -Vector3::x(),
        Vector3::y(),
        -Vector3::y(),
        Vector3::z(),
        -Vector3::z(),
    ];
    Mesh {
        positions: d.iter().map(|v| center + v * r).collect(),
        // Counter-clockwise seen from outside.
        triangles: vec![
            [0, 2, 4],
            [2, 1, 4],
            [1, 3, 4],
            [3, 0, 4],
            [2, 0, 5],
            [1, 2, 5],
            [3, 1, 5],
            [0, 3, 5],
        ],
        vertex_colors: vec![color; 6],
        ..Mesh::default()
    }
}

impl PlanScene {
    /// The scene of `plan` around `proxy` (world frame, as planned).
    pub fn new(plan: &Plan, proxy: &Mesh) -> Result<Self, ExportError> {
        proxy
            .validate()
            .map_err(|e| ExportError::Invalid(e.to_string()))?;
        let size = plan.object_size;
        let mut proxy = proxy.clone();
        proxy.vertex_colors = proxy.baked_vertex_colors();
        proxy.tex_coords.clear();
        proxy.materials.clear();
        proxy.triangle_materials.clear();
        let mut markers = Mesh::default();
        for c in &plan.candidates {
            markers.append(&octahedron(
                Point3::from(c.position),
                0.04 * size,
                CANDIDATE_COLOR,
            ));
        }
        let intr = &plan.intrinsics;
        let depth = 0.6 * size;
        let (hx, hy) = (
            0.5 * f64::from(intr.width) / intr.fx * depth,
            0.5 * f64::from(intr.height) / intr.fy * depth,
        );
        let mut frusta = Vec::new();
        for &v in &plan.selected {
            let c = plan
                .candidates
                .get(v)
                .ok_or_else(|| ExportError::Invalid(format!("selected view {v} out of range")))?;
            let pose = isometry_from_row_major(&c.world_from_camera)
                .ok_or_else(|| ExportError::Invalid(format!("view {v} has no rigid pose")))?;
            let apex = pose * Point3::origin();
            let corners: Vec<Point3<f64>> = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
                .iter()
                .map(|&(x, y)| pose * Point3::new(x, y, depth))
                .collect();
            for k in 0..4 {
                frusta.push([apex, corners[k]]);
                frusta.push([corners[k], corners[(k + 1) % 4]]);
            }
        }
        let path = plan
            .path
            .iter()
            .map(|&v| {
                plan.candidates
                    .get(v)
                    .map(|c| Point3::from(c.position))
                    .ok_or_else(|| ExportError::Invalid(format!("path view {v} out of range")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            proxy,
            markers,
            frusta,
            path,
            size,
        })
    }

    /// The scene as one triangle mesh with vertex colours: lines become square prisms of width
    /// `0.01 × size`.
    pub fn triangles(&self) -> Mesh {
        let mut out = self.proxy.clone();
        out.append(&self.markers);
        let width = 0.01 * self.size;
        for [a, b] in &self.frusta {
            out.append(&prism(a, b, width, FRUSTUM_COLOR));
        }
        for pair in self.path.windows(2) {
            out.append(&prism(&pair[0], &pair[1], 1.5 * width, PATH_COLOR));
        }
        out
    }

    /// The scene as GLB bytes.
    pub fn to_glb(&self) -> Result<Vec<u8>, ExportError> {
        let mut b = GlbBuilder::default();
        let mut meshes = Vec::new();
        let proxy = b.triangle_mesh("proxy", &self.proxy, None);
        meshes.push(proxy);
        meshes.push(b.triangle_mesh("candidate views", &self.markers, None));
        let segment_points: Vec<Point3<f64>> = self.frusta.iter().flatten().copied().collect();
        meshes.push(b.lines(
            "selected views",
            &segment_points,
            json::mesh::Mode::Lines,
            FRUSTUM_COLOR,
        ));
        meshes.push(b.lines("path", &self.path, json::mesh::Mode::LineStrip, PATH_COLOR));
        b.finish(meshes)
    }
}

/// A square prism from `a` to `b` (the thick line of a triangle-only renderer).
fn prism(a: &Point3<f64>, b: &Point3<f64>, width: f64, color: [f32; 3]) -> Mesh {
    let axis = b - a;
    let Some(dir) = axis.try_normalize(1e-12) else {
        return Mesh::default();
    };
    let helper = if dir.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let u = dir.cross(&helper).normalize() * (0.5 * width);
    let v = dir.cross(&u).normalize() * (0.5 * width);
    let ring = [u + v, -u + v, -u - v, u - v];
    let mut positions: Vec<Point3<f64>> = ring.iter().map(|o| a + o).collect();
    positions.extend(ring.iter().map(|o| b + o));
    let mut triangles = Vec::new();
    for k in 0..4u32 {
        let n = (k + 1) % 4;
        // Side quad k: a_k, a_n, b_n, b_k — wound so the outward side is front.
        triangles.push([k, 4 + n, n]);
        triangles.push([k, 4 + k, 4 + n]);
    }
    triangles.push([0, 2, 1]);
    triangles.push([0, 3, 2]);
    triangles.push([4, 5, 6]);
    triangles.push([4, 6, 7]);
    Mesh {
        positions,
        triangles,
        vertex_colors: vec![color; 8],
        ..Mesh::default()
    }
}

/// Accumulates the binary buffer, views, accessors and materials of one GLB.
#[derive(Default)]
struct GlbBuilder {
    root: json::Root,
    bin: Vec<u8>,
}

impl GlbBuilder {
    fn view(
        &mut self,
        bytes: &[u8],
        target: json::buffer::Target,
    ) -> json::Index<json::buffer::View> {
        while self.bin.len() % 4 != 0 {
            self.bin.push(0);
        }
        let offset = self.bin.len();
        self.bin.extend_from_slice(bytes);
        self.root.push(json::buffer::View {
            buffer: json::Index::new(0),
            byte_length: USize64::from(bytes.len()),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: None,
            name: None,
            target: Some(Valid(target)),
            extensions: None,
            extras: Default::default(),
        })
    }

    fn accessor(
        &mut self,
        view: json::Index<json::buffer::View>,
        count: usize,
        component: json::accessor::ComponentType,
        type_: json::accessor::Type,
        bounds: Option<([f32; 3], [f32; 3])>,
    ) -> json::Index<json::Accessor> {
        self.root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64::from(count),
            component_type: Valid(json::accessor::GenericComponentType(component)),
            extensions: None,
            extras: Default::default(),
            type_: Valid(type_),
            min: bounds.map(|(lo, _)| json::Value::from(lo.to_vec())),
            max: bounds.map(|(_, hi)| json::Value::from(hi.to_vec())),
            name: None,
            normalized: false,
            sparse: None,
        })
    }

    fn positions(&mut self, points: &[Point3<f64>]) -> json::Index<json::Accessor> {
        let flat: Vec<f32> = points
            .iter()
            .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .collect();
        let mut lo = [f32::MAX; 3];
        let mut hi = [f32::MIN; 3];
        for p in flat.chunks_exact(3) {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        if points.is_empty() {
            (lo, hi) = ([0.0; 3], [0.0; 3]);
        }
        let view = self.view(&f32_bytes(&flat), json::buffer::Target::ArrayBuffer);
        self.accessor(
            view,
            points.len(),
            json::accessor::ComponentType::F32,
            json::accessor::Type::Vec3,
            Some((lo, hi)),
        )
    }

    fn material(&mut self, name: &str, color: [f32; 3]) -> json::Index<json::Material> {
        let mut m = json::Material {
            name: Some(name.to_string()),
            double_sided: true,
            ..Default::default()
        };
        m.pbr_metallic_roughness.base_color_factor =
            json::material::PbrBaseColorFactor([color[0], color[1], color[2], 1.0]);
        m.pbr_metallic_roughness.metallic_factor = json::material::StrengthFactor(0.0);
        self.root.push(m)
    }

    fn triangle_mesh(
        &mut self,
        name: &str,
        mesh: &Mesh,
        color: Option<[f32; 3]>,
    ) -> json::Index<json::Mesh> {
        let position = self.positions(&mesh.positions);
        let mut attributes = std::collections::BTreeMap::new();
        attributes.insert(Valid(json::mesh::Semantic::Positions), position);
        if mesh.vertex_colors.len() == mesh.positions.len() && !mesh.positions.is_empty() {
            let flat: Vec<f32> = mesh.vertex_colors.iter().flatten().copied().collect();
            let view = self.view(&f32_bytes(&flat), json::buffer::Target::ArrayBuffer);
            let colors = self.accessor(
                view,
                mesh.positions.len(),
                json::accessor::ComponentType::F32,
                json::accessor::Type::Vec3,
                None,
            );
            attributes.insert(Valid(json::mesh::Semantic::Colors(0)), colors);
        }
        let indices: Vec<u32> = mesh.triangles.iter().flatten().copied().collect();
        let bytes: Vec<u8> = indices.iter().flat_map(|i| i.to_le_bytes()).collect();
        let view = self.view(&bytes, json::buffer::Target::ElementArrayBuffer);
        let index = self.accessor(
            view,
            indices.len(),
            json::accessor::ComponentType::U32,
            json::accessor::Type::Scalar,
            None,
        );
        // White base colour: the vertex colours show through.
        let material = self.material(name, color.unwrap_or([1.0; 3]));
        self.primitive_mesh(
            name,
            attributes,
            Some(index),
            material,
            json::mesh::Mode::Triangles,
        )
    }

    fn lines(
        &mut self,
        name: &str,
        points: &[Point3<f64>],
        mode: json::mesh::Mode,
        color: [f32; 3],
    ) -> json::Index<json::Mesh> {
        let position = self.positions(points);
        let mut attributes = std::collections::BTreeMap::new();
        attributes.insert(Valid(json::mesh::Semantic::Positions), position);
        let material = self.material(name, color);
        self.primitive_mesh(name, attributes, None, material, mode)
    }

    fn primitive_mesh(
        &mut self,
        name: &str,
        attributes: std::collections::BTreeMap<
            json::validation::Checked<json::mesh::Semantic>,
            json::Index<json::Accessor>,
        >,
        indices: Option<json::Index<json::Accessor>>,
        material: json::Index<json::Material>,
        mode: json::mesh::Mode,
    ) -> json::Index<json::Mesh> {
        self.root.push(json::Mesh {
            extensions: None,
            extras: Default::default(),
            name: Some(name.to_string()),
            primitives: vec![json::mesh::Primitive {
                attributes,
                extensions: None,
                extras: Default::default(),
                indices,
                material: Some(material),
                mode: Valid(mode),
                targets: None,
            }],
            weights: None,
        })
    }

    fn finish(mut self, meshes: Vec<json::Index<json::Mesh>>) -> Result<Vec<u8>, ExportError> {
        while self.bin.len() % 4 != 0 {
            self.bin.push(0);
        }
        self.root.push(json::Buffer {
            byte_length: USize64::from(self.bin.len()),
            name: None,
            uri: None,
            extensions: None,
            extras: Default::default(),
        });
        let children: Vec<json::Index<json::Node>> = meshes
            .into_iter()
            .map(|mesh| {
                self.root.push(json::Node {
                    mesh: Some(mesh),
                    ..Default::default()
                })
            })
            .collect();
        // z-up world → y-up glTF: −90° about x.
        let half = std::f32::consts::FRAC_1_SQRT_2;
        let world = self.root.push(json::Node {
            name: Some("osvp plan (world, z up)".into()),
            rotation: Some(json::scene::UnitQuaternion([-half, 0.0, 0.0, half])),
            children: Some(children),
            ..Default::default()
        });
        let scene = self.root.push(json::Scene {
            extensions: None,
            extras: Default::default(),
            name: Some("plan".into()),
            nodes: vec![world],
        });
        self.root.scene = Some(scene);
        self.root.asset.generator = Some(format!("osvp {}", env!("CARGO_PKG_VERSION")));
        let json_bytes =
            json::serialize::to_vec(&self.root).map_err(|e| ExportError::Invalid(e.to_string()))?;
        let glb = gltf::binary::Glb {
            header: gltf::binary::Header {
                magic: *b"glTF",
                version: 2,
                length: 0,
            },
            json: Cow::Owned(json_bytes),
            bin: Some(Cow::Owned(self.bin)),
        };
        glb.to_vec()
            .map_err(|e| ExportError::Invalid(e.to_string()))
    }
}

fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::{plan_mesh, PlanConfig};

    #[test]
    fn glb_holds_the_proxy_markers_frusta_and_path_and_reads_back() {
        let mesh = protocol::shapes::textured_blob(1.0);
        let cfg = PlanConfig {
            views: 32,
            grid: 24,
            samples: 30_000,
            min_views: 4,
            ..PlanConfig::default()
        };
        let plan =
            plan_mesh(&mesh, nalgebra::UnitQuaternion::identity(), true, &cfg).expect("plan");
        let world_from_mesh =
            crate::plan::normalization(&mesh, nalgebra::UnitQuaternion::identity())
                .expect("normalization");
        let proxy = mesh.transformed(&world_from_mesh);
        let scene = PlanScene::new(&plan, &proxy).expect("scene");
        assert_eq!(scene.frusta.len(), 8 * plan.selected.len());
        assert_eq!(scene.path.len(), plan.path.len());
        let bytes = scene.to_glb().expect("glb");
        let (doc, buffers, _) = gltf::import_slice(&bytes).expect("valid glTF");
        let names: Vec<String> = doc
            .meshes()
            .filter_map(|m| m.name().map(str::to_string))
            .collect();
        assert_eq!(
            names,
            ["proxy", "candidate views", "selected views", "path"]
        );
        let count = |name: &str| {
            let m = doc.meshes().find(|m| m.name() == Some(name)).expect("mesh");
            let p = m.primitives().next().expect("primitive");
            let reader = p.reader(|b| Some(&buffers[b.index()]));
            reader.read_positions().map_or(0, |it| it.count())
        };
        assert_eq!(count("proxy"), proxy.positions.len());
        assert_eq!(count("candidate views"), 6 * plan.candidates.len());
        assert_eq!(count("selected views"), 16 * plan.selected.len());
        assert_eq!(count("path"), plan.path.len());
        let tri = scene.triangles();
        assert!(tri.validate().is_ok());
        assert_eq!(tri.vertex_colors.len(), tri.positions.len());
    }
}
