//! The pose-convention test users need most: project `object.obj` with each frame's
//! `transform_matrix` and intrinsics from `transforms.json` and land inside that frame's mask.
//! Only the written files are used, exactly as a NeRF tool would read them.

use std::path::Path;

use nalgebra::{Matrix4, Vector4};
use protocol::dataset::read_transforms;
use sim_agent::free_camera::{render_dataset, RenderOptions};

fn check_dataset(dir: &Path, expected_frames: usize) {
    let t = read_transforms(dir).expect("transforms.json");
    assert_eq!(t.frames.len(), expected_frames);
    let mesh = protocol::mesh_io::load_mesh(&dir.join("object.obj")).expect("object.obj");
    let (mut exact, mut total) = (0usize, 0usize);
    for frame in &t.frames {
        let mask_path = frame.mask_path.as_ref().expect("mask");
        let mask = image::open(dir.join(mask_path))
            .expect("mask png")
            .to_luma8();
        assert_eq!((mask.width(), mask.height()), (t.w, t.h));
        let rgb = image::open(dir.join(&frame.file_path))
            .expect("png")
            .to_rgb8();
        assert_eq!((rgb.width(), rgb.height()), (t.w, t.h));
        let m = frame.transform_matrix;
        let c2w_gl = Matrix4::from_fn(|r, c| m[r][c]);
        let w2c_gl = c2w_gl.try_inverse().expect("invertible");
        let set = |x: i64, y: i64| {
            x >= 0
                && y >= 0
                && (x as u32) < t.w
                && (y as u32) < t.h
                && mask.get_pixel(x as u32, y as u32).0[0] == 255
        };
        for p in &mesh.positions {
            let q = w2c_gl * Vector4::new(p.x, p.y, p.z, 1.0);
            // OpenGL camera: looking down −z, y up.
            assert!(q.z < 0.0, "every vertex is in front of every camera");
            let (x, y, z) = (q.x, -q.y, -q.z);
            let u = t.fl_x * x / z + t.cx;
            let v = t.fl_y * y / z + t.cy;
            let (i, j) = (u.floor() as i64, v.floor() as i64);
            total += 1;
            if set(i, j) {
                exact += 1;
                continue;
            }
            // A silhouette vertex may sit on the boundary between pixel centres (the misses are
            // spread evenly over left/right/up/down neighbours: no half-pixel bias).
            let near = (-1..=1).any(|dy| (-1..=1).any(|dx| set(i + dx, j + dy)));
            assert!(
                near,
                "vertex {p} projects to ({u:.2}, {v:.2}), off the mask"
            );
        }
    }
    assert!(
        exact as f64 >= 0.9 * total as f64,
        "{exact} of {total} vertices exactly inside the mask"
    );
}

#[test]
fn generated_object_dataset_matches_its_masks() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("ds");
    let options = RenderOptions {
        views: 24,
        intrinsics: protocol::Intrinsics::default().scaled_to(320, 240),
        ..RenderOptions::default()
    };
    let summary = render_dataset("generated", &options, &out, &|| {}).expect("renders");
    assert_eq!(summary.frames, 24);
    assert_eq!(summary.view_radius, 3.0);
    check_dataset(&out, 24);
}

#[test]
fn asset_objects_at_world_size_match_their_masks() {
    for name in ["duck", "mug"] {
        if protocol::assets::resolve(name).is_err() {
            eprintln!("skipping {name}: assets not installed");
            continue;
        }
        let dir = tempfile::tempdir().expect("tempdir");
        let out = dir.path().join(name);
        let options = RenderOptions {
            views: 16,
            size: Some(0.09),
            intrinsics: protocol::Intrinsics::default().scaled_to(320, 240),
            ..RenderOptions::default()
        };
        render_dataset(name, &options, &out, &|| {}).expect("renders");
        check_dataset(&out, 16);
        // object.obj is in world units: its radius is the requested size.
        let mesh = protocol::mesh_io::load_mesh(&out.join("object.obj")).expect("obj");
        let c = mesh.vertex_centroid();
        let r = mesh
            .positions
            .iter()
            .map(|p| (p - c).norm())
            .fold(0.0, f64::max);
        assert!((r - 0.09).abs() < 1e-6, "{r}");
        assert!(c.coords.norm() < 1e-6);
    }
}

#[test]
fn bad_render_options_are_clear_errors() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("ds");
    let bad_factor = RenderOptions {
        radius_factor: 0.5,
        ..RenderOptions::default()
    };
    let err = render_dataset("generated", &bad_factor, &out, &|| {}).expect_err("refused");
    assert!(err.to_string().contains("radius factor"), "{err}");
    let err = render_dataset("no-such-object", &RenderOptions::default(), &out, &|| {})
        .expect_err("refused");
    assert!(err.to_string().contains("no-such-object"), "{err}");
    assert!(!out.exists(), "nothing written on error");
}
