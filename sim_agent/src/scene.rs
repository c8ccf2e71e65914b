//! The simulated world: a table whose top is the plane z = 0, one object standing on it at a
//! given or random pose and size, a plain background and world-fixed Lambertian lighting. The
//! free-camera variant (no table, object normalised at the origin) is the paper's simulation
//! setup.

use nalgebra::{Point3, Similarity3, Translation3, UnitQuaternion};
use protocol::assets::UpAxis;
use protocol::{Material, Mesh};
use rand::Rng;

use crate::render::{Lighting, Renderer};

/// Background colour (dark blue-grey: far from table and typical object colours, which the
/// colour-difference segmentation of real images relies on).
pub const BACKGROUND: [u8; 3] = [38, 44, 58];

/// Where and how big the object stands on the table.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placement {
    /// Centre of the object's footprint (m).
    pub xy: [f64; 2],
    /// Roll, pitch, yaw (rad) applied after turning the model's up axis to +z.
    pub rpy: [f64; 3],
    /// Object radius: largest vertex distance from the vertex centroid (m).
    pub radius: f64,
}

impl Placement {
    /// A random upright placement: yaw uniform, centre within `spread` of `xy`, radius in
    /// `radius_range`.
    pub fn random(rng: &mut impl Rng, xy: [f64; 2], spread: f64, radius_range: (f64, f64)) -> Self {
        let r = if radius_range.1 > radius_range.0 {
            rng.random_range(radius_range.0..radius_range.1)
        } else {
            radius_range.0
        };
        Self {
            xy: [
                xy[0] + rng.random_range(-spread..=spread),
                xy[1] + rng.random_range(-spread..=spread),
            ],
            rpy: [0.0, 0.0, rng.random_range(0.0..std::f64::consts::TAU)],
            radius: r,
        }
    }
}

/// Why a scene could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The object could not be found or loaded.
    #[error("{0}")]
    Object(String),
    /// The placement is unusable.
    #[error("invalid placement: {0}")]
    Placement(String),
}

/// Name of the procedurally generated textured object (needs no assets).
pub const GENERATED_OBJECT: &str = "generated";

/// Loads an object by catalogue name, file path, or [`GENERATED_OBJECT`]; returns the mesh in
/// its own coordinates and its up axis.
pub fn load_object(name_or_path: &str) -> Result<(Mesh, UpAxis), SceneError> {
    if name_or_path == GENERATED_OBJECT {
        return Ok((protocol::shapes::textured_blob(1.0), UpAxis::Z));
    }
    let (path, up) = protocol::assets::resolve(name_or_path).map_err(SceneError::Object)?;
    let mesh =
        protocol::mesh_io::load_mesh(&path).map_err(|e| SceneError::Object(e.to_string()))?;
    mesh.validate()
        .map_err(|e| SceneError::Object(format!("{}: {e}", path.display())))?;
    Ok((mesh, up))
}

/// A scene ready to render.
#[derive(Clone)]
pub struct Scene {
    /// The object in world coordinates.
    pub object: Mesh,
    /// The transform applied to the model file's coordinates.
    pub world_from_model: Similarity3<f64>,
    /// The table top (z = 0), if any.
    pub table: Option<Mesh>,
    /// Lighting.
    pub lighting: Lighting,
}

/// Transform that puts the vertex centroid at the origin, the up axis on +z and the largest
/// vertex distance at `radius`.
pub fn normalizing_transform(
    model: &Mesh,
    up: UpAxis,
    radius: f64,
) -> Result<Similarity3<f64>, SceneError> {
    if !(radius > 0.0 && radius.is_finite()) {
        return Err(SceneError::Placement(format!("radius {radius}")));
    }
    let rot = up.z_up_from_model();
    let c = model.vertex_centroid().coords;
    let max = model
        .positions
        .iter()
        .map(|p| (p.coords - c).norm())
        .fold(0.0, f64::max);
    if !(max > 0.0 && max.is_finite()) {
        return Err(SceneError::Object("the mesh has no extent".into()));
    }
    let s = radius / max;
    Ok(Similarity3::from_parts(
        Translation3::from(-(rot * c) * s),
        rot,
        s,
    ))
}

/// The table top: a 2 × 2 m checkered quad centred at `center_xy`.
pub fn table_mesh(center_xy: [f64; 2]) -> Mesh {
    let texture = protocol::shapes::checker_texture(256, 8, [196, 170, 128], [168, 140, 100]);
    let (x, y, h) = (center_xy[0], center_xy[1], 1.0);
    Mesh {
        positions: vec![
            Point3::new(x - h, y - h, 0.0),
            Point3::new(x + h, y - h, 0.0),
            Point3::new(x + h, y + h, 0.0),
            Point3::new(x - h, y + h, 0.0),
        ],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        // 8 repeats of an 8-cell checker: 3.1 cm squares.
        tex_coords: vec![[0.0, 0.0], [8.0, 0.0], [8.0, 8.0], [0.0, 8.0]],
        vertex_colors: Vec::new(),
        triangle_materials: vec![0, 0],
        materials: vec![Material {
            name: "table".into(),
            diffuse: [0.7, 0.6, 0.45],
            texture: Some(std::sync::Arc::new(texture)),
        }],
    }
}

impl Scene {
    /// The object standing on the table: normalised, rotated by `placement.rpy`, lowered so
    /// its lowest vertex touches z = 0 and moved to `placement.xy`.
    pub fn on_table(model: &Mesh, up: UpAxis, placement: &Placement) -> Result<Self, SceneError> {
        if !placement
            .xy
            .iter()
            .chain(&placement.rpy)
            .all(|v| v.is_finite())
        {
            return Err(SceneError::Placement("non-finite pose".into()));
        }
        let normalize = normalizing_transform(model, up, placement.radius)?;
        let turn =
            UnitQuaternion::from_euler_angles(placement.rpy[0], placement.rpy[1], placement.rpy[2]);
        let turned = Similarity3::from_parts(Translation3::identity(), turn, 1.0) * normalize;
        let min_z = model
            .positions
            .iter()
            .map(|p| (turned * p).z)
            .fold(f64::MAX, f64::min);
        let lift = Translation3::new(placement.xy[0], placement.xy[1], -min_z);
        let world_from_model =
            Similarity3::from_parts(lift, UnitQuaternion::identity(), 1.0) * turned;
        Ok(Self {
            object: model.transformed(&world_from_model),
            world_from_model,
            table: Some(table_mesh([0.0, 0.0])),
            lighting: Lighting::default(),
        })
    }

    /// Free-camera scene: no table, the object normalised at the origin with radius `radius`.
    pub fn free(model: &Mesh, up: UpAxis, radius: f64) -> Result<Self, SceneError> {
        let world_from_model = normalizing_transform(model, up, radius)?;
        Ok(Self {
            object: model.transformed(&world_from_model),
            world_from_model,
            table: None,
            lighting: Lighting::default(),
        })
    }

    /// Ground truth: the object's vertex centroid and radius (largest vertex distance).
    pub fn object_center_and_radius(&self) -> (Point3<f64>, f64) {
        let c = self.object.vertex_centroid();
        let r = self
            .object
            .positions
            .iter()
            .map(|p| (p - c).norm())
            .fold(0.0, f64::max);
        (c, r)
    }

    /// A renderer for this scene.
    pub fn renderer(&self) -> Renderer {
        let mut meshes = vec![(self.object.clone(), true)];
        if let Some(t) = &self.table {
            meshes.push((t.clone(), false));
        }
        Renderer::new(meshes, BACKGROUND, self.lighting)
    }

    /// A renderer of the empty cell: the scene without the object (background calibration).
    pub fn empty_renderer(&self) -> Renderer {
        let meshes = self.table.iter().map(|t| (t.clone(), false)).collect();
        Renderer::new(meshes, BACKGROUND, self.lighting)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn placed_object_stands_on_the_table_at_its_size() {
        let (mesh, up) = load_object(GENERATED_OBJECT).expect("generated");
        let placement = Placement {
            xy: [0.5, -0.1],
            rpy: [0.0, 0.0, 1.0],
            radius: 0.1,
        };
        let scene = Scene::on_table(&mesh, up, &placement).expect("scene");
        let (c, r) = scene.object_center_and_radius();
        assert!((r - 0.1).abs() < 1e-9);
        let (min, _) = scene.object.bounds();
        assert!(min.z.abs() < 1e-12);
        // The footprint centre is the centroid's x, y.
        assert!((c.x - 0.5).abs() < 1e-9 && (c.y + 0.1).abs() < 1e-9);
        assert!(Scene::on_table(
            &mesh,
            up,
            &Placement {
                radius: 0.0,
                ..placement
            }
        )
        .is_err());
        assert!(Scene::on_table(
            &mesh,
            up,
            &Placement {
                xy: [f64::NAN, 0.0],
                ..placement
            }
        )
        .is_err());
        assert!(load_object("no-such-object").is_err());
    }
}
