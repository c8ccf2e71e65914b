//! Golden-file tests against the original libraries' outputs on the duck
//! (`tests/data/duck_golden.json`: PCL 1.13 PFHRGB histograms and complexity, OctoMap 1.9
//! visibility; `tests/data/README.md` says how they were made).

use std::path::PathBuf;

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use planner_server::complexity::{complexity_with_normals, pfhrgb_counts, ComplexityParams};
use planner_server::surface_set::{SurfaceSet, VoxelGrid};
use planner_server::view_space::{min_separation, ViewSpace};
use planner_server::visibility::{compute, VisibilityParams};
use protocol::Intrinsics;
use serde_json::Value;

fn reference_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data")
}

fn golden() -> Value {
    let path = reference_dir().join("duck_golden.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("golden JSON parses")
}

fn f(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

fn golden_surface(g: &Value) -> (SurfaceSet, Vec<[f32; 3]>) {
    let centers = g["centers"].as_array().expect("centers");
    let colors = g["colors"].as_array().expect("colors");
    let normals = g["normals"].as_array().expect("normals");
    let grid = VoxelGrid::cube(Point3::origin(), 1.0, 50);
    let pts: Vec<(Point3<f64>, [u8; 3], Vector3<f64>)> = centers
        .iter()
        .zip(colors)
        .map(|(c, col)| {
            let c = c.as_array().expect("xyz");
            let col = col.as_array().expect("rgb");
            (
                Point3::new(f(&c[0]), f(&c[1]), f(&c[2])),
                [0, 1, 2].map(|k| col[k].as_u64().expect("u8") as u8),
                Vector3::zeros(),
            )
        })
        .collect();
    let surface = SurfaceSet::from_points(grid, &pts).expect("golden voxels fit the grid");
    // The golden centres are exactly our lattice's voxel centres, in the same order.
    for (p, (q, _, _)) in surface.points.iter().zip(&pts) {
        assert!((p.position - q).norm() < 1e-9);
    }
    let n: Vec<[f32; 3]> = normals
        .iter()
        .map(|n| {
            let n = n.as_array().expect("n");
            [0, 1, 2].map(|k| f(&n[k]) as f32)
        })
        .collect();
    (surface, n)
}

#[test]
fn pfhrgb_histograms_match_pcl() {
    let g = golden();
    let (surface, normals) = golden_surface(&g);
    let queries: Vec<usize> = g["pfhrgb_queries"]
        .as_array()
        .expect("queries")
        .iter()
        .map(|q| q.as_u64().expect("index") as usize)
        .collect();
    let hists = g["pfhrgb_histograms"].as_array().expect("histograms");
    let counts = pfhrgb_counts(&surface, &normals, 2.5, &queries);
    let mut mismatched_bins = 0;
    for (k, (ours, theirs)) in counts.iter().zip(hists).enumerate() {
        let theirs: Vec<f64> = theirs.as_array().expect("250 bins").iter().map(f).collect();
        assert_eq!(theirs.len(), 250);
        let pairs: u32 = ours[..125].iter().sum();
        assert!(pairs > 0, "query {k} has no pairs");
        // PCL adds 100 / (k(k-1)/2) per pair; every pair is counted (each half sums to 200).
        let incr = 200.0 / f64::from(pairs);
        for b in 0..250 {
            // PCL accumulates the increments in f32; the count its value implies must be ours.
            let diff = (theirs[b] / incr - f64::from(ours[b])).abs();
            if diff > 0.05 {
                mismatched_bins += 1;
                eprintln!(
                    "query {} bin {b}: ours {} theirs {}",
                    queries[k],
                    f64::from(ours[b]) * incr,
                    theirs[b]
                );
            }
        }
    }
    assert_eq!(mismatched_bins, 0, "bins differing from PCL");
}

#[test]
fn complexity_matches_pcl_entropy() {
    let g = golden();
    let (surface, normals) = golden_surface(&g);
    let c = complexity_with_normals(&surface, normals, &ComplexityParams::default());
    let max = c.raw.iter().copied().fold(0.0, f64::max);
    // PCL's float histogram sums carry ~1e-5 relative rounding; entropies agree to that.
    assert!(
        (max - f(&g["complexity_raw_max"])).abs() < 1e-4,
        "max {max} vs {}",
        f(&g["complexity_raw_max"])
    );
    let queries = g["pfhrgb_queries"].as_array().expect("queries");
    for (k, q) in queries.iter().enumerate() {
        let q = q.as_u64().expect("index") as usize;
        assert!(
            (c.raw[q] - f(&g["complexity_raw"][k])).abs() < 1e-4,
            "raw {q}: {} vs {}",
            c.raw[q],
            f(&g["complexity_raw"][k])
        );
        assert!(
            (c.normalized[q] - f(&g["complexity"][k])).abs() < 1e-4,
            "C {q}"
        );
    }
}

/// The golden file's camera convention: x_cam = normalize(−z_cam × Y).
fn golden_pose(position: Point3<f64>) -> Isometry3<f64> {
    let z = (Point3::origin() - position).normalize();
    let x = (-z).cross(&Vector3::y()).normalize();
    let y = z.cross(&x);
    let r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        Matrix3::from_columns(&[x, y, z]),
    ));
    Isometry3::from_parts(Translation3::from(position.coords), r)
}

fn reference_hemisphere() -> Vec<Vector3<f64>> {
    let text = std::fs::read_to_string(reference_dir().join("hemisphere_144.txt"))
        .expect("reference hemisphere");
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l
                .split_whitespace()
                .map(|t| t.parse().expect("number"))
                .collect();
            Vector3::new(v[0], v[1], v[2])
        })
        .collect()
}

#[test]
fn our_hemisphere_is_at_least_as_even_as_the_reference() {
    let reference = reference_hemisphere();
    assert_eq!(reference.len(), 144);
    let theirs = min_separation(&reference).to_degrees();
    let ours =
        min_separation(&planner_server::view_space::hemisphere_directions(144).expect("solves"))
            .to_degrees();
    assert!(theirs > 12.6 && theirs < 12.64, "{theirs}");
    assert!(ours >= theirs, "ours {ours:.3}° < reference {theirs:.3}°");
}

#[test]
fn visibility_agrees_with_octomap_on_the_large_majority_of_voxels() {
    let g = golden();
    let (surface, _) = golden_surface(&g);
    let mut views = ViewSpace::from_directions(Point3::origin(), 3.0, &reference_hemisphere());
    for v in &mut views.views {
        v.world_from_camera = golden_pose(v.position);
    }
    let intrinsics = Intrinsics {
        width: 640,
        height: 480,
        fx: f64::from(610.4045_f32),
        fy: f64::from(608.884_46_f32),
        cx: f64::from(324.763_55_f32),
        cy: f64::from(248.343_54_f32),
        distortion: Default::default(),
    };
    // castRay semantics: no back-face test (the golden points carry no outward normals anyway).
    let vis = compute(
        &surface,
        &views,
        &VisibilityParams {
            intrinsics,
            max_incidence: None,
        },
    );
    for (view, seen) in g["visibility"].as_object().expect("views") {
        let v: usize = view.parse().expect("view index");
        let theirs: std::collections::BTreeSet<usize> = seen
            .as_array()
            .expect("list")
            .iter()
            .map(|x| x.as_u64().expect("idx") as usize)
            .collect();
        let ours: std::collections::BTreeSet<usize> = vis.points_of(v).into_iter().collect();
        let both = ours.intersection(&theirs).count();
        let either = ours.union(&theirs).count();
        let jaccard = both as f64 / either as f64;
        eprintln!(
            "view {v}: ours {} theirs {} common {both} (Jaccard {jaccard:.3})",
            ours.len(),
            theirs.len()
        );
        assert!(jaccard > 0.85, "view {v}: Jaccard {jaccard:.3}");
    }
}
