//! Posed-image datasets in the nerfstudio / Instant-NGP `transforms.json` layout, which NeRF and
//! Gaussian-splatting tools read directly.
//!
//! Layout of a dataset folder written by [`write_dataset_parts`]: `transforms.json` lists every
//! frame, the plan's (training) views `images/train_NNNNN.png` and the held-out views
//! `images/eval_NNNNN.png`, with masks under `masks/` (single channel, 255 = object). When there
//! are held-out views it also carries nerfstudio's split lists: `train_filenames` (the training
//! views), `val_filenames` and `test_filenames` (both the held-out views). nerfstudio's
//! `nerfstudio-data` dataparser uses these lists whenever one is present, whatever its
//! `--eval-mode`; the file names also contain `train` / `eval`, so `--eval-mode filename` picks
//! the same split without them. `transforms_train.json` and `transforms_test.json` hold the two
//! splits alone (same image paths, no lists) for tools that train on every frame of the file
//! they are given (Instant-NGP, NeRF-synthetic readers). `ply_file_path` names seed points
//! (`points3D.ply`, see [`crate::point_cloud`]) in the frame of `transform_matrix`.
//!
//! `transform_matrix` is the camera-to-world matrix in the OpenGL camera convention (x right, y
//! up, looking down −z), in world units (metres), never re-centred or rescaled; `osvp` in the
//! file says so and carries the scene facts. Pixel coordinates are continuous with pixel
//! `(i, j)` covering `[i, i+1) × [j, j+1)` (centre at `i + 0.5`), the convention nerfstudio and
//! Instant-NGP use.
//!
//! [`write_dataset_parts`] writes into a temporary sibling folder and renames it into place, so
//! a reader never sees a half-written dataset. [`read_transforms`] reads any nerfstudio or
//! Instant-NGP `transforms.json` (shared or per-frame intrinsics, or `camera_angle_x`).

use std::path::{Path, PathBuf};

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::camera::{Distortion, Intrinsics};
use crate::geometry::{opengl_c2w, to_row_major, Matrix4RowMajor};
use crate::image::{Mask, RgbImage};
use crate::point_cloud::{write_ply_points, ColoredPoint, PointCloudError};

mod read;
pub use read::{parse_transforms, read_split, read_transforms, resolve_image};

/// The seed point file a dataset's `ply_file_path` names.
pub const SEED_POINTS_FILE: &str = "points3D.ply";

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

/// The whole `transforms.json`, with one shared camera (resolved on reading when a file gives
/// per-frame intrinsics or only `camera_angle_x`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Transforms {
    /// Camera model name (`OPENCV`: pinhole with the OpenCV distortion `k1 k2 p1 p2 k3`).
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
    /// OpenCV radial distortion k1 (nerfstudio and Instant-NGP read `k1 k2 k3 p1 p2` at the
    /// top level; absent = 0, and osvp writes only those that are not 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k1: Option<f64>,
    /// Radial distortion k2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k2: Option<f64>,
    /// Tangential distortion p1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p1: Option<f64>,
    /// Tangential distortion p2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p2: Option<f64>,
    /// Radial distortion k3.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k3: Option<f64>,
    /// Frames.
    pub frames: Vec<FrameEntry>,
    /// nerfstudio: the training frames' `file_path`s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_filenames: Option<Vec<String>>,
    /// nerfstudio: the frames evaluated during training.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_filenames: Option<Vec<String>>,
    /// nerfstudio: the frames `ns-eval` scores.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub test_filenames: Option<Vec<String>>,
    /// nerfstudio: seed points (PLY, relative to the folder, the frame of `transform_matrix`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ply_file_path: Option<String>,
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
    /// osvp's facts (absent in files other tools wrote).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub osvp: Option<DatasetInfo>,
}

/// nerfstudio's dataparser splits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Split {
    /// What a model trains on.
    Train,
    /// What is evaluated during training.
    Val,
    /// What `ns-eval` (and `sim_agent score`) scores.
    Test,
}

impl Transforms {
    /// Whether the file carries any of nerfstudio's split lists.
    pub fn has_split_lists(&self) -> bool {
        self.train_filenames.is_some()
            || self.val_filenames.is_some()
            || self.test_filenames.is_some()
    }

    /// The frames of `split` as nerfstudio's dataparser picks them when lists are present: the
    /// frames whose `file_path` a list names (a missing list is an empty split; nerfstudio
    /// refuses such a file). Without lists, every frame trains and nothing is held out.
    pub fn split_frames(&self, split: Split) -> Vec<&FrameEntry> {
        if !self.has_split_lists() {
            return match split {
                Split::Train => self.frames.iter().collect(),
                Split::Val | Split::Test => Vec::new(),
            };
        }
        let list = match split {
            Split::Train => &self.train_filenames,
            Split::Val => &self.val_filenames,
            Split::Test => &self.test_filenames,
        };
        let names: std::collections::HashSet<String> =
            list.iter().flatten().map(|n| normalized_path(n)).collect();
        self.frames
            .iter()
            .filter(|f| names.contains(&normalized_path(&f.file_path)))
            .collect()
    }

    /// The intrinsics of the shared camera.
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics {
            width: self.w,
            height: self.h,
            fx: self.fl_x,
            fy: self.fl_y,
            cx: self.cx,
            cy: self.cy,
            distortion: Distortion {
                k1: self.k1.unwrap_or(0.0),
                k2: self.k2.unwrap_or(0.0),
                p1: self.p1.unwrap_or(0.0),
                p2: self.p2.unwrap_or(0.0),
                k3: self.k3.unwrap_or(0.0),
            },
        }
    }
}

/// A coefficient as `transforms.json` carries it: absent when zero.
fn nonzero(c: f64) -> Option<f64> {
    (c != 0.0).then_some(c)
}

/// A relative path as nerfstudio compares them (`pathlib`): `.` components and repeated
/// separators dropped.
fn normalized_path(p: &str) -> String {
    let parts: Vec<&str> = p
        .split('/')
        .filter(|c| !c.is_empty() && *c != ".")
        .collect();
    let joined = parts.join("/");
    if p.starts_with('/') {
        format!("/{joined}")
    } else {
        joined
    }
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

/// Seed points of a dataset and where they came from (a PLY header comment).
#[derive(Clone, Copy, Debug)]
pub struct SeedPoints<'a> {
    /// Points in the dataset's (world) frame.
    pub points: &'a [ColoredPoint],
    /// Provenance, e.g. "carved from the captured views' masks".
    pub source: &'a str,
}

/// Everything one dataset folder holds besides extra files.
#[derive(Clone, Debug)]
pub struct DatasetParts<'a> {
    /// The shared camera.
    pub intrinsics: &'a Intrinsics,
    /// The training views (a plan's views in visiting order).
    pub train: &'a [DatasetFrame],
    /// The held-out views (may be empty).
    pub held_out: &'a [DatasetFrame],
    /// Seed points for `ply_file_path`, if any.
    pub seed_points: Option<SeedPoints<'a>>,
    /// osvp's facts.
    pub info: DatasetInfo,
}

/// Why a dataset could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// File system failure.
    #[error("{path}: {reason}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The cause.
        #[source]
        reason: std::io::Error,
    },
    /// Inconsistent frames or an unreadable file.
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
        #[source]
        reason: image::ImageError,
    },
    /// The seed points could not be written.
    #[error(transparent)]
    SeedPoints(#[from] PointCloudError),
}

fn instant_ngp_keys(info: &DatasetInfo) -> Option<(f64, [f64; 3])> {
    match (info.object_center, info.object_radius) {
        (Some(c), Some(r)) if r > 0.0 && r.is_finite() => {
            let scale = 0.25 / r;
            Some((
                scale,
                [0.5 - c[0] * scale, 0.5 - c[1] * scale, 0.5 - c[2] * scale],
            ))
        }
        _ => None,
    }
}

fn frame_entries(frames: &[DatasetFrame], folder: &str, stem: &str) -> Vec<FrameEntry> {
    frames
        .iter()
        .enumerate()
        .map(|(i, f)| FrameEntry {
            file_path: format!("{folder}images/{stem}_{i:05}.png"),
            mask_path: f
                .mask
                .as_ref()
                .map(|_| format!("{folder}masks/{stem}_{i:05}.png")),
            transform_matrix: to_row_major(&opengl_c2w(&f.world_from_camera)),
        })
        .collect()
}

fn shell(intrinsics: &Intrinsics, frames: Vec<FrameEntry>, info: DatasetInfo) -> Transforms {
    let ngp = instant_ngp_keys(&info);
    Transforms {
        camera_model: "OPENCV".into(),
        fl_x: intrinsics.fx,
        fl_y: intrinsics.fy,
        cx: intrinsics.cx,
        cy: intrinsics.cy,
        w: intrinsics.width,
        h: intrinsics.height,
        k1: nonzero(intrinsics.distortion.k1),
        k2: nonzero(intrinsics.distortion.k2),
        p1: nonzero(intrinsics.distortion.p1),
        p2: nonzero(intrinsics.distortion.p2),
        k3: nonzero(intrinsics.distortion.k3),
        frames,
        train_filenames: None,
        val_filenames: None,
        test_filenames: None,
        ply_file_path: None,
        scale: ngp.map(|(s, _)| s),
        offset: ngp.map(|(_, o)| o),
        aabb_scale: ngp.map(|_| 4),
        osvp: Some(info),
    }
}

/// Builds one split's `transforms.json` content for frames with shared intrinsics; image
/// paths are `{folder}images/frame_NNNNN.png` (`folder` is empty or ends with `/`).
pub fn transforms(
    intrinsics: &Intrinsics,
    frames: &[DatasetFrame],
    info: DatasetInfo,
    folder: &str,
) -> Transforms {
    shell(intrinsics, frame_entries(frames, folder, "frame"), info)
}

/// The three JSON files of a dataset (see the module documentation): `transforms.json` (every
/// frame, with the split lists when views are held out), and when views are held out
/// `transforms_train.json` and `transforms_test.json`.
pub fn dataset_transforms(parts: &DatasetParts<'_>) -> Vec<(&'static str, Transforms)> {
    let train = frame_entries(parts.train, "", "train");
    let held_out = frame_entries(parts.held_out, "", "eval");
    let with_ply = |mut t: Transforms| {
        t.ply_file_path = parts.seed_points.map(|_| SEED_POINTS_FILE.to_string());
        t
    };
    let all: Vec<FrameEntry> = train.iter().chain(&held_out).cloned().collect();
    let mut main = with_ply(shell(parts.intrinsics, all, parts.info.clone()));
    if held_out.is_empty() {
        return vec![("transforms.json", main)];
    }
    let names = |e: &[FrameEntry]| Some(e.iter().map(|f| f.file_path.clone()).collect());
    main.train_filenames = names(&train);
    main.val_filenames = names(&held_out);
    main.test_filenames = names(&held_out);
    vec![
        ("transforms.json", main),
        (
            "transforms_train.json",
            with_ply(shell(parts.intrinsics, train, parts.info.clone())),
        ),
        (
            "transforms_test.json",
            with_ply(shell(parts.intrinsics, held_out, parts.info.clone())),
        ),
    ]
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

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError {
    let path = path.to_path_buf();
    move |reason| DatasetError::Io { path, reason }
}

fn check_frames(intrinsics: &Intrinsics, frames: &[DatasetFrame]) -> Result<(), DatasetError> {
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
    Ok(())
}

/// Writes a dataset folder of training views only (no split lists, no seed points)
/// atomically; `extra` writes further files into the (temporary) folder it is given, before
/// the rename. An existing folder at `dir` is replaced.
pub fn write_dataset(
    dir: &Path,
    intrinsics: &Intrinsics,
    frames: &[DatasetFrame],
    info: DatasetInfo,
    extra: &dyn Fn(&Path) -> Result<(), String>,
) -> Result<Transforms, DatasetError> {
    let parts = DatasetParts {
        intrinsics,
        train: frames,
        held_out: &[],
        seed_points: None,
        info,
    };
    write_dataset_parts(dir, &parts, extra)
}

/// Writes a dataset folder (training views, held-out views, seed points; see the module
/// documentation) atomically; `extra` writes further files into the (temporary) folder it is
/// given, before the rename. An existing folder at `dir` is replaced. Returns the content of
/// `transforms.json`.
pub fn write_dataset_parts(
    dir: &Path,
    parts: &DatasetParts<'_>,
    extra: &dyn Fn(&Path) -> Result<(), String>,
) -> Result<Transforms, DatasetError> {
    check_frames(parts.intrinsics, parts.train)?;
    check_frames(parts.intrinsics, parts.held_out)?;
    let parent = dir
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(io_error(parent))?;
    let name = dir
        .file_name()
        .ok_or_else(|| DatasetError::Invalid(format!("{} is not a folder name", dir.display())))?
        .to_string_lossy()
        .to_string();
    // Removed on every early return; renamed into place at the end.
    let prefix = format!(".{name}.partial-");
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix);
    // As `create_dir` makes folders (0o777 less the umask), not owner-only.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        builder.permissions(std::fs::Permissions::from_mode(0o777));
    }
    let tmp = builder.tempdir_in(parent).map_err(io_error(parent))?;
    let mut files = dataset_transforms(parts);
    for sub in ["images", "masks"] {
        let d = tmp.path().join(sub);
        std::fs::create_dir_all(&d).map_err(io_error(&d))?;
    }
    let (_, main) = &files[0];
    let frames = parts.train.iter().chain(parts.held_out);
    for (f, entry) in frames.zip(&main.frames) {
        write_frame(tmp.path(), f, entry)?;
    }
    if let Some(seeds) = parts.seed_points {
        write_ply_points(
            &tmp.path().join(SEED_POINTS_FILE),
            seeds.points,
            &format!("osvp seed points: {}", seeds.source),
        )?;
    }
    extra(tmp.path()).map_err(DatasetError::Extra)?;
    for (json_name, content) in &files {
        let path = tmp.path().join(json_name);
        let json =
            serde_json::to_vec_pretty(content).map_err(|e| DatasetError::Invalid(e.to_string()))?;
        std::fs::write(&path, json).map_err(io_error(&path))?;
    }
    if dir.exists() {
        std::fs::remove_dir_all(dir).map_err(io_error(dir))?;
    }
    std::fs::rename(tmp.path(), dir).map_err(io_error(dir))?;
    // Nothing is left at the temporary path to remove.
    let _ = tmp.keep();
    let (_, main) = files.swap_remove(0);
    Ok(main)
}

fn write_frame(dir: &Path, f: &DatasetFrame, entry: &FrameEntry) -> Result<(), DatasetError> {
    let path = dir.join(&entry.file_path);
    let png = encode_png(&f.image).map_err(|reason| DatasetError::Encode {
        path: path.clone(),
        reason,
    })?;
    std::fs::write(&path, png).map_err(io_error(&path))?;
    if let (Some(m), Some(rel)) = (&f.mask, &entry.mask_path) {
        let path = dir.join(rel);
        let png = encode_mask_png(m).map_err(|reason| DatasetError::Encode {
            path: path.clone(),
            reason,
        })?;
        std::fs::write(&path, png).map_err(io_error(&path))?;
    }
    Ok(())
}

/// Writes one split of a dataset into an existing folder: the images and masks under
/// `{dir}/{folder}images|masks/frame_NNNNN.png`, then `{dir}/{json_name}` last (so a reader
/// that finds the JSON finds every file it names). Not atomic by itself; datasets with
/// held-out views are written whole by [`write_dataset_parts`].
pub fn write_split(
    dir: &Path,
    json_name: &str,
    folder: &str,
    intrinsics: &Intrinsics,
    frames: &[DatasetFrame],
    info: DatasetInfo,
) -> Result<Transforms, DatasetError> {
    for sub in ["images", "masks"] {
        let d = dir.join(format!("{folder}{sub}"));
        std::fs::create_dir_all(&d).map_err(io_error(&d))?;
    }
    let content = transforms(intrinsics, frames, info, folder);
    for (f, entry) in frames.iter().zip(&content.frames) {
        write_frame(dir, f, entry)?;
    }
    let json_path = dir.join(json_name);
    let json =
        serde_json::to_vec_pretty(&content).map_err(|e| DatasetError::Invalid(e.to_string()))?;
    std::fs::write(&json_path, json).map_err(io_error(&json_path))?;
    Ok(content)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    fn info() -> DatasetInfo {
        DatasetInfo {
            units: "m".into(),
            camera_convention: "opengl".into(),
            object_center: None,
            object_radius: None,
            source: "test".into(),
        }
    }

    #[test]
    fn distortion_goes_into_transforms_json_as_nerf_tools_read_it() {
        let dir = tempfile::tempdir().expect("tempdir");
        let out = dir.path().join("ds");
        let mut intr = Intrinsics::default().scaled_to(8, 6);
        intr.distortion = Distortion {
            k1: -0.21,
            k2: 0.05,
            p1: 0.001,
            p2: 0.0,
            k3: -0.003,
        };
        let frames = vec![DatasetFrame {
            image: RgbImage::new(8, 6),
            mask: None,
            world_from_camera: Isometry3::identity(),
        }];
        write_dataset(&out, &intr, &frames, info(), &|_| Ok(())).expect("writes");
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("transforms.json")).expect("reads"))
                .expect("json");
        // nerfstudio's nerfstudio-data parser and Instant-NGP both read these top-level keys
        // with camera_model OPENCV; a zero coefficient is left out (both default it to 0).
        assert_eq!(json["camera_model"], "OPENCV");
        assert_eq!(json["k1"], -0.21);
        assert_eq!(json["k2"], 0.05);
        assert_eq!(json["p1"], 0.001);
        assert!(json.get("p2").is_none());
        assert_eq!(json["k3"], -0.003);
        let t = read_transforms(&out).expect("reads back");
        assert_eq!(t.intrinsics().distortion, intr.distortion);
        // A pinhole camera writes no distortion keys at all.
        write_dataset(
            &out,
            &Intrinsics::default().scaled_to(8, 6),
            &frames,
            info(),
            &|_| Ok(()),
        )
        .expect("writes");
        let text = std::fs::read_to_string(out.join("transforms.json")).expect("reads");
        assert!(!text.contains("\"k1\""), "{text}");
    }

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
        let info = info();
        let note =
            |dir: &Path| std::fs::write(dir.join("note.txt"), b"x").map_err(|e| e.to_string());
        write_dataset(&out, &intr, &frames, info.clone(), &note).expect("writes");
        let t = read_transforms(&out).expect("reads");
        assert_eq!(t.frames.len(), 1);
        assert!(!t.has_split_lists(), "nothing held out, no lists");
        assert!(out.join("images/train_00000.png").is_file());
        assert!(out.join("note.txt").is_file());
        let m = image::open(out.join("masks/train_00000.png"))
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
        let leftovers: Vec<_> = std::fs::read_dir(dir.path())
            .expect("dir")
            .filter_map(Result::ok)
            .filter(|e| e.file_name().to_string_lossy().contains("partial"))
            .collect();
        assert!(leftovers.is_empty(), "the failed write left {leftovers:?}");
    }

    #[test]
    fn held_out_views_and_seed_points_follow_nerfstudio_semantics() {
        let dir = tempfile::tempdir().expect("tempdir");
        let out = dir.path().join("ds");
        let intr = Intrinsics::default().scaled_to(8, 6);
        let frame = |x: f64| DatasetFrame {
            image: RgbImage::new(8, 6),
            mask: Some(Mask::new(8, 6)),
            world_from_camera: crate::geometry::look_at(
                &Point3::new(x, -3.0, 1.0),
                &Point3::origin(),
                None,
            ),
        };
        let train = vec![frame(0.0), frame(0.5), frame(1.0)];
        let held_out = vec![frame(-1.0), frame(-0.5)];
        let points = [ColoredPoint {
            position: Point3::new(0.1, 0.2, 0.3),
            color: [9, 8, 7],
        }];
        let parts = DatasetParts {
            intrinsics: &intr,
            train: &train,
            held_out: &held_out,
            seed_points: Some(SeedPoints {
                points: &points,
                source: "test",
            }),
            info: DatasetInfo {
                object_center: Some([0.0; 3]),
                object_radius: Some(0.5),
                ..info()
            },
        };
        let written = write_dataset_parts(&out, &parts, &|_| Ok(())).expect("writes");
        let t = read_transforms(&out).expect("reads");
        // What was written reads back (JSON floats to within rounding).
        assert_eq!(t.frames.len(), written.frames.len());
        for (a, b) in t.frames.iter().zip(&written.frames) {
            assert_eq!((&a.file_path, &a.mask_path), (&b.file_path, &b.mask_path));
            let diff = a
                .transform_matrix
                .iter()
                .flatten()
                .zip(b.transform_matrix.iter().flatten())
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max);
            assert!(diff < 1e-12, "{diff}");
        }
        assert!((t.fl_y - written.fl_y).abs() < 1e-9);
        assert_eq!(t.test_filenames, written.test_filenames);
        assert_eq!(t.osvp, written.osvp);
        assert_eq!(t.frames.len(), 5, "one file lists every frame");
        let paths = |s: Split| -> Vec<String> {
            t.split_frames(s)
                .iter()
                .map(|f| f.file_path.clone())
                .collect()
        };
        assert_eq!(
            paths(Split::Train),
            [
                "images/train_00000.png",
                "images/train_00001.png",
                "images/train_00002.png"
            ]
        );
        assert_eq!(
            paths(Split::Test),
            ["images/eval_00000.png", "images/eval_00001.png"]
        );
        assert_eq!(paths(Split::Val), paths(Split::Test));
        // nerfstudio's `--eval-mode filename` rule (basename contains train / eval) agrees.
        for f in &t.frames {
            let base = f.file_path.rsplit('/').next().unwrap_or_default();
            let listed_train = paths(Split::Train).contains(&f.file_path);
            assert_eq!(base.contains("train"), listed_train, "{base}");
            assert_eq!(base.contains("eval"), !listed_train, "{base}");
            assert!(out.join(&f.file_path).is_file());
        }
        assert_eq!(t.ply_file_path.as_deref(), Some(SEED_POINTS_FILE));
        let seeds = crate::point_cloud::read_ply_points(&out.join(SEED_POINTS_FILE)).expect("ply");
        assert_eq!(seeds[0].color, [9, 8, 7]);
        // Instant-NGP keys kept; the splits alone for tools that train on every frame.
        assert_eq!(t.scale, Some(0.5));
        assert_eq!(t.aabb_scale, Some(4));
        let train_only = read_split(&out, "transforms_train.json").expect("train json");
        assert_eq!(train_only.frames.len(), 3);
        assert!(!train_only.has_split_lists());
        let test_only = read_split(&out, "transforms_test.json").expect("test json");
        assert_eq!(test_only.frames[1].file_path, "images/eval_00001.png");
        assert_eq!(test_only.frames[1], t.frames[4]);
    }
}
