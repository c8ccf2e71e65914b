//! The collision model: the arm's link capsules against the table, the object's safety volume
//! (a sphere, or a convex hull from localization) and each other (non-adjacent links), with
//! parry3d distance queries.
//!
//! Rules (documented because they decide what "collision-free" means):
//! - The base link and the first moving link stand on the table, so they are not tested
//!   against it.
//! - Self-collision is tested for link pairs that are not adjacent and are more than
//!   [`SELF_PRUNE_DISTANCE`] apart in the reference (home) configuration. Capsules of short
//!   wrist links sit that close by construction (they hug the same joint), the case a MoveIt
//!   SRDF disables as "always in contact".
//! - A configuration is free with margin `m` when every tested pair is more than `m` apart.
//!   Planning uses a margin and validation uses 0, so a path checked at the planning resolution
//!   (see [`crate::motion`]) stays free everywhere in between.
//!
//! parry3d works in `f32` glam vectors; [`to_parry`] is the one conversion point.

use nalgebra::Point3;
use parry3d::math::{Pose, Vector};
use parry3d::query::PointQuery;
use parry3d::shape::{Capsule, ConvexPolyhedron, Cuboid, Shape};

use crate::arm::{Arm, WorldCapsule};

/// Link pairs closer than this at the home configuration are not tested for self-collision (m).
pub const SELF_PRUNE_DISTANCE: f64 = 0.02;

/// The nalgebra → parry3d boundary.
pub fn to_parry(p: &Point3<f64>) -> Vector {
    Vector::new(p.x as f32, p.y as f32, p.z as f32)
}

/// The object's keep-out volume.
#[derive(Clone, Debug, PartialEq)]
pub enum SafetyVolume {
    /// A sphere (centre, radius) in the world.
    Sphere {
        /// Centre.
        center: Point3<f64>,
        /// Radius (m).
        radius: f64,
    },
    /// The convex hull of points in the world.
    ConvexHull(Vec<Point3<f64>>),
}

/// A box-shaped table whose top is at `top_z`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Table {
    /// Height of the top (m).
    pub top_z: f64,
    /// Centre of the top in x, y.
    pub center_xy: [f64; 2],
    /// Half extents in x, y.
    pub half_extents_xy: [f64; 2],
}

impl Default for Table {
    fn default() -> Self {
        Self {
            top_z: 0.0,
            center_xy: [0.0, 0.0],
            half_extents_xy: [1.5, 1.5],
        }
    }
}

/// What the arm must avoid.
#[derive(Clone, Debug, Default)]
pub struct Environment {
    /// The table, if any.
    pub table: Option<Table>,
    /// The object's safety volume, if known.
    pub object: Option<SafetyVolume>,
}

/// Which two bodies collide (or come closest).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Contact {
    /// Link against the table.
    Table(usize),
    /// Link against the object's safety volume.
    Object(usize),
    /// Two links.
    Links(usize, usize),
}

enum ObstacleShape {
    /// Closed form against capsules (segment–point distance).
    Ball { center: Vector, radius: f32 },
    /// GJK through parry3d's dispatcher.
    General { shape: Box<dyn Shape>, pose: Pose },
}

struct Obstacle {
    shape: ObstacleShape,
    contact: fn(usize) -> Contact,
    skip_links: usize,
}

impl Obstacle {
    fn distance(&self, capsule: &Capsule) -> f64 {
        match &self.shape {
            ObstacleShape::Ball { center, radius } => {
                let d = capsule.segment.distance_to_local_point(*center, true);
                f64::from((d - capsule.radius - radius).max(0.0))
            }
            ObstacleShape::General { shape, pose } => {
                distance(&Pose::IDENTITY, capsule, pose, shape.as_ref())
            }
        }
    }
}

/// A collision checker for one arm in one environment.
pub struct CollisionChecker {
    arm: Arm,
    obstacles: Vec<Obstacle>,
    self_pairs: Vec<(usize, usize)>,
}

/// Why a checker could not be built.
#[derive(Debug, thiserror::Error)]
pub enum CollisionError {
    /// The safety volume is degenerate.
    #[error("invalid safety volume: {0}")]
    SafetyVolume(String),
}

fn capsule_shape(c: &WorldCapsule) -> Capsule {
    Capsule::new(to_parry(&c.a), to_parry(&c.b), c.radius as f32)
}

impl CollisionChecker {
    /// Builds the checker; self-collision pairs are pruned at the arm's home configuration.
    pub fn new(arm: Arm, environment: &Environment) -> Result<Self, CollisionError> {
        let mut obstacles = Vec::new();
        if let Some(t) = environment.table {
            let thickness = 0.05;
            obstacles.push(Obstacle {
                shape: ObstacleShape::General {
                    shape: Box::new(Cuboid::new(Vector::new(
                        t.half_extents_xy[0] as f32,
                        t.half_extents_xy[1] as f32,
                        thickness * 0.5,
                    ))),
                    pose: Pose::translation(
                        t.center_xy[0] as f32,
                        t.center_xy[1] as f32,
                        (t.top_z - f64::from(thickness) * 0.5) as f32,
                    ),
                },
                contact: Contact::Table,
                skip_links: 2,
            });
        }
        match &environment.object {
            Some(SafetyVolume::Sphere { center, radius }) => {
                if !(*radius > 0.0 && radius.is_finite()) {
                    return Err(CollisionError::SafetyVolume(format!(
                        "sphere radius {radius}"
                    )));
                }
                obstacles.push(Obstacle {
                    shape: ObstacleShape::Ball {
                        center: to_parry(center),
                        radius: *radius as f32,
                    },
                    contact: Contact::Object,
                    skip_links: 0,
                });
            }
            Some(SafetyVolume::ConvexHull(points)) => {
                let pts: Vec<Vector> = points.iter().map(to_parry).collect();
                let hull = ConvexPolyhedron::from_convex_hull(&pts).ok_or_else(|| {
                    CollisionError::SafetyVolume("the hull points are degenerate".into())
                })?;
                obstacles.push(Obstacle {
                    shape: ObstacleShape::General {
                        shape: Box::new(hull),
                        pose: Pose::IDENTITY,
                    },
                    contact: Contact::Object,
                    skip_links: 0,
                });
            }
            None => {}
        }
        let capsules = arm.capsules_in_world(&arm.home);
        let mut self_pairs = Vec::new();
        for i in 0..capsules.len() {
            for j in i + 1..capsules.len() {
                let (li, lj) = (capsules[i].link, capsules[j].link);
                if li.abs_diff(lj) <= 1 {
                    continue;
                }
                if capsule_distance(&capsules[i], &capsules[j]) <= SELF_PRUNE_DISTANCE {
                    continue;
                }
                self_pairs.push((i, j));
            }
        }
        Ok(Self {
            arm,
            obstacles,
            self_pairs,
        })
    }

    /// The arm.
    pub fn arm(&self) -> &Arm {
        &self.arm
    }

    /// The self-collision pairs tested (indices into the arm's capsule list).
    pub fn self_pairs(&self) -> &[(usize, usize)] {
        &self.self_pairs
    }

    /// The first pair closer than `margin` at `q`, if any.
    pub fn first_contact(&self, q: &[f64], margin: f64) -> Option<Contact> {
        let capsules = self.arm.capsules_in_world(q);
        let shapes: Vec<Capsule> = capsules.iter().map(capsule_shape).collect();
        for obstacle in &self.obstacles {
            for (c, shape) in capsules.iter().zip(&shapes) {
                if c.link < obstacle.skip_links {
                    continue;
                }
                if obstacle.distance(shape) <= margin {
                    return Some((obstacle.contact)(c.link));
                }
            }
        }
        for &(i, j) in &self.self_pairs {
            if capsule_capsule(&shapes[i], &shapes[j]) <= margin {
                return Some(Contact::Links(capsules[i].link, capsules[j].link));
            }
        }
        None
    }

    /// Whether `q` is within limits and every tested pair is more than `margin` apart.
    pub fn is_free(&self, q: &[f64], margin: f64) -> bool {
        self.arm.chain.within_limits(q) && self.first_contact(q, margin).is_none()
    }

    /// The smallest distance over all tested pairs at `q` (0 when something penetrates).
    pub fn clearance(&self, q: &[f64]) -> f64 {
        let capsules = self.arm.capsules_in_world(q);
        let shapes: Vec<Capsule> = capsules.iter().map(capsule_shape).collect();
        let mut best = f64::MAX;
        for obstacle in &self.obstacles {
            for (c, shape) in capsules.iter().zip(&shapes) {
                if c.link >= obstacle.skip_links {
                    best = best.min(obstacle.distance(shape));
                }
            }
        }
        for &(i, j) in &self.self_pairs {
            best = best.min(capsule_capsule(&shapes[i], &shapes[j]));
        }
        best
    }
}

fn distance(p1: &Pose, s1: &dyn Shape, p2: &Pose, s2: &dyn Shape) -> f64 {
    // Every shape pair used here is supported; an unsupported pair counts as touching so it can
    // never pass as free.
    parry3d::query::distance(p1, s1, p2, s2).map_or(0.0, |d| f64::from(d.distance))
}

/// Capsule–capsule distance in closed form (segment–segment distance minus the radii); GJK
/// through the generic dispatcher costs ~10× more and dominates motion planning.
fn capsule_capsule(a: &Capsule, b: &Capsule) -> f64 {
    let d =
        parry3d::query::details::distance_segment_segment(&Pose::IDENTITY, &a.segment, &b.segment);
    f64::from((d - a.radius - b.radius).max(0.0))
}

fn capsule_distance(a: &WorldCapsule, b: &WorldCapsule) -> f64 {
    capsule_capsule(&capsule_shape(a), &capsule_shape(b))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::{ArmConfig, PoseConfig};

    fn ur5() -> Arm {
        Arm::from_config(&ArmConfig::ur5_at(PoseConfig::identity())).expect("arm")
    }

    #[test]
    fn home_is_free_and_folding_into_the_table_is_not() {
        let checker = CollisionChecker::new(
            ur5(),
            &Environment {
                table: Some(Table::default()),
                object: None,
            },
        )
        .expect("checker");
        let home = checker.arm().home.clone();
        assert!(
            checker.is_free(&home, 0.01),
            "{:?}",
            checker.first_contact(&home, 0.01)
        );
        // Shoulder lifted down by 90° puts the upper arm through the table top.
        let mut down = home.clone();
        down[1] = std::f64::consts::FRAC_PI_2;
        assert!(matches!(
            checker.first_contact(&down, 0.0),
            Some(Contact::Table(_))
        ));
    }

    #[test]
    fn object_sphere_and_hull_block_the_camera() {
        let arm = ur5();
        let home = arm.home.clone();
        let camera = arm.camera_position(&home);
        for object in [
            SafetyVolume::Sphere {
                center: camera,
                radius: 0.05,
            },
            SafetyVolume::ConvexHull(
                (0..8)
                    .map(|k| {
                        let s = |bit: usize| if k & bit == 0 { -0.05 } else { 0.05 };
                        Point3::new(camera.x + s(1), camera.y + s(2), camera.z + s(4))
                    })
                    .collect(),
            ),
        ] {
            let checker = CollisionChecker::new(
                arm.clone(),
                &Environment {
                    table: None,
                    object: Some(object),
                },
            )
            .expect("checker");
            assert!(matches!(
                checker.first_contact(&home, 0.0),
                Some(Contact::Object(_))
            ));
        }
        let bad = CollisionChecker::new(
            arm,
            &Environment {
                table: None,
                object: Some(SafetyVolume::ConvexHull(vec![Point3::origin(); 3])),
            },
        );
        assert!(bad.is_err());
    }

    #[test]
    fn folding_the_elbow_onto_the_base_is_a_self_collision() {
        let checker = CollisionChecker::new(ur5(), &Environment::default()).expect("checker");
        assert!(!checker.self_pairs().is_empty());
        // Elbow fully folded: the forearm lies on the upper arm / wrist hits the base column.
        use std::f64::consts::FRAC_PI_2 as H;
        let q = [0.0, -H, 3.1, -H, -H, 0.0];
        assert!(matches!(
            checker.first_contact(&q, 0.0),
            Some(Contact::Links(_, _))
        ));
    }
}
