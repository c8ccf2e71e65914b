//! Reading `transforms.json` files that osvp or other tools (nerfstudio, Instant-NGP) wrote.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::{
    io_error, nonzero, normalized_path, DatasetError, DatasetInfo, FrameEntry, Transforms,
};
use crate::camera::{Distortion, Intrinsics};
use crate::geometry::Matrix4RowMajor;

/// Reads `transforms.json` from a dataset folder.
pub fn read_transforms(dir: &Path) -> Result<Transforms, DatasetError> {
    read_split(dir, "transforms.json")
}

/// Reads one JSON file (e.g. `transforms_test.json`) from a dataset folder: any nerfstudio or
/// Instant-NGP file (see [`parse_transforms`]).
pub fn read_split(dir: &Path, json_name: &str) -> Result<Transforms, DatasetError> {
    let path = dir.join(json_name);
    let text = std::fs::read(&path).map_err(io_error(&path))?;
    parse_transforms(&text, dir).map_err(|e| match e {
        DatasetError::Invalid(m) => DatasetError::Invalid(format!("{}: {m}", path.display())),
        other => other,
    })
}

/// The image file a frame's `file_path` names: the path itself, or with `.png` / `.jpg` /
/// `.jpeg` appended (NeRF-synthetic files leave the extension out).
pub fn resolve_image(dir: &Path, file_path: &str) -> Option<PathBuf> {
    let direct = dir.join(file_path);
    if direct.is_file() {
        return Some(direct);
    }
    ["png", "jpg", "jpeg"]
        .iter()
        .map(|ext| dir.join(format!("{file_path}.{ext}")))
        .find(|p| p.is_file())
}

/// A frame as nerfstudio and Instant-NGP write it, intrinsics optional per frame.
#[derive(Deserialize)]
struct RawFrame {
    file_path: String,
    #[serde(default)]
    mask_path: Option<String>,
    transform_matrix: Vec<Vec<f64>>,
    #[serde(flatten)]
    camera: RawCamera,
}

#[derive(Default, Deserialize, PartialEq)]
struct RawCamera {
    #[serde(default)]
    fl_x: Option<f64>,
    #[serde(default)]
    fl_y: Option<f64>,
    #[serde(default)]
    cx: Option<f64>,
    #[serde(default)]
    cy: Option<f64>,
    #[serde(default)]
    w: Option<f64>,
    #[serde(default)]
    h: Option<f64>,
    #[serde(default)]
    camera_angle_x: Option<f64>,
    #[serde(default)]
    camera_angle_y: Option<f64>,
    #[serde(default)]
    k1: Option<f64>,
    #[serde(default)]
    k2: Option<f64>,
    #[serde(default)]
    p1: Option<f64>,
    #[serde(default)]
    p2: Option<f64>,
    #[serde(default)]
    k3: Option<f64>,
}

#[derive(Deserialize)]
struct RawTransforms {
    #[serde(default)]
    camera_model: Option<String>,
    #[serde(flatten)]
    camera: RawCamera,
    frames: Vec<RawFrame>,
    #[serde(default)]
    train_filenames: Option<Vec<String>>,
    #[serde(default)]
    val_filenames: Option<Vec<String>>,
    #[serde(default)]
    test_filenames: Option<Vec<String>>,
    #[serde(default)]
    ply_file_path: Option<String>,
    #[serde(default)]
    scale: Option<f64>,
    #[serde(default)]
    offset: Option<[f64; 3]>,
    #[serde(default)]
    aabb_scale: Option<f64>,
    #[serde(default)]
    osvp: Option<DatasetInfo>,
}

fn matrix4(rows: &[Vec<f64>], frame: usize) -> Result<Matrix4RowMajor, DatasetError> {
    let bad = || {
        DatasetError::Invalid(format!(
            "frame {frame}: transform_matrix must be 4×4 (or 3×4) numbers"
        ))
    };
    if !(rows.len() == 4 || rows.len() == 3) || rows.iter().any(|r| r.len() != 4) {
        return Err(bad());
    }
    let mut m = [[0.0, 0.0, 0.0, 1.0]; 4];
    for (r, row) in rows.iter().enumerate() {
        m[r].copy_from_slice(row);
    }
    if m.iter().flatten().any(|v| !v.is_finite()) {
        return Err(bad());
    }
    Ok(m)
}

fn pixels(v: f64, what: &str) -> Result<u32, DatasetError> {
    if v.is_finite() && v >= 1.0 && v.fract() == 0.0 && v <= f64::from(u32::MAX) {
        Ok(v as u32)
    } else {
        Err(DatasetError::Invalid(format!(
            "{what} = {v} is not an image size"
        )))
    }
}

/// Parses a nerfstudio or Instant-NGP `transforms.json` whose image paths are relative to
/// `dir`. The camera comes from the top-level keys, else from the frames (which must then
/// agree: osvp reads one shared camera); the image size, when no key gives it, from the first
/// image file; the focal length from `fl_x` / `fl_y` or `camera_angle_x` / `camera_angle_y`
/// (radians; a missing one is the other's); the principal point defaults to the centre.
/// Split lists must name frames of the file, as nerfstudio requires.
pub fn parse_transforms(bytes: &[u8], dir: &Path) -> Result<Transforms, DatasetError> {
    let raw: RawTransforms =
        serde_json::from_slice(bytes).map_err(|e| DatasetError::Invalid(e.to_string()))?;
    let first_frame = raw.frames.first().map(|f| &f.camera);
    if let Some(first) = first_frame {
        if raw.frames.iter().any(|f| f.camera != *first) {
            return Err(DatasetError::Invalid(
                "per-frame intrinsics differ between frames; osvp reads one shared camera".into(),
            ));
        }
    }
    let key = |get: fn(&RawCamera) -> Option<f64>| get(&raw.camera).or(first_frame.and_then(get));
    let (w, h) = match (key(|c| c.w), key(|c| c.h)) {
        (Some(w), Some(h)) => (pixels(w, "w")?, pixels(h, "h")?),
        _ => {
            let first = raw.frames.first().ok_or_else(|| {
                DatasetError::Invalid("no frames and no image size (w, h)".into())
            })?;
            let path = resolve_image(dir, &first.file_path).ok_or_else(|| {
                DatasetError::Invalid(format!(
                    "no w / h keys and the first image {} is not there to measure",
                    first.file_path
                ))
            })?;
            image::image_dimensions(&path).map_err(|reason| DatasetError::Encode {
                path: path.clone(),
                reason,
            })?
        }
    };
    let focal = |angle: Option<f64>, size: u32| {
        angle
            .filter(|a| a.is_finite() && *a > 0.0 && *a < std::f64::consts::PI)
            .map(|a| 0.5 * f64::from(size) / (0.5 * a).tan())
    };
    let fl_x = key(|c| c.fl_x).or_else(|| focal(key(|c| c.camera_angle_x), w));
    let fl_y = key(|c| c.fl_y).or_else(|| focal(key(|c| c.camera_angle_y), h));
    let (fl_x, fl_y) = match (fl_x, fl_y) {
        (Some(x), Some(y)) => (x, y),
        (Some(x), None) => (x, x),
        (None, Some(y)) => (y, y),
        (None, None) => {
            return Err(DatasetError::Invalid(
                "no focal length (fl_x / fl_y or camera_angle_x / camera_angle_y)".into(),
            ))
        }
    };
    let cx = key(|c| c.cx).unwrap_or(0.5 * f64::from(w));
    let cy = key(|c| c.cy).unwrap_or(0.5 * f64::from(h));
    let intrinsics = Intrinsics {
        width: w,
        height: h,
        fx: fl_x,
        fy: fl_y,
        cx,
        cy,
        distortion: Distortion {
            k1: key(|c| c.k1).unwrap_or(0.0),
            k2: key(|c| c.k2).unwrap_or(0.0),
            p1: key(|c| c.p1).unwrap_or(0.0),
            p2: key(|c| c.p2).unwrap_or(0.0),
            k3: key(|c| c.k3).unwrap_or(0.0),
        },
    };
    intrinsics.validate().map_err(DatasetError::Invalid)?;
    let frames = raw
        .frames
        .iter()
        .enumerate()
        .map(|(i, f)| {
            Ok(FrameEntry {
                file_path: f.file_path.clone(),
                mask_path: f.mask_path.clone(),
                transform_matrix: matrix4(&f.transform_matrix, i)?,
            })
        })
        .collect::<Result<Vec<_>, DatasetError>>()?;
    let known: std::collections::HashSet<String> = frames
        .iter()
        .map(|f| normalized_path(&f.file_path))
        .collect();
    for (split, list) in [
        ("train", &raw.train_filenames),
        ("val", &raw.val_filenames),
        ("test", &raw.test_filenames),
    ] {
        if let Some(missing) = list
            .iter()
            .flatten()
            .find(|n| !known.contains(&normalized_path(n)))
        {
            return Err(DatasetError::Invalid(format!(
                "{split}_filenames names {missing}, which no frame has"
            )));
        }
    }
    Ok(Transforms {
        camera_model: raw.camera_model.unwrap_or_else(|| "OPENCV".into()),
        fl_x,
        fl_y,
        cx,
        cy,
        w,
        h,
        k1: nonzero(intrinsics.distortion.k1),
        k2: nonzero(intrinsics.distortion.k2),
        p1: nonzero(intrinsics.distortion.p1),
        p2: nonzero(intrinsics.distortion.p2),
        k3: nonzero(intrinsics.distortion.k3),
        frames,
        train_filenames: raw.train_filenames,
        val_filenames: raw.val_filenames,
        test_filenames: raw.test_filenames,
        ply_file_path: raw.ply_file_path,
        scale: raw.scale,
        offset: raw.offset,
        aabb_scale: raw
            .aabb_scale
            .filter(|a| a.fract() == 0.0 && *a >= 1.0 && *a <= 128.0)
            .map(|a| a as u32),
        osvp: raw.osvp,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::Split;

    #[test]
    fn reads_files_other_tools_wrote() {
        let dir = tempfile::tempdir().expect("tempdir");
        let identity = "[[1,0,0,0],[0,1,0,0],[0,0,1,2],[0,0,0,1]]";
        // nerfstudio, hand-written: no osvp key, no camera_model, lists with "./" paths.
        let ns = format!(
            r#"{{"fl_x": 100, "fl_y": 110, "cx": 32, "cy": 24, "w": 64, "h": 48,
               "frames": [{{"file_path": "./images/a.png", "transform_matrix": {identity}}},
                          {{"file_path": "images/b.png", "transform_matrix": {identity}}}],
               "train_filenames": ["images/a.png"], "test_filenames": ["./images/b.png"]}}"#
        );
        let t = parse_transforms(ns.as_bytes(), dir.path()).expect("nerfstudio file");
        assert_eq!((t.w, t.h, t.fl_y), (64, 48, 110.0));
        assert_eq!(t.camera_model, "OPENCV");
        assert_eq!(t.osvp, None);
        assert_eq!(t.split_frames(Split::Train)[0].file_path, "./images/a.png");
        assert_eq!(t.split_frames(Split::Test)[0].file_path, "images/b.png");
        assert!(t.split_frames(Split::Val).is_empty());
        // Instant-NGP / NeRF-synthetic: camera_angle_x only, no size keys, no extension,
        // floats for sizes elsewhere, a 3×4 matrix.
        std::fs::create_dir_all(dir.path().join("train")).expect("dir");
        image::RgbImage::new(40, 20)
            .save(dir.path().join("train/r_0.png"))
            .expect("png");
        let ngp = r#"{"camera_angle_x": 1.5707963267948966, "aabb_scale": 16,
            "frames": [{"file_path": "./train/r_0",
                        "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,4]]}]}"#;
        let t = parse_transforms(ngp.as_bytes(), dir.path()).expect("instant-ngp file");
        assert_eq!((t.w, t.h), (40, 20));
        assert!((t.fl_x - 20.0).abs() < 1e-9, "{}", t.fl_x);
        assert_eq!(t.fl_y, t.fl_x);
        assert_eq!((t.cx, t.cy), (20.0, 10.0));
        assert_eq!(t.frames[0].transform_matrix[3], [0.0, 0.0, 0.0, 1.0]);
        assert_eq!(t.aabb_scale, Some(16));
        assert_eq!(t.split_frames(Split::Train).len(), 1);
        assert!(t.split_frames(Split::Test).is_empty());
        // Per-frame intrinsics (nerfstudio allows them) that agree are the shared camera.
        let per_frame = format!(
            r#"{{"frames": [{{"file_path": "a.png", "fl_x": 50.0, "w": 64.0, "h": 48.0,
                "transform_matrix": {identity}}}]}}"#
        );
        let t = parse_transforms(per_frame.as_bytes(), dir.path()).expect("per-frame camera");
        assert_eq!((t.fl_x, t.fl_y, t.w), (50.0, 50.0, 64));
        // Bad input: clear errors.
        for (bad, why) in [
            (
                r#"{"fl_x": 1, "w": 4, "h": 4, "frames": [{"file_path": "a.png", "transform_matrix": [[1,0],[0,1]]}]}"#.to_string(),
                "4×4",
            ),
            (
                format!(r#"{{"fl_x": 1, "w": 4, "h": 4, "frames": [{{"file_path": "a.png", "transform_matrix": {identity}}}], "test_filenames": ["b.png"]}}"#),
                "no frame has",
            ),
            (
                format!(r#"{{"w": 4, "h": 4, "frames": [{{"file_path": "a.png", "transform_matrix": {identity}}}]}}"#),
                "no focal length",
            ),
            (
                format!(r#"{{"frames": [{{"file_path": "a.png", "fl_x": 5, "w": 4, "h": 4, "transform_matrix": {identity}}}, {{"file_path": "b.png", "fl_x": 6, "w": 4, "h": 4, "transform_matrix": {identity}}}]}}"#),
                "differ",
            ),
            ("{\"frames\": 3}".to_string(), "invalid"),
        ] {
            let err = parse_transforms(bad.as_bytes(), dir.path()).expect_err(why);
            assert!(err.to_string().contains(why), "{err}");
        }
    }
}
