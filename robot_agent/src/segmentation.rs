//! Object masks without the robot's help: a capture is segmented against an image of the empty
//! cell (the background) taken once at the same pose ([`calibrate_background`]).
//!
//! Steps and thresholds ([`SegmentationConfig`]):
//! 1. Gain: per colour channel, the median ratio capture / background over the pixels (the
//!    object covers a minority of the image, so the median is the background's), clamped to
//!    [0.25, 4]; the capture is divided by it. This removes exposure and white-balance changes.
//! 2. Distance: a pixel's Euclidean RGB distance (0–441) to the nearest background colour
//!    within `shift_radius` pixels, so a background taken a few pixels off (the arm's
//!    repeatability) does not light up its edges.
//! 3. Threshold: `max(min_threshold, noise_factor × noise floor)`; the noise floor is the
//!    typical distance of two background frames at the same pose, `√(Σ_c 2 σ_c²)`, with each
//!    channel's σ_c the robust (MAD) spread of the two frames' difference, measured at
//!    calibration.
//! 4. Clean-up: opening with a `(2 open_radius + 1)²` square (speckle), closing with a
//!    `(2 close_radius + 1)²` square (gaps), then the largest 8-connected component and those
//!    at least `keep_fraction` of it; holes that do not reach the border are filled.
//!
//! File layout of a calibration folder (written by [`calibrate_background`], read by
//! [`Backgrounds::load`]):
//! - `backgrounds.json`: `{"version": 1, "views": [{"file": "view_000.png", "world_from_camera":
//!   {"translation": [x, y, z], "rotation": [qx, qy, qz, qw]}, "width": W, "height": H,
//!   "noise_sigma": [σ_r, σ_g, σ_b]}, ..]}`, poses in the world frame (m), as measured when
//!   the image was taken;
//! - `view_NNN.png`: the empty-cell RGB image of view NNN (8-bit RGB PNG).

use std::path::Path;

use nalgebra::Isometry3;
use protocol::messages::WirePose;
use protocol::{Camera, Mask, RgbImage};
use serde::{Deserialize, Serialize};

use crate::cell::Cell;
use crate::collision::{CollisionChecker, Environment};
use crate::motion::{MotionConfig, MotionPlanner};
use crate::robot::{Capture, Robot, StopSignal};

/// Thresholds of the background segmentation (see the module documentation).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegmentationConfig {
    /// Threshold as a multiple of the background's noise floor.
    pub noise_factor: f64,
    /// Smallest threshold (RGB distance, 0–441).
    pub min_threshold: f64,
    /// Misregistration tolerated between capture and background (pixels).
    pub shift_radius: u32,
    /// Opening radius (pixels).
    pub open_radius: u32,
    /// Closing radius (pixels).
    pub close_radius: u32,
    /// Components kept besides the largest: at least this fraction of its area.
    pub keep_fraction: f64,
    /// Largest distance of a capture's camera from a background's (m) for the background to be
    /// used.
    pub max_pose_offset: f64,
    /// Largest rotation between them (rad).
    pub max_pose_angle: f64,
}

impl Default for SegmentationConfig {
    fn default() -> Self {
        Self {
            noise_factor: 5.0,
            min_threshold: 18.0,
            shift_radius: 3,
            open_radius: 1,
            close_radius: 2,
            keep_fraction: 0.25,
            max_pose_offset: 0.01,
            max_pose_angle: 0.02,
        }
    }
}

impl SegmentationConfig {
    /// Checks the thresholds: the factors, threshold and tolerances finite and not negative,
    /// the pose tolerances above 0 (else no background ever matches), `keep_fraction` in
    /// [0, 1].
    pub fn check(&self) -> Result<(), String> {
        for (name, v) in [
            ("noise_factor", self.noise_factor),
            ("min_threshold", self.min_threshold),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} = {v} must be ≥ 0"));
            }
        }
        for (name, v) in [
            ("max_pose_offset", self.max_pose_offset),
            ("max_pose_angle", self.max_pose_angle),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} = {v} must be > 0"));
            }
        }
        if !(0.0..=1.0).contains(&self.keep_fraction) {
            return Err(format!(
                "keep_fraction = {} must be in [0, 1]",
                self.keep_fraction
            ));
        }
        Ok(())
    }
}

/// Why segmentation or calibration failed.
#[derive(Debug, thiserror::Error)]
pub enum SegmentationError {
    /// Capture and background differ in size or are malformed.
    #[error("the capture ({0}) and the background ({1}) differ in size or are malformed")]
    Size(String, String),
    /// Reading or writing the calibration folder failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The calibration index is malformed.
    #[error("{path}: {reason}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// The arm could not take a background image.
    #[error("calibration: {0}")]
    Robot(String),
    /// No calibration pose could be reached.
    #[error("calibration: none of the {0} poses is reachable (nothing written)")]
    NothingReachable(usize),
    /// The calibration was stopped before its end.
    #[error("calibration stopped after {0} of {1} poses (nothing written)")]
    Stopped(usize, usize),
}

/// One background view of a calibration folder.
#[derive(Clone, Debug)]
pub struct BackgroundView {
    /// Where the camera was.
    pub world_from_camera: Isometry3<f64>,
    /// The empty-cell image.
    pub image: RgbImage,
    /// Per-channel noise σ measured at calibration.
    pub noise_sigma: [f64; 3],
}

/// The empty-cell images of a calibration folder.
#[derive(Clone, Debug, Default)]
pub struct Backgrounds {
    /// The views.
    pub views: Vec<BackgroundView>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct IndexEntry {
    file: String,
    world_from_camera: WirePose,
    width: u32,
    height: u32,
    noise_sigma: [f64; 3],
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Index {
    version: u32,
    views: Vec<IndexEntry>,
}

/// The calibration folder's index file.
pub const INDEX: &str = "backgrounds.json";

impl Backgrounds {
    /// Reads a calibration folder (layout in the module documentation).
    pub fn load(dir: &Path) -> Result<Self, SegmentationError> {
        let path = dir.join(INDEX);
        let shown = path.display().to_string();
        let bytes = std::fs::read(&path).map_err(|source| SegmentationError::Io {
            path: shown.clone(),
            source,
        })?;
        let format = |reason: String| SegmentationError::Format {
            path: shown.clone(),
            reason,
        };
        let index: Index = serde_json::from_slice(&bytes).map_err(|e| format(e.to_string()))?;
        if index.version != 1 {
            return Err(format(format!("version {} (expected 1)", index.version)));
        }
        let mut views = Vec::new();
        for entry in index.views {
            if entry.file.contains('/') || entry.file.contains('\\') || entry.file.starts_with('.')
            {
                return Err(format(format!(
                    "file name {:?} leaves the folder",
                    entry.file
                )));
            }
            let world_from_camera = entry
                .world_from_camera
                .isometry()
                .ok_or_else(|| format(format!("{}: bad pose", entry.file)))?;
            let file = dir.join(&entry.file);
            let png = std::fs::read(&file).map_err(|source| SegmentationError::Io {
                path: file.display().to_string(),
                source,
            })?;
            let decoded = image::load_from_memory(&png)
                .map_err(|e| format(format!("{}: {e}", entry.file)))?
                .to_rgb8();
            if decoded.width() != entry.width || decoded.height() != entry.height {
                return Err(format(format!(
                    "{}: {}×{} but the index says {}×{}",
                    entry.file,
                    decoded.width(),
                    decoded.height(),
                    entry.width,
                    entry.height
                )));
            }
            if entry
                .noise_sigma
                .iter()
                .any(|s| !(s.is_finite() && *s >= 0.0))
            {
                return Err(format(format!("{}: bad noise_sigma", entry.file)));
            }
            views.push(BackgroundView {
                world_from_camera,
                image: RgbImage {
                    width: decoded.width(),
                    height: decoded.height(),
                    data: decoded.into_raw(),
                },
                noise_sigma: entry.noise_sigma,
            });
        }
        Ok(Self { views })
    }

    /// Writes the folder (created if missing).
    pub fn save(&self, dir: &Path) -> Result<(), SegmentationError> {
        let io = |path: &Path| {
            let path = path.display().to_string();
            move |source| SegmentationError::Io { path, source }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let mut entries = Vec::new();
        for (k, view) in self.views.iter().enumerate() {
            let file = format!("view_{k:03}.png");
            let path = dir.join(&file);
            let png = protocol::dataset::encode_png(&view.image).map_err(|e| {
                SegmentationError::Format {
                    path: path.display().to_string(),
                    reason: e.to_string(),
                }
            })?;
            std::fs::write(&path, png).map_err(io(&path))?;
            entries.push(IndexEntry {
                file,
                world_from_camera: WirePose::from(&view.world_from_camera),
                width: view.image.width,
                height: view.image.height,
                noise_sigma: view.noise_sigma,
            });
        }
        let index = Index {
            version: 1,
            views: entries,
        };
        let path = dir.join(INDEX);
        let json = serde_json::to_vec_pretty(&index).map_err(|e| SegmentationError::Format {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        std::fs::write(&path, json).map_err(io(&path))?;
        // Views of an earlier, larger calibration are no longer in the index: removed after it
        // is written, so a reader never meets an index naming a missing file.
        let listing = std::fs::read_dir(dir).map_err(io(dir))?;
        for entry in listing.flatten() {
            let name = entry.file_name();
            let Some(name) = name.to_str() else { continue };
            let numbered = name
                .strip_prefix("view_")
                .and_then(|n| n.strip_suffix(".png"))
                .and_then(|n| n.parse::<usize>().ok());
            if numbered.is_some_and(|n| n >= self.views.len()) {
                std::fs::remove_file(entry.path()).map_err(io(&entry.path()))?;
            }
        }
        Ok(())
    }

    /// The background taken nearest `camera`'s pose, if within the configured offsets and of
    /// the same size.
    pub fn nearest(&self, camera: &Camera, config: &SegmentationConfig) -> Option<&BackgroundView> {
        self.views
            .iter()
            .filter(|v| {
                v.image.width == camera.intrinsics.width
                    && v.image.height == camera.intrinsics.height
            })
            .map(|v| {
                let d = v.world_from_camera.inverse() * camera.world_from_camera;
                (v, d.translation.vector.norm(), d.rotation.angle())
            })
            .filter(|(_, t, a)| *t <= config.max_pose_offset && *a <= config.max_pose_angle)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(v, _, _)| v)
    }

    /// The capture's mask: its own when the robot gave one, else segmented against the nearest
    /// background; `None` when neither exists.
    pub fn mask_for(
        &self,
        capture: &Capture,
        config: &SegmentationConfig,
    ) -> Option<Result<Mask, SegmentationError>> {
        if let Some(mask) = &capture.mask {
            return Some(Ok(mask.clone()));
        }
        let view = self.nearest(&capture.camera, config)?;
        Some(segment(
            &capture.image,
            &view.image,
            view.noise_sigma,
            config,
        ))
    }
}

/// Per-channel gain of `image` against `reference`: the median ratio over the pixels that are
/// neither dark in the reference nor saturated in the image, clamped to [0.25, 4].
fn channel_gains(image: &RgbImage, reference: &RgbImage) -> [f64; 3] {
    let mut gain = [1.0; 3];
    for (c, g) in gain.iter_mut().enumerate() {
        let ratios: Vec<f64> = image
            .data
            .chunks_exact(3)
            .zip(reference.data.chunks_exact(3))
            .filter(|(x, y)| y[c] >= 16 && x[c] < 250)
            .map(|(x, y)| f64::from(x[c]) / f64::from(y[c]))
            .collect();
        let m = protocol::numeric::median(&ratios);
        if m.is_finite() {
            *g = m.clamp(0.25, 4.0);
        }
    }
    gain
}

/// Per-channel noise σ of two frames of the same scene: the robust spread (1.4826 × MAD) of
/// their difference after matching the second's gain to the first's (an exposure change is not
/// noise), divided by √2 (each frame carries half the difference's variance).
pub fn noise_sigma(a: &RgbImage, b: &RgbImage) -> Result<[f64; 3], SegmentationError> {
    check_sizes(a, b)?;
    let gain = channel_gains(a, b);
    let mut out = [0.0; 3];
    for (c, sigma) in out.iter_mut().enumerate() {
        let mut d: Vec<f64> = a
            .data
            .chunks_exact(3)
            .zip(b.data.chunks_exact(3))
            .map(|(x, y)| f64::from(x[c]) - gain[c] * f64::from(y[c]))
            .collect();
        let med = protocol::numeric::median(&d);
        for v in &mut d {
            *v = (*v - med).abs();
        }
        let mad = protocol::numeric::median(&d);
        *sigma = if mad.is_finite() {
            1.4826 * mad / std::f64::consts::SQRT_2
        } else {
            0.0
        };
    }
    Ok(out)
}

fn check_sizes(image: &RgbImage, background: &RgbImage) -> Result<(), SegmentationError> {
    let describe = |i: &RgbImage| format!("{}×{}, {} bytes", i.width, i.height, i.data.len());
    if image.width != background.width
        || image.height != background.height
        || !image.is_consistent()
        || !background.is_consistent()
    {
        return Err(SegmentationError::Size(
            describe(image),
            describe(background),
        ));
    }
    Ok(())
}

/// The object mask of `image` against the empty-cell `background` at the same pose (steps and
/// thresholds in the module documentation); `noise_sigma` is the background's per-channel noise.
pub fn segment(
    image: &RgbImage,
    background: &RgbImage,
    noise_sigma: [f64; 3],
    config: &SegmentationConfig,
) -> Result<Mask, SegmentationError> {
    check_sizes(image, background)?;
    let (w, h) = (image.width as usize, image.height as usize);
    // 1. Per-channel gain.
    let gain = channel_gains(image, background);
    // 2.–3. Distance to the nearest background colour within the shift radius, thresholded.
    let floor = noise_sigma.iter().map(|s| 2.0 * s * s).sum::<f64>().sqrt();
    let threshold = config.min_threshold.max(config.noise_factor * floor);
    let t2 = threshold * threshold;
    let r = config.shift_radius as i64;
    let mut raw = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = 3 * (y * w + x);
            let p = [0, 1, 2].map(|c| f64::from(image.data[i + c]) / gain[c]);
            let mut best = f64::INFINITY;
            'window: for dy in -r..=r {
                let yy = y as i64 + dy;
                if yy < 0 || yy >= h as i64 {
                    continue;
                }
                for dx in -r..=r {
                    let xx = x as i64 + dx;
                    if xx < 0 || xx >= w as i64 {
                        continue;
                    }
                    let j = 3 * (yy as usize * w + xx as usize);
                    let d: f64 = (0..3)
                        .map(|c| (p[c] - f64::from(background.data[j + c])).powi(2))
                        .sum();
                    best = best.min(d);
                    if best <= t2 {
                        break 'window;
                    }
                }
            }
            raw[y * w + x] = best > t2;
        }
    }
    // 4. Clean-up.
    let opened = dilate(
        &erode(&raw, w, h, config.open_radius),
        w,
        h,
        config.open_radius,
    );
    let closed = erode(
        &dilate(&opened, w, h, config.close_radius),
        w,
        h,
        config.close_radius,
    );
    let kept = largest_components(&closed, w, h, config.keep_fraction);
    let filled = fill_holes(&kept, w, h);
    Ok(Mask {
        width: image.width,
        height: image.height,
        data: filled.iter().map(|&b| if b { 255 } else { 0 }).collect(),
    })
}

/// Square-window minimum (`erode`) or maximum (dilate) of a binary image, separably.
fn morph(src: &[bool], w: usize, h: usize, r: u32, grow: bool) -> Vec<bool> {
    if r == 0 {
        return src.to_vec();
    }
    let r = r as usize;
    let pass = |src: &[bool], horizontal: bool| -> Vec<bool> {
        let mut out = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                let (lo, hi) = if horizontal {
                    (x.saturating_sub(r), (x + r).min(w - 1))
                } else {
                    (y.saturating_sub(r), (y + r).min(h - 1))
                };
                let mut v = !grow;
                for k in lo..=hi {
                    let idx = if horizontal { y * w + k } else { k * w + x };
                    if grow {
                        v |= src[idx];
                    } else {
                        v &= src[idx];
                    }
                }
                out[y * w + x] = v;
            }
        }
        out
    };
    let tmp = pass(src, true);
    pass(&tmp, false)
}

fn erode(src: &[bool], w: usize, h: usize, r: u32) -> Vec<bool> {
    morph(src, w, h, r, false)
}

fn dilate(src: &[bool], w: usize, h: usize, r: u32) -> Vec<bool> {
    morph(src, w, h, r, true)
}

/// Component labels of the `value` pixels (8-connected when `eight`), with their sizes.
fn components(
    src: &[bool],
    w: usize,
    h: usize,
    value: bool,
    eight: bool,
) -> (Vec<usize>, Vec<usize>) {
    let mut label = vec![usize::MAX; w * h];
    let mut sizes = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if src[start] != value || label[start] != usize::MAX {
            continue;
        }
        let id = sizes.len();
        let mut size = 0;
        label[start] = id;
        stack.push(start);
        while let Some(i) = stack.pop() {
            size += 1;
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    if (dx == 0 && dy == 0) || (!eight && dx != 0 && dy != 0) {
                        continue;
                    }
                    let (xx, yy) = (x + dx, y + dy);
                    if xx < 0 || yy < 0 || xx >= w as i64 || yy >= h as i64 {
                        continue;
                    }
                    let j = yy as usize * w + xx as usize;
                    if src[j] == value && label[j] == usize::MAX {
                        label[j] = id;
                        stack.push(j);
                    }
                }
            }
        }
        sizes.push(size);
    }
    (label, sizes)
}

fn largest_components(src: &[bool], w: usize, h: usize, keep_fraction: f64) -> Vec<bool> {
    let (label, sizes) = components(src, w, h, true, true);
    let largest = sizes.iter().copied().max().unwrap_or(0);
    let keep: Vec<bool> = sizes
        .iter()
        .map(|&s| s == largest || s as f64 >= keep_fraction * largest as f64)
        .collect();
    label.iter().map(|&l| l != usize::MAX && keep[l]).collect()
}

fn fill_holes(src: &[bool], w: usize, h: usize) -> Vec<bool> {
    let (label, sizes) = components(src, w, h, false, false);
    let mut touches = vec![false; sizes.len()];
    for y in 0..h {
        for x in 0..w {
            if (x == 0 || y == 0 || x + 1 == w || y + 1 == h) && label[y * w + x] != usize::MAX {
                touches[label[y * w + x]] = true;
            }
        }
    }
    src.iter()
        .zip(&label)
        .map(|(&v, &l)| v || (l != usize::MAX && !touches[l]))
        .collect()
}

/// What happened at one pose of a calibration ([`calibrate_background_with`]).
#[derive(Debug)]
pub enum CalibrationStep<'a> {
    /// The background of pose `index` was taken.
    Taken {
        /// Index into the poses.
        index: usize,
        /// What was taken.
        view: &'a BackgroundView,
    },
    /// Pose `index` was skipped: no collision-free motion reaches it.
    Skipped {
        /// Index into the poses.
        index: usize,
        /// The motion planner's reason.
        reason: &'a str,
    },
}

/// What a calibration wrote.
#[derive(Clone, Debug)]
pub struct Calibration {
    /// The folder's views, in file order (`view_000.png`, ...).
    pub backgrounds: Backgrounds,
    /// For each view, the index of its pose in the poses asked for.
    pub taken: Vec<usize>,
    /// The poses skipped (index, reason): no collision-free motion reaches them.
    pub skipped: Vec<(usize, String)>,
}

/// Takes the empty-cell images: moves the camera to each of `poses` (the carving and reference
/// poses; the object must not be in the cell) with collision-free motions in `cell`, captures
/// two frames (their difference gives the noise floor), and writes the calibration folder `dir`
/// (layout in the module documentation). A pose no motion reaches is skipped (logged); none
/// reached is an error. Returns what it wrote.
pub fn calibrate_background(
    robot: &mut dyn Robot,
    cell: &Cell,
    motion: &MotionConfig,
    poses: &[Isometry3<f64>],
    dir: &Path,
) -> Result<Backgrounds, SegmentationError> {
    let calibration = calibrate_background_with(
        robot,
        cell,
        motion,
        poses,
        dir,
        &StopSignal::default(),
        &mut |_| {},
    )?;
    Ok(calibration.backgrounds)
}

/// [`calibrate_background`] with a stop signal (checked before each pose; a stop writes
/// nothing) and a report of each pose as it is done.
pub fn calibrate_background_with(
    robot: &mut dyn Robot,
    cell: &Cell,
    motion: &MotionConfig,
    poses: &[Isometry3<f64>],
    dir: &Path,
    stop: &StopSignal,
    on_step: &mut dyn FnMut(CalibrationStep<'_>),
) -> Result<Calibration, SegmentationError> {
    let err = |e: String| SegmentationError::Robot(e);
    // The object is out of the cell: only the table and the fixtures are obstacles.
    let checker = CollisionChecker::new(
        robot.arm().clone(),
        &Environment {
            table: Some(cell.table),
            object: None,
            fixtures: cell.fixtures.clone(),
        },
    )
    .map_err(|e| err(e.to_string()))?;
    let planner = MotionPlanner::new(&checker, motion.clone(), None);
    let mut views = Vec::new();
    let mut taken = Vec::new();
    let mut skipped = Vec::new();
    for (k, pose) in poses.iter().enumerate() {
        if stop.stop_requested() {
            return Err(SegmentationError::Stopped(k, poses.len()));
        }
        let current = robot.joints().map_err(|e| err(e.to_string()))?;
        let m = match planner.plan_to_camera_pose(&current, pose) {
            Ok((_, m)) => m,
            Err(e) => {
                let reason = e.to_string();
                tracing::warn!("calibration pose {k} skipped: {reason}");
                on_step(CalibrationStep::Skipped {
                    index: k,
                    reason: &reason,
                });
                skipped.push((k, reason));
                continue;
            }
        };
        // A driver's refusal or fault is not an unreachable pose: the arm may not be where
        // the next motion would start, so the calibration ends.
        robot
            .execute(&m.trajectory)
            .map_err(|e| err(format!("pose {k}: {e}")))?;
        let first = robot.capture().map_err(|e| err(e.to_string()))?;
        let second = robot.capture().map_err(|e| err(e.to_string()))?;
        let noise = noise_sigma(&first.image, &second.image)?;
        views.push(BackgroundView {
            world_from_camera: first.camera.world_from_camera,
            image: first.image,
            noise_sigma: noise,
        });
        taken.push(k);
        if let Some(view) = views.last() {
            on_step(CalibrationStep::Taken { index: k, view });
        }
    }
    if views.is_empty() {
        return Err(SegmentationError::NothingReachable(poses.len()));
    }
    let backgrounds = Backgrounds { views };
    backgrounds.save(dir)?;
    Ok(Calibration {
        backgrounds,
        taken,
        skipped,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene(w: u32, h: u32, with_object: bool, gain: f64, offset: i64) -> RgbImage {
        let mut img = RgbImage::new(w, h);
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                // A textured background: stripes (shifted by `offset`) and a gradient.
                let xs = x + offset;
                let mut c = if (xs / 7) % 2 == 0 {
                    [90.0, 100.0, 120.0]
                } else {
                    [60.0, 70.0, 80.0]
                };
                if with_object && (x - 30).pow(2) + (y - 20).pow(2) < 100 {
                    c = [200.0, 60.0, 40.0];
                }
                let i = 3 * (y as usize * w as usize + x as usize);
                for (k, v) in c.iter().enumerate() {
                    img.data[i + k] = (v * gain).round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        img
    }

    #[test]
    fn finds_the_object_despite_gain_and_shift() {
        let bg = scene(64, 48, false, 1.0, 0);
        let img = scene(64, 48, true, 1.15, 1);
        let config = SegmentationConfig::default();
        let mask = segment(&img, &bg, [1.0; 3], &config).expect("same size");
        let truth = |x: i64, y: i64| (x - 30).pow(2) + (y - 20).pow(2) < 100;
        let mut wrong = 0;
        for y in 0..48 {
            for x in 0..64 {
                if mask.is_set(x as u32, y as u32) != truth(x, y) {
                    wrong += 1;
                }
            }
        }
        assert!(wrong < 12, "{wrong} pixels wrong");
        // Without shift tolerance and clean-up the shifted stripes' edges light up.
        let strict = SegmentationConfig {
            shift_radius: 0,
            open_radius: 0,
            close_radius: 0,
            keep_fraction: 0.0,
            ..config.clone()
        };
        let m = segment(&img, &bg, [1.0; 3], &strict).expect("same size");
        let set = m.data.iter().filter(|&&v| v != 0).count();
        assert!(set > 400, "{set}");
        assert!(segment(&img, &RgbImage::new(3, 3), [1.0; 3], &config).is_err());
    }

    #[test]
    fn noise_floor_and_folder_round_trip() {
        let a = scene(32, 24, false, 1.0, 0);
        let mut b = a.clone();
        for (i, v) in b.data.iter_mut().enumerate() {
            *v = v.saturating_add(if i % 2 == 0 { 2 } else { 0 });
        }
        let s = noise_sigma(&a, &b).expect("same size");
        assert!(s.iter().all(|v| v.is_finite() && *v >= 0.0));
        let dir = tempfile::tempdir().expect("tempdir");
        let bgs = Backgrounds {
            views: vec![BackgroundView {
                world_from_camera: Isometry3::translation(0.1, 0.2, 0.3),
                image: a.clone(),
                noise_sigma: s,
            }],
        };
        bgs.save(dir.path()).expect("writes");
        let back = Backgrounds::load(dir.path()).expect("reads");
        assert_eq!(back.views[0].image, a);
        assert!(
            (back.views[0].world_from_camera.translation.vector
                - bgs.views[0].world_from_camera.translation.vector)
                .norm()
                < 1e-12
        );
        std::fs::write(dir.path().join(INDEX), b"{\"version\": 2, \"views\": []}").expect("write");
        assert!(Backgrounds::load(dir.path()).is_err());
    }
}
