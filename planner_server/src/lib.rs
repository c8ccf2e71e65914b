//! The DM-OSVP++ planning pipeline as plain functions, usable without any network.
//!
//! Stages (numbered as in the README's pipeline table): [`localization`] (2), [`view_space`] (3), [`surface_set`] (7),
//! [`visibility`] (8), [`complexity`] (9), [`covering`] (10), [`path`] (11); [`planners`] holds
//! the planner variants, [`proxy`] the proxy-model backends (6), and [`plan`] runs the whole
//! offline pipeline from a mesh to a plan. [`worker`] is the generative worker (any
//! image-to-3D program behind the fleet protocol) and [`registration`] puts its meshes into
//! the world by their silhouettes.

pub mod complexity;
pub mod covering;
pub mod live_view;
pub mod localization;
pub mod path;
pub mod plan;
pub mod planners;
pub mod proxy;
pub mod registration;
pub mod scene_export;
pub mod server;
pub mod service;
pub mod surface_set;
pub mod view_space;
pub mod visibility;
pub mod worker;
