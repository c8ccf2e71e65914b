//! Poses and frame conventions.
//!
//! Transforms are named `a_from_b`: a point expressed in frame `b` maps to frame `a` by
//! `p_a = a_from_b * p_b`. Units are metres and radians. The world frame has z up.
//! Cameras inside the system use the OpenCV axes (x right, y down, z forward).

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
};

/// A 4×4 homogeneous matrix written row by row, as it appears in JSON files.
pub type Matrix4RowMajor = [[f64; 4]; 4];

/// Camera orientation looking from `eye` at `target` in OpenCV axes, as `world_from_camera`.
///
/// The image is upright: world +z points up in the image (camera −y) whenever the viewing direction
/// is not (anti)parallel to z. At the poles (viewing direction within `1e-6` of ±z) the fixed
/// reference is used instead: world +y points up in the image.
/// `up_hint` overrides the upright reference (it must not be parallel to the viewing direction; if
/// it is, the pole rule applies).
pub fn look_at(
    eye: &Point3<f64>,
    target: &Point3<f64>,
    up_hint: Option<Vector3<f64>>,
) -> Isometry3<f64> {
    let z_cam = (target - eye).normalize();
    let mut up = up_hint.unwrap_or_else(Vector3::z);
    if up.cross(&z_cam).norm() < 1e-6 {
        up = Vector3::y();
        if up.cross(&z_cam).norm() < 1e-6 {
            up = Vector3::x();
        }
    }
    // Image "down" (camera +y) is the component of −up orthogonal to the viewing direction.
    let y_cam = (-(up - z_cam * up.dot(&z_cam))).normalize();
    let x_cam = y_cam.cross(&z_cam);
    let rotation = Matrix3::from_columns(&[x_cam, y_cam, z_cam]);
    let rotation =
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rotation));
    Isometry3::from_parts(Translation3::from(eye.coords), rotation)
}

/// Rotation that turns OpenCV camera axes into OpenGL camera axes (flip y and z).
pub fn opengl_from_opencv() -> Matrix4<f64> {
    Matrix4::from_diagonal(&nalgebra::Vector4::new(1.0, -1.0, -1.0, 1.0))
}

/// `world_from_camera` (OpenCV axes) converted to the OpenGL camera-to-world matrix that
/// nerfstudio / Instant-NGP `transforms.json` files expect (camera +y up, looking down −z).
pub fn opengl_c2w(world_from_camera_cv: &Isometry3<f64>) -> Matrix4<f64> {
    // c2w_gl = world_from_cv * cv_from_gl, and cv_from_gl is the same axis flip.
    world_from_camera_cv.to_homogeneous() * opengl_from_opencv()
}

/// Writes a homogeneous matrix row by row.
pub fn to_row_major(m: &Matrix4<f64>) -> Matrix4RowMajor {
    let mut out = [[0.0; 4]; 4];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = m[(r, c)];
        }
    }
    out
}

/// Reads a row-major homogeneous matrix.
pub fn from_row_major(m: &Matrix4RowMajor) -> Matrix4<f64> {
    Matrix4::from_fn(|r, c| m[r][c])
}

/// Reads a rigid transform from a row-major matrix; `None` if the upper 3×3 block is not a rotation
/// (to within `1e-6`) or the last row is not `[0 0 0 1]`.
pub fn isometry_from_row_major(m: &Matrix4RowMajor) -> Option<Isometry3<f64>> {
    let h = from_row_major(m);
    if !h.iter().all(|v| v.is_finite()) {
        return None;
    }
    let r: Matrix3<f64> = h.fixed_view::<3, 3>(0, 0).into();
    let orthogonality = (r.transpose() * r - Matrix3::identity()).abs().max();
    let bottom_ok =
        (h[(3, 0)].abs() + h[(3, 1)].abs() + h[(3, 2)].abs() + (h[(3, 3)] - 1.0).abs()) < 1e-9;
    if orthogonality > 1e-6 || (r.determinant() - 1.0).abs() > 1e-6 || !bottom_ok {
        return None;
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Some(Isometry3::from_parts(
        Translation3::new(h[(0, 3)], h[(1, 3)], h[(2, 3)]),
        rotation,
    ))
}

/// Angle in radians between two non-zero vectors, robust near 0 and π.
pub fn angle_between(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_points_the_optical_axis_at_the_target_and_keeps_images_upright() {
        let eye = Point3::new(3.0, 0.0, 1.0);
        let pose = look_at(&eye, &Point3::origin(), None);
        let z = pose.rotation * Vector3::z();
        assert!((z - (Point3::origin() - eye).normalize()).norm() < 1e-12);
        // Camera −y (image up) has a positive world-z component.
        let image_up = pose.rotation * -Vector3::y();
        assert!(image_up.z > 0.0);
        // Camera x is horizontal.
        assert!((pose.rotation * Vector3::x()).z.abs() < 1e-12);
        // Right-handed.
        assert!((pose.rotation.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn look_at_uses_world_y_as_image_up_at_the_pole() {
        let pose = look_at(&Point3::new(0.0, 0.0, 3.0), &Point3::origin(), None);
        let image_up = pose.rotation * -Vector3::y();
        assert!((image_up - Vector3::y()).norm() < 1e-12);
    }

    #[test]
    fn opengl_conversion_flips_y_and_z() {
        let pose = look_at(&Point3::new(0.0, -3.0, 0.0), &Point3::origin(), None);
        let gl = opengl_c2w(&pose);
        // OpenGL cameras look down their −z axis: column 2 points away from the target.
        let back = Vector3::new(gl[(0, 2)], gl[(1, 2)], gl[(2, 2)]);
        assert!((back - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
        let up = Vector3::new(gl[(0, 1)], gl[(1, 1)], gl[(2, 1)]);
        assert!((up - Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn row_major_round_trip() {
        let pose = look_at(
            &Point3::new(1.0, 2.0, 3.0),
            &Point3::new(0.1, 0.0, 0.2),
            None,
        );
        let m = to_row_major(&pose.to_homogeneous());
        let back = isometry_from_row_major(&m).expect("a rotation");
        assert!((back.to_homogeneous() - pose.to_homogeneous()).abs().max() < 1e-12);
        let mut bad = m;
        bad[0][0] = 2.0;
        assert!(isometry_from_row_major(&bad).is_none());
    }
}
