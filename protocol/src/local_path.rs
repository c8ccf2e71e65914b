//! The collision-free local path between two camera positions around an object's safety sphere
//! (centre `c`, radius `r`): the straight segment if it misses the sphere, else the shortest path
//! that wraps it — tangent segment, minor great-circle arc in the plane through both points and
//! `c`, tangent segment (`line–arc–line`). The planner uses its length as the edge cost of the
//! global path and the agent moves the camera along its waypoints, so both sides agree on it.

use nalgebra::{Point3, Vector3};

/// Length of the collision-free local path from `a` to `b` around the sphere.
pub fn local_path_length(
    a: &Point3<f64>,
    b: &Point3<f64>,
    center: &Point3<f64>,
    radius: f64,
) -> f64 {
    if !wraps_sphere(a, b, center, radius) {
        return (b - a).norm();
    }
    let (da, db) = ((a - center).norm(), (b - center).norm());
    let theta = crate::geometry::angle_between(&(a - center), &(b - center));
    let ta = (da * da - radius * radius).sqrt();
    let tb = (db * db - radius * radius).sqrt();
    let arc = theta - (radius / da).acos() - (radius / db).acos();
    ta + tb + radius * arc.max(0.0)
}

/// Whether the local path must wrap the sphere: the segment passes inside it and both ends are
/// outside (an end inside the sphere leaves only the straight segment).
fn wraps_sphere(a: &Point3<f64>, b: &Point3<f64>, center: &Point3<f64>, radius: f64) -> bool {
    radius > 0.0
        && (a - center).norm() > radius
        && (b - center).norm() > radius
        && segment_hits_sphere(a, b, center, radius)
}

/// Whether the open segment `a → b` passes strictly inside the sphere.
pub fn segment_hits_sphere(
    a: &Point3<f64>,
    b: &Point3<f64>,
    center: &Point3<f64>,
    radius: f64,
) -> bool {
    let d = b - a;
    let len2 = d.norm_squared();
    let t = if len2 > 0.0 {
        ((center - a).dot(&d) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + d * t - center).norm() < radius - 1e-12
}

/// Waypoints of the local path (the two end points, plus the tangent points and arc samples
/// `max_arc_step` radians apart when the path wraps the sphere).
pub fn local_path_points(
    a: &Point3<f64>,
    b: &Point3<f64>,
    center: &Point3<f64>,
    radius: f64,
    max_arc_step: f64,
) -> Vec<Point3<f64>> {
    if !wraps_sphere(a, b, center, radius) {
        return vec![*a, *b];
    }
    let (da, db) = ((a - center).norm(), (b - center).norm());
    let ua = (a - center) / da;
    let ub = (b - center) / db;
    // Orthonormal basis of the plane through a, b and the centre.
    let normal = ua.cross(&ub).try_normalize(1e-12).unwrap_or_else(|| {
        ua.cross(&Vector3::z())
            .try_normalize(1e-12)
            .unwrap_or_else(|| ua.cross(&Vector3::x()).normalize())
    });
    let e1 = ua;
    let e2 = normal.cross(&e1);
    let theta = if ua.cross(&ub).norm() < 1e-12 {
        std::f64::consts::PI
    } else {
        crate::geometry::angle_between(&ua, &ub)
    };
    let start = (radius / da).acos();
    let end = theta - (radius / db).acos();
    let steps = (((end - start) / max_arc_step.max(1e-3)).ceil() as usize).max(1);
    let mut pts = vec![*a];
    for k in 0..=steps {
        let phi = start + (end - start) * k as f64 / steps as f64;
        pts.push(center + (e1 * phi.cos() + e2 * phi.sin()) * radius);
    }
    pts.push(*b);
    pts
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_arc_line_matches_the_closed_form() {
        // Antipodal points at distance 3 around a sphere of radius 1: two tangents √8 each and
        // an arc of π − 2 acos(1/3).
        let a = Point3::new(3.0, 0.0, 0.0);
        let b = Point3::new(-3.0, 0.0, 0.0);
        let expected = 2.0 * 8f64.sqrt() + (std::f64::consts::PI - 2.0 * (1.0f64 / 3.0).acos());
        assert!((local_path_length(&a, &b, &Point3::origin(), 1.0) - expected).abs() < 1e-12);
        // The waypoint polyline approaches the same length and never enters the sphere.
        let pts = local_path_points(
            &a,
            &Point3::new(0.0, 3.0, 0.0),
            &Point3::origin(),
            2.5,
            0.001,
        );
        let len: f64 = pts.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
        let exact = local_path_length(&a, &Point3::new(0.0, 3.0, 0.0), &Point3::origin(), 2.5);
        assert!((len - exact).abs() < 1e-5, "{len} vs {exact}");
        for w in pts.windows(2) {
            assert!(!segment_hits_sphere(
                &w[0],
                &w[1],
                &Point3::origin(),
                2.5 - 1e-6
            ));
        }
        // A segment that misses the sphere is straight.
        let c = Point3::new(3.0, 1.0, 0.0);
        assert!((local_path_length(&a, &c, &Point3::origin(), 1.0) - 1.0).abs() < 1e-12);
    }
}
