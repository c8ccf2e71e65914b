//! Stage 5: which candidate views to capture as reference images — top, left-or-right and
//! front-or-back along the object's local axes, each the reachable candidate nearest the ideal
//! direction (the paper's rule when the ideal view is unreachable).
//!
//! The object's local axes: z is world up; x is the principal horizontal axis of the carved
//! hull's points (their footprint's longest direction), y completes the frame. For each side
//! pair (±y, ±x) the side whose nearest reachable candidate is closer to ideal is used.
//!
//! The agent gets only the object's centre and size from the server, so it carves the footprint
//! itself from its own carving silhouettes ([`carved_footprint`]): the columns of a horizontal
//! grid around the centre that some point at the object's heights keeps in every silhouette.

use nalgebra::{Point3, Vector3};
use protocol::{Camera, Mask};

/// Cells per side of the footprint grid.
pub const FOOTPRINT_GRID: usize = 64;
/// Heights sampled per grid column.
const FOOTPRINT_LEVELS: usize = 12;

/// The carved footprint of the object seen in `silhouettes` (camera and object mask): the
/// centres of the cells of a [`FOOTPRINT_GRID`]² grid over the square of half-width `size`
/// around `center` whose column, between `center.z - size` and `center.z + size` (not below the
/// table at z = `floor`), holds a point that projects into every silhouette's mask (a point
/// outside a camera's image is not carved by it). Returned at the centre's height.
pub fn carved_footprint(
    silhouettes: &[(Camera, &Mask)],
    center: &Point3<f64>,
    size: f64,
    floor: f64,
) -> Vec<Point3<f64>> {
    let n = FOOTPRINT_GRID;
    let cell = 2.0 * size / n as f64;
    let (z0, z1) = ((center.z - size).max(floor), center.z + size);
    let kept = |p: &Point3<f64>| {
        silhouettes.iter().all(|(camera, mask)| {
            match camera.project_world(p) {
                Some(px) => mask.is_set(px.x.floor() as u32, px.y.floor() as u32),
                // Behind or outside the image: this view cannot carve it.
                None => true,
            }
        })
    };
    let mut out = Vec::new();
    for i in 0..n {
        for j in 0..n {
            let x = center.x - size + (i as f64 + 0.5) * cell;
            let y = center.y - size + (j as f64 + 0.5) * cell;
            let inside = (0..FOOTPRINT_LEVELS).any(|k| {
                let z = z0 + (z1 - z0) * (k as f64 + 0.5) / FOOTPRINT_LEVELS as f64;
                kept(&Point3::new(x, y, z))
            });
            if inside {
                out.push(Point3::new(x, y, center.z));
            }
        }
    }
    out
}

/// Object frame axes from localization points: (x, y, z) unit vectors, z = world up.
pub fn object_axes(points: &[Point3<f64>]) -> [Vector3<f64>; 3] {
    let n = points.len().max(1) as f64;
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |(a, b), p| (a + p.x / n, b + p.y / n));
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in points {
        let (dx, dy) = (p.x - mx, p.y - my);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    // Major axis angle of the 2×2 covariance.
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let x = Vector3::new(angle.cos(), angle.sin(), 0.0);
    let z = Vector3::z();
    [x, z.cross(&x), z]
}

/// Picks up to `count` (1–5) reference views among candidates given as directions from the
/// object centre, considering only `reachable` ones. Order of preference: top, left-or-right,
/// front-or-back, then the remaining sides. Returns candidate indices (distinct).
pub fn reference_views(
    directions: &[Vector3<f64>],
    reachable: &[bool],
    axes: &[Vector3<f64>; 3],
    count: usize,
) -> Vec<usize> {
    let [x, y, z] = *axes;
    let mut chosen: Vec<usize> = Vec::new();
    let nearest = |ideal: &Vector3<f64>, chosen: &[usize]| -> Option<(usize, f64)> {
        directions
            .iter()
            .enumerate()
            .filter(|(i, _)| reachable.get(*i).copied().unwrap_or(false) && !chosen.contains(i))
            .map(|(i, d)| (i, d.normalize().dot(ideal)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
    };
    let mut ideals: Vec<Vec<Vector3<f64>>> = vec![vec![z], vec![y, -y], vec![x, -x]];
    // Beyond three: the sides not used yet.
    ideals.push(vec![-y, y]);
    ideals.push(vec![-x, x]);
    for options in ideals {
        if chosen.len() >= count {
            break;
        }
        let best = options
            .iter()
            .filter_map(|ideal| nearest(ideal, &chosen))
            .max_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((i, _)) = best {
            chosen.push(i);
        }
    }
    chosen
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn picks_top_side_front_and_respects_reachability() {
        let dirs = vec![
            Vector3::new(0.0, 0.0, 1.0),
            Vector3::new(0.0, 1.0, 0.2),
            Vector3::new(0.0, -1.0, 0.2),
            Vector3::new(1.0, 0.0, 0.2),
            Vector3::new(-1.0, 0.0, 0.2),
            Vector3::new(0.7, 0.7, 0.5),
        ];
        let axes = [Vector3::x(), Vector3::y(), Vector3::z()];
        let all = vec![true; dirs.len()];
        let three = reference_views(&dirs, &all, &axes, 3);
        assert_eq!(three.len(), 3);
        assert_eq!(three[0], 0);
        assert!(three[1] == 1 || three[1] == 2);
        assert!(three[2] == 3 || three[2] == 4);
        // The top is unreachable: the nearest reachable candidate to +z replaces it.
        let mut reach = all.clone();
        reach[0] = false;
        let sel = reference_views(&dirs, &reach, &axes, 3);
        assert_eq!(sel[0], 5);
        assert_eq!(reference_views(&dirs, &all, &axes, 5).len(), 5);
        assert!(reference_views(&dirs, &[false; 6], &axes, 3).is_empty());
    }

    #[test]
    fn axes_follow_the_footprint() {
        let pts: Vec<Point3<f64>> = (0..100)
            .map(|i| {
                let t = i as f64 / 99.0 - 0.5;
                Point3::new(t * 0.3 * 0.6, t * 0.3 * 0.8, 0.0)
            })
            .collect();
        let [x, _, z] = object_axes(&pts);
        assert!((x.dot(&Vector3::new(0.6, 0.8, 0.0))).abs() > 0.999);
        assert_eq!(z, Vector3::z());
    }
}
