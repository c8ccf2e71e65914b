//! Stage 3: the candidate view space. The generator is pure geometry and lives in
//! [`protocol::view_space`] (robot agents build view spaces too, e.g. `robot_agent check`);
//! re-exported here as the pipeline's stage.

pub use protocol::view_space::*;
