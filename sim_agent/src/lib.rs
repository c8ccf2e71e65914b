//! The simulated osvp world: the scene (table, object, lighting), a deterministic CPU renderer,
//! the simulated arm implementing [`robot_agent::Robot`], and free-camera dataset rendering.

pub mod coverage_metrics;
pub mod diffusion_worker;
pub mod eval_plots;
pub mod evaluation;
pub mod fleet;
pub mod free_camera;
pub mod localization_eval;
pub mod montage;
pub mod reconstruct;
/// The renderer lives in `protocol` (the generative worker registers meshes by their
/// silhouettes with it); re-exported under its old path.
pub use protocol::render;
pub mod scene;
pub mod scoring;
pub mod seed_points;
pub mod server_bench;
pub mod sim_arm;
pub mod sim_driver;
pub mod workcell;
pub mod world_priority;
