//! Pinhole cameras in OpenCV axes.

use nalgebra::{Isometry3, Point2, Point3};
use serde::{Deserialize, Serialize};

/// OpenCV lens distortion (Brown–Conrady) of normalised image coordinates: radial `k1`, `k2`,
/// `k3` and tangential `p1`, `p2`, dimensionless, in OpenCV's `(k1, k2, p1, p2, k3)` order. All
/// zero is an ideal pinhole. osvp projects without it (views are planned on the pinhole model);
/// it travels with the captures so that datasets tell NeRF tools how to undistort.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Distortion {
    /// Radial, r².
    pub k1: f64,
    /// Radial, r⁴.
    pub k2: f64,
    /// Tangential.
    pub p1: f64,
    /// Tangential.
    pub p2: f64,
    /// Radial, r⁶.
    pub k3: f64,
}

impl Distortion {
    /// Whether every coefficient is zero (a pinhole).
    pub fn is_zero(&self) -> bool {
        self.coefficients().iter().all(|&c| c == 0.0)
    }

    /// `[k1, k2, p1, p2, k3]`, OpenCV's order (and `sensor_msgs/CameraInfo`'s `plumb_bob` `d`).
    pub fn coefficients(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }

    /// From OpenCV's order `[k1, k2, p1, p2, k3]`; missing trailing values are zero.
    pub fn from_coefficients(d: &[f64]) -> Self {
        let at = |i: usize| d.get(i).copied().unwrap_or(0.0);
        Self {
            k1: at(0),
            k2: at(1),
            p1: at(2),
            p2: at(3),
            k3: at(4),
        }
    }
}

/// Pinhole intrinsics in pixels. Pixel `(u, v)` has its centre at `(u + 0.5, v + 0.5)` in
/// continuous image coordinates; a point is inside the image when `0 ≤ u < width`, `0 ≤ v < height`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Lens distortion (zero: none; absent in a file = zero).
    #[serde(default)]
    pub distortion: Distortion,
}

impl Default for Intrinsics {
    /// The paper's simulated camera: 640×480, 55.3° × 43.0° field of view.
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            fx: 610.404,
            fy: 608.884,
            cx: 324.764,
            cy: 248.344,
            distortion: Distortion::default(),
        }
    }
}

impl Intrinsics {
    /// The default camera rescaled to another resolution (e.g. 256×256 reference images), keeping
    /// the horizontal field of view and square pixels.
    pub fn scaled_to(&self, width: u32, height: u32) -> Self {
        let sx = f64::from(width) / f64::from(self.width);
        let sy = f64::from(height) / f64::from(self.height);
        Self {
            width,
            height,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: self.cx * sx,
            cy: self.cy * sy,
            // Coefficients of normalised coordinates do not change with the resolution.
            distortion: self.distortion,
        }
    }

    /// Square-pixel intrinsics with the given horizontal field of view, principal point centred.
    pub fn from_fov(width: u32, height: u32, horizontal_fov: f64) -> Self {
        let f = 0.5 * f64::from(width) / (0.5 * horizontal_fov).tan();
        Self {
            width,
            height,
            fx: f,
            fy: f,
            cx: 0.5 * f64::from(width),
            cy: 0.5 * f64::from(height),
            distortion: Distortion::default(),
        }
    }

    /// Checks the numbers: positive size and focal lengths, finite principal point.
    pub fn validate(&self) -> Result<(), String> {
        if self.width == 0 || self.height == 0 {
            return Err(format!(
                "image size {}x{} is empty",
                self.width, self.height
            ));
        }
        if !(self.fx > 0.0 && self.fy > 0.0 && self.fx.is_finite() && self.fy.is_finite()) {
            return Err(format!(
                "focal lengths must be positive, got fx={} fy={}",
                self.fx, self.fy
            ));
        }
        if !(self.cx.is_finite() && self.cy.is_finite()) {
            return Err("principal point is not finite".into());
        }
        if !self.distortion.coefficients().iter().all(|c| c.is_finite()) {
            return Err("distortion coefficients must be finite".into());
        }
        Ok(())
    }

    /// Projects a point given in camera (OpenCV) coordinates to continuous pixel coordinates;
    /// `None` behind or on the camera plane.
    pub fn project(&self, p_camera: &Point3<f64>) -> Option<Point2<f64>> {
        if p_camera.z <= 1e-12 {
            return None;
        }
        Some(Point2::new(
            self.fx * p_camera.x / p_camera.z + self.cx,
            self.fy * p_camera.y / p_camera.z + self.cy,
        ))
    }

    /// Whether continuous pixel coordinates fall inside the image.
    pub fn contains(&self, pixel: &Point2<f64>) -> bool {
        pixel.x >= 0.0
            && pixel.y >= 0.0
            && pixel.x < f64::from(self.width)
            && pixel.y < f64::from(self.height)
    }

    /// Horizontal and vertical field of view in radians.
    pub fn fov(&self) -> (f64, f64) {
        (
            2.0 * (0.5 * f64::from(self.width) / self.fx).atan(),
            2.0 * (0.5 * f64::from(self.height) / self.fy).atan(),
        )
    }
}

/// A posed camera: intrinsics plus `world_from_camera` in OpenCV axes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Pinhole intrinsics.
    pub intrinsics: Intrinsics,
    /// Pose of the camera frame (OpenCV axes) in the world.
    pub world_from_camera: Isometry3<f64>,
}

impl Camera {
    /// Projects a world point to continuous pixel coordinates if it lies in front of the camera and
    /// inside the image.
    pub fn project_world(&self, p_world: &Point3<f64>) -> Option<Point2<f64>> {
        let p_camera = self.world_from_camera.inverse_transform_point(p_world);
        self.intrinsics
            .project(&p_camera)
            .filter(|px| self.intrinsics.contains(px))
    }

    /// Camera centre in the world.
    pub fn position(&self) -> Point3<f64> {
        Point3::from(self.world_from_camera.translation.vector)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::look_at;

    #[test]
    fn default_fov_matches_the_paper() {
        let (h, v) = Intrinsics::default().fov();
        assert!((h.to_degrees() - 55.3).abs() < 0.1, "{}", h.to_degrees());
        assert!((v.to_degrees() - 43.0).abs() < 0.1, "{}", v.to_degrees());
    }

    #[test]
    fn the_target_projects_to_the_principal_point() {
        let camera = Camera {
            intrinsics: Intrinsics::default(),
            world_from_camera: look_at(&Point3::new(0.0, -3.0, 1.0), &Point3::origin(), None),
        };
        let px = camera.project_world(&Point3::origin()).expect("in view");
        assert!((px.x - 324.764).abs() < 1e-9 && (px.y - 248.344).abs() < 1e-9);
        // A point above the target appears higher in the image (smaller v).
        let up = camera
            .project_world(&Point3::new(0.0, 0.0, 0.3))
            .expect("in view");
        assert!(up.y < px.y);
        assert!(camera.project_world(&Point3::new(0.0, -6.0, 2.0)).is_none());
    }
}
