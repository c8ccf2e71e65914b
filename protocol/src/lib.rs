//! The osvp fleet's shared vocabulary.
//!
//! Everything two parties of the fleet must agree on lives here and only here: poses and their
//! naming (`a_from_b`), camera models and the OpenCV/OpenGL conventions, images, coloured meshes and
//! how they are read from files, and the names of the everyday objects the simulator uses.
//! The fleet's wire messages ([`messages`], one `encode`/`decode` pair) and every Zenoh key
//! expression ([`keys`]) live here too, and the rule that places a robot's job on one of several
//! servers ([`placement`]). The deterministic CPU rasteriser ([`render`]) lives here so that the
//! simulator and the generative worker's silhouette registration share it. There is no runtime
//! and no network code in this crate.

pub mod assets;
pub mod camera;
pub mod carving;
pub mod client;
pub mod dataset;
pub mod geometry;
pub mod image;
pub mod keys;
pub mod local_path;
pub mod mesh;
pub mod mesh_io;
pub mod messages;
pub mod monitoring;
pub mod numeric;
pub mod placement;
pub mod point_cloud;
pub mod render;
pub mod shapes;
pub mod view_space;

pub use camera::{Camera, Distortion, Intrinsics};
pub use geometry::{look_at, Matrix4RowMajor};
pub use image::{Mask, RgbImage};
pub use mesh::{Material, Mesh, Texture};
