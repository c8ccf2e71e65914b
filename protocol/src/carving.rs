//! Where the carving views look from: the table-top box a robot's object is carved in and the
//! fixed overview poses around it. The server computes them for every job
//! (`planner_server::localization` re-exports them) and an agent calibrating its empty-cell
//! backgrounds (`robot_agent calibrate-background`) needs the very same poses, so the geometry
//! and the server's default settings live here, where both sides read them.

use nalgebra::{Isometry3, Point3, Vector3};
use serde::Serialize;

/// The server's default centre of the carving region in the robot's base frame (m).
pub const DEFAULT_REGION_CENTER_IN_BASE: [f64; 3] = [0.5, 0.0, 0.0];
/// The server's default half extent of the carving region in x and y (m).
pub const DEFAULT_REGION_HALF: f64 = 0.22;
/// The server's default height of the carving region (m).
pub const DEFAULT_REGION_HEIGHT: f64 = 0.35;
/// The server's default distance of the overview cameras from the region centre (m).
pub const DEFAULT_CARVING_DISTANCE: f64 = 0.45;
/// The server's default number of carving views per job.
pub const DEFAULT_CARVING_VIEWS: usize = 2;

/// The axis-aligned box that is carved (the table-top workspace).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CarvingRegion {
    /// Lower corner.
    pub min: Point3<f64>,
    /// Upper corner.
    pub max: Point3<f64>,
}

impl CarvingRegion {
    /// The region of a robot whose base stands at `world_from_base`: a box `2 half` wide in the
    /// world's x and y and `height` tall, its floor centred on `center_in_base` (a point in the
    /// base frame). The box stays axis-aligned in the world whatever the base's rotation.
    pub fn in_front_of(
        world_from_base: &Isometry3<f64>,
        center_in_base: [f64; 3],
        half: f64,
        height: f64,
    ) -> Self {
        let c = world_from_base * Point3::from(center_in_base);
        Self {
            min: Point3::new(c.x - half, c.y - half, c.z),
            max: Point3::new(c.x + half, c.y + half, c.z + height),
        }
    }
}

/// The fixed overview (carving) poses, in order: from above (tilted 6° towards the base's −y),
/// from the base's −y side at 12° elevation, from its +y side at 12°, and from its −x side (the
/// arm's) at 35°; all `distance` from a point 5 cm above the region's floor centre, the sides
/// those of a base turned by `heading` ([`base_heading`]) about the world's z. Returns up to 4
/// poses (`world_from_camera`).
///
/// Why these: two cones bound an object best when they are orthogonal, and a low side view
/// bounds the height with nearly horizontal rays; measured on the asset objects, a 12° side
/// view halves the 2-view size error of a 35° one (`sim_agent eval-localization`). Why turned
/// with the base: the region lies in front of the base, so the world's −y side of it can be
/// where a turned arm itself stands.
pub fn overview_poses(
    region: &CarvingRegion,
    heading: f64,
    distance: f64,
    count: usize,
) -> Vec<Isometry3<f64>> {
    let c = Point3::new(
        0.5 * (region.min.x + region.max.x),
        0.5 * (region.min.y + region.max.y),
        region.min.z + 0.05,
    );
    let (low, mid) = (12f64.to_radians(), 35f64.to_radians());
    let turn = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), heading);
    let dirs = [
        Vector3::new(0.0, -0.1, 1.0).normalize(),
        Vector3::new(0.0, -low.cos(), low.sin()),
        Vector3::new(0.0, low.cos(), low.sin()),
        Vector3::new(-mid.cos(), 0.0, mid.sin()),
    ];
    dirs.iter()
        .take(count.min(4))
        .map(|d| crate::geometry::look_at(&(c + turn * d * distance), &c, None))
        .collect()
}

/// The direction the base's x axis points in the world's xy plane (rad from the world's x
/// axis): the turn of a base standing on a horizontal floor.
pub fn base_heading(world_from_base: &Isometry3<f64>) -> f64 {
    let x = world_from_base.rotation * Vector3::x();
    x.y.atan2(x.x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_region_follows_the_base_and_the_poses_look_at_its_floor() {
        let base = Isometry3::translation(1.0, 2.0, 0.0)
            * Isometry3::rotation(Vector3::z() * std::f64::consts::FRAC_PI_2);
        let r = CarvingRegion::in_front_of(&base, [0.5, 0.0, 0.0], 0.2, 0.3);
        // 0.5 m along the base's x, which is the world's y after the turn.
        assert!((r.min - Point3::new(0.8, 2.3, 0.0)).norm() < 1e-12);
        assert!((r.max - Point3::new(1.2, 2.7, 0.3)).norm() < 1e-12);
        let poses = overview_poses(&r, base_heading(&base), 0.45, 9);
        assert_eq!(poses.len(), 4);
        let target = Point3::new(1.0, 2.5, 0.05);
        for p in &poses {
            let eye = Point3::from(p.translation.vector);
            assert!(((eye - target).norm() - 0.45).abs() < 1e-9);
            // The optical axis (camera +z) points at the target.
            let axis = p.rotation * Vector3::z();
            assert!(axis.dot(&(target - eye).normalize()) > 1.0 - 1e-9);
        }
    }
}
