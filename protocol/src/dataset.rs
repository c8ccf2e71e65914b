//! Posed-image datasets in the nerfstudio / Instant-NGP `transforms.json` layout, which NeRF and
//! Gaussian-splatting tools read directly.
//!
//! Layout of a dataset folder: `transforms.json`, `images/frame_NNNNN.png` (RGB) and
//! `masks/frame_NNNNN.png` (single channel, 255 = object). `transform_matrix` is the
//! camera-to-world matrix in the OpenGL camera convention (x right, y up, looking down −z), in
//! world units (metres), never re-centred or rescaled; `osvp` in the file says so and carries
//! the scene facts. Pixel coordinates are continuous with pixel `(i, j)` covering
//! `[i, i+1) × [j, j+1)` (centre at `i + 0.5`), the convention nerfstudio and Instant-NGP use.
//!
//! [`write_dataset`] writes into a temporary sibling folder and renames it into place, so a
//! reader never sees a half-written dataset.

use std::path::{Path, PathBuf};

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;
use crate::geometry::{opengl_c2w, to_row_major, Matrix4RowMajor};
use crate::image::{Mask, RgbImage};

/// One frame's entry in `transforms.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameEntry {
    /// Image path relative to the dataset folder.
    pub file_path: String,
    /// Mask path relative to the dataset folder.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask_path: Option<String>,
    /// Camera-to-world, OpenGL camera axes, row-major.
    pub transform_matrix: Matrix4RowMajor,
}

/// Facts osvp adds to `transforms.json` (other tools ignore the key).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetInfo {
    /// Units of `transform_matrix` translations.
    pub units: String,
    /// The camera convention of `transform_matrix`.
    pub camera_convention: String,
    /// Where the object is (centre) and how big (radius), in world units, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_center: Option<[f64; 3]>,
    /// Object radius (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_radius: Option<f64>,
    /// Free-form provenance (object, planner, robot).
    #[serde(default)]
    pub source: String,
}

/// The whole `transforms.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Transforms {
    /// Camera model name (`OPENCV`, no distortion).
    pub camera_model: String,
    /// Focal length x (px).
    pub fl_x: f64,
    /// Focal length y (px).
    pub fl_y: f64,
    /// Principal point x (px).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
    /// Width (px).
    pub w: u32,
    /// Height (px).
    pub h: u32,
    /// Frames.
    pub frames: Vec<FrameEntry>,
    /// Instant-NGP: positions map to `p * scale + offset` (written when the object is known:
    /// the object's centre to (0.5, 0.5, 0.5), its radius to 0.25; nerfstudio ignores it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<f64>,
    /// Instant-NGP offset (see `scale`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub offset: Option<[f64; 3]>,
    /// Instant-NGP scene bound as a multiple of the unit cube (the cameras at 3 radii fit in 4).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aabb_scale: Option<u32>,
    /// osvp's facts.
    pub osvp: DatasetInfo,
}

/// One posed capture to write.
#[derive(Clone, Debug)]
pub struct DatasetFrame {
    /// The image.
    pub image: RgbImage,
    /// The mask, if any.
    pub mask: Option<Mask>,
    /// Camera pose, OpenCV axes.
    pub world_from_camera: Isometry3<f64>,
}

/// Why a dataset could not be written.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// File system failure.
    #[error("{path}: {reason}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The cause.
        reason: std::io::Error,
    },
    /// Inconsistent frames.
    #[error("invalid dataset: {0}")]
    Invalid(String),
    /// Writing an extra file failed.
    #[error("writing dataset extras: {0}")]
    Extra(String),
    /// PNG encoding failed.
    #[error("{path}: {reason}")]
    Encode {
        /// The path.
        path: PathBuf,
        /// The cause.
        reason: image::ImageError,
    },
}

/// Builds the `transforms.json` content for frames with shared intrinsics; image paths are
/// `{folder}images/frame_NNNNN.png` (`folder` is empty or ends with `/`).
pub fn transforms(
    intrinsics: &Intrinsics,
    frames: &[DatasetFrame],
    info: DatasetInfo,
    folder: &str,
) -> Transforms {
    let ngp = match (info.object_center, info.object_radius) {
        (Some(c), Some(r)) if r > 0.0 && r.is_finite() => {
            let scale = 0.25 / r;
            Some((
                scale,
                [0.5 - c[0] * scale, 0.5 - c[1] * scale, 0.5 - c[2] * scale],
            ))
        }
        _ => None,
    };
    Transforms {
        camera_model: "OPENCV".into(),
        fl_x: intrinsics.fx,
        fl_y: intrinsics.fy,
        cx: intrinsics.cx,
        cy: intrinsics.cy,
        w: intrinsics.width,
        h: intrinsics.height,
        frames: frames
            .iter()
            .enumerate()
            .map(|(i, f)| FrameEntry {
                file_path: format!("{folder}images/frame_{i:05}.png"),
                mask_path: f
                    .mask
                    .as_ref()
                    .map(|_| format!("{folder}masks/frame_{i:05}.png")),
                transform_matrix: to_row_major(&opengl_c2w(&f.world_from_camera)),
            })
            .collect(),
        scale: ngp.map(|(s, _)| s),
        offset: ngp.map(|(_, o)| o),
        aabb_scale: ngp.map(|_| 4),
        osvp: info,
    }
}

fn encode(
    data: &[u8],
    w: u32,
    h: u32,
    color: image::ExtendedColorType,
) -> Result<Vec<u8>, image::ImageError> {
    use image::ImageEncoder as _;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out).write_image(data, w, h, color)?;
    Ok(out)
}

/// Encodes an RGB image as PNG bytes.
pub fn encode_png(image: &RgbImage) -> Result<Vec<u8>, image::ImageError> {
    encode(
        &image.data,
        image.width,
        image.height,
        image::ExtendedColorType::Rgb8,
    )
}

/// Encodes a mask as a single-channel PNG (0 / 255).
pub fn encode_mask_png(mask: &Mask) -> Result<Vec<u8>, image::ImageError> {
    let data: Vec<u8> = mask
        .data
        .iter()
        .map(|&m| if m != 0 { 255 } else { 0 })
        .collect();
    encode(&data, mask.width, mask.height, image::ExtendedColorType::L8)
}

/// Writes a dataset folder atomically (see the module documentation); `extra` writes further
/// files into the (temporary) folder it is given, before the rename. An existing folder at
/// `dir` is replaced.
pub fn write_dataset(
    dir: &Path,
    intrinsics: &Intrinsics,
    frames: &[DatasetFrame],
    info: DatasetInfo,
    extra: &dyn Fn(&Path) -> Result<(), String>,
) -> Result<Transforms, DatasetError> {
    for (i, f) in frames.iter().enumerate() {
        if f.image.width != intrinsics.width
            || f.image.height != intrinsics.height
            || !f.image.is_consistent()
        {
            return Err(DatasetError::Invalid(format!(
                "frame {i} is {}×{} but the intrinsics are {}×{}",
                f.image.width, f.image.height, intrinsics.width, intrinsics.height
            )));
        }
        if let Some(m) = &f.mask {
            if m.width != f.image.width || m.height != f.image.height {
                return Err(DatasetError::Invalid(format!(
                    "frame {i}: mask size differs"
                )));
            }
        }
    }
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |reason| DatasetError::Io { path, reason }
    };
    let parent = dir
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(io(parent))?;
    let name = dir
        .file_name()
        .ok_or_else(|| DatasetError::Invalid(format!("{} is not a folder name", dir.display())))?
        .to_string_lossy()
        .to_string();
    let tmp = parent.join(format!(".{name}.partial-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    let result = (|| {
        let content = write_split(&tmp, "transforms.json", "", intrinsics, frames, info)?;
        extra(&tmp).map_err(DatasetError::Extra)?;
        Ok(content)
    })();
    let content = match result {
        Ok(c) => c,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    if dir.exists() {
        std::fs::remove_dir_all(dir).map_err(io(dir))?;
    }
    std::fs::rename(&tmp, dir).map_err(io(dir))?;
    Ok(content)
}

/// Writes one split of a dataset into an existing folder: the images and masks under
/// `{dir}/{folder}images|masks/`, then `{dir}/{json_name}` last (so a reader that finds the JSON
/// finds every file it names). The training split is `("transforms.json", "")`; a held-out test
/// split is e.g. `("transforms_test.json", "test/")`. Not atomic by itself: [`write_dataset`]
/// calls it inside its temporary folder.
pub fn write_split(
    dir: &Path,
    json_name: &str,
    folder: &str,
    intrinsics: &Intrinsics,
    frames: &[DatasetFrame],
    info: DatasetInfo,
) -> Result<Transforms, DatasetError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |reason| DatasetError::Io { path, reason }
    };
    for sub in ["images", "masks"] {
        let d = dir.join(format!("{folder}{sub}"));
        std::fs::create_dir_all(&d).map_err(io(&d))?;
    }
    let content = transforms(intrinsics, frames, info, folder);
    for (f, entry) in frames.iter().zip(&content.frames) {
        let path = dir.join(&entry.file_path);
        let png = encode_png(&f.image).map_err(|reason| DatasetError::Encode {
            path: path.clone(),
            reason,
        })?;
        std::fs::write(&path, png).map_err(io(&path))?;
        if let (Some(m), Some(rel)) = (&f.mask, &entry.mask_path) {
            let path = dir.join(rel);
            let png = encode_mask_png(m).map_err(|reason| DatasetError::Encode {
                path: path.clone(),
                reason,
            })?;
            std::fs::write(&path, png).map_err(io(&path))?;
        }
    }
    let json_path = dir.join(json_name);
    let json =
        serde_json::to_vec_pretty(&content).map_err(|e| DatasetError::Invalid(e.to_string()))?;
    std::fs::write(&json_path, json).map_err(io(&json_path))?;
    Ok(content)
}

/// Reads `transforms.json` from a dataset folder.
pub fn read_transforms(dir: &Path) -> Result<Transforms, DatasetError> {
    read_split(dir, "transforms.json")
}

/// Reads one split's JSON (e.g. `transforms_test.json`) from a dataset folder.
pub fn read_split(dir: &Path, json_name: &str) -> Result<Transforms, DatasetError> {
    let path = dir.join(json_name);
    let text = std::fs::read(&path).map_err(|reason| DatasetError::Io {
        path: path.clone(),
        reason,
    })?;
    serde_json::from_slice(&text)
        .map_err(|e| DatasetError::Invalid(format!("{}: {e}", path.display())))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn writes_and_reads_back_with_opengl_poses() {
        let dir = tempfile::tempdir().expect("tempdir");
        let out = dir.path().join("ds");
        let intr = Intrinsics::default().scaled_to(8, 6);
        let pose = crate::geometry::look_at(&Point3::new(0.0, -3.0, 1.0), &Point3::origin(), None);
        let mut mask = Mask::new(8, 6);
        mask.data[3] = 1;
        let frames = vec![DatasetFrame {
            image: RgbImage::new(8, 6),
            mask: Some(mask),
            world_from_camera: pose,
        }];
        let info = DatasetInfo {
            units: "m".into(),
            camera_convention: "opengl".into(),
            object_center: None,
            object_radius: None,
            source: "test".into(),
        };
        let note =
            |dir: &Path| std::fs::write(dir.join("note.txt"), b"x").map_err(|e| e.to_string());
        write_dataset(&out, &intr, &frames, info.clone(), &note).expect("writes");
        let t = read_transforms(&out).expect("reads");
        assert_eq!(t.frames.len(), 1);
        assert!(out.join("images/frame_00000.png").is_file());
        assert!(out.join("note.txt").is_file());
        let m = image::open(out.join("masks/frame_00000.png"))
            .expect("png")
            .to_luma8();
        assert_eq!(m.get_pixel(3, 0).0[0], 255);
        // OpenGL c2w: the camera looks down its −z, so −z column = viewing direction.
        let c2w = t.frames[0].transform_matrix;
        let forward = -nalgebra::Vector3::new(c2w[0][2], c2w[1][2], c2w[2][2]);
        let expected = (Point3::origin() - Point3::new(0.0, -3.0, 1.0)).normalize();
        assert!((forward - expected).norm() < 1e-12);
        // A mismatched image size is refused and leaves the old dataset in place.
        let bad = vec![DatasetFrame {
            image: RgbImage::new(4, 4),
            mask: None,
            world_from_camera: pose,
        }];
        assert!(write_dataset(&out, &intr, &bad, info, &|_| Ok(())).is_err());
        assert!(out.join("transforms.json").is_file());
    }
}
