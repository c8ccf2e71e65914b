//! Free-camera mode (no arm, camera anywhere), the paper's simulation setup: the object
//! normalised at the origin and rendered from a hemisphere view space, written as a
//! nerfstudio / Instant-NGP dataset with the object mesh exactly as rendered.

use std::path::Path;

use nalgebra::Point3;
use planner_server::view_space::ViewSpace;
use protocol::dataset::{write_dataset, DatasetFrame, DatasetInfo};
use protocol::{Camera, Intrinsics};
use rayon::prelude::*;

use crate::scene::{load_object, Scene};

/// Options of [`render_dataset`].
#[derive(Clone, Debug)]
pub struct RenderOptions {
    /// Number of hemisphere views.
    pub views: usize,
    /// View sphere radius as a multiple of the object radius.
    pub radius_factor: f64,
    /// Object radius in world units (default 1, the paper's normalisation).
    pub size: Option<f64>,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            views: 144,
            radius_factor: 3.0,
            size: None,
            intrinsics: Intrinsics::default(),
        }
    }
}

/// Why rendering a dataset failed.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// Bad options.
    #[error("invalid render options: {0}")]
    Options(String),
    /// The object could not be set up.
    #[error(transparent)]
    Scene(#[from] crate::scene::SceneError),
    /// The view space could not be built.
    #[error(transparent)]
    ViewSpace(#[from] planner_server::view_space::ViewSpaceError),
    /// Writing failed.
    #[error(transparent)]
    Dataset(#[from] protocol::dataset::DatasetError),
}

/// What was written.
#[derive(Clone, Debug)]
pub struct RenderSummary {
    /// Number of frames.
    pub frames: usize,
    /// Object radius in world units.
    pub object_radius: f64,
    /// View sphere radius.
    pub view_radius: f64,
}

/// Renders dataset frames (RGB + mask) at `poses`, in parallel; `on_frame` after each.
pub fn render_frames(
    renderer: &crate::render::Renderer,
    poses: &[nalgebra::Isometry3<f64>],
    intrinsics: &protocol::Intrinsics,
    on_frame: &(dyn Fn() + Sync),
) -> Vec<DatasetFrame> {
    poses
        .par_iter()
        .map(|&world_from_camera| {
            let frame = renderer.render(&Camera {
                intrinsics: *intrinsics,
                world_from_camera,
            });
            on_frame();
            DatasetFrame {
                image: frame.image,
                mask: Some(frame.mask),
                world_from_camera,
            }
        })
        .collect()
}

/// Renders `object` (catalogue name, file, or `generated`) from a hemisphere view space into
/// the dataset folder `out`; `on_frame` is called once per rendered frame (progress).
pub fn render_dataset(
    object: &str,
    options: &RenderOptions,
    out: &Path,
    on_frame: &(dyn Fn() + Sync),
) -> Result<RenderSummary, RenderError> {
    options
        .intrinsics
        .validate()
        .map_err(RenderError::Options)?;
    if !(options.radius_factor > 1.0 && options.radius_factor.is_finite()) {
        return Err(RenderError::Options(format!(
            "radius factor must be > 1 (the camera must be outside the object), got {}",
            options.radius_factor
        )));
    }
    let size = options.size.unwrap_or(1.0);
    let (model, up) = load_object(object)?;
    let scene = Scene::free(&model, up, size)?;
    let view_space = ViewSpace::hemisphere(
        Point3::origin(),
        options.radius_factor * size,
        options.views,
    )?;
    let renderer = scene.renderer();
    let poses: Vec<_> = view_space
        .views
        .iter()
        .map(|v| v.world_from_camera)
        .collect();
    let frames = render_frames(&renderer, &poses, &options.intrinsics, on_frame);
    let info = DatasetInfo {
        units: "world units (the object's radius is object_radius)".into(),
        camera_convention: "transform_matrix = camera-to-world, OpenGL camera axes (x right, y up, looking down -z); not re-centred or rescaled".into(),
        object_center: Some([0.0; 3]),
        object_radius: Some(size),
        source: format!(
            "osvp sim_agent render: object {object}, {} hemisphere views at radius {}",
            options.views,
            options.radius_factor * size
        ),
    };
    let object_mesh = scene.object.clone();
    let write_object = move |dir: &Path| {
        protocol::mesh_io::write_obj(&object_mesh, &dir.join("object.obj"))
            .map_err(|e| e.to_string())
    };
    write_dataset(out, &options.intrinsics, &frames, info, &write_object)?;
    Ok(RenderSummary {
        frames: frames.len(),
        object_radius: size,
        view_radius: options.radius_factor * size,
    })
}
