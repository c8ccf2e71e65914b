//! Kinematic chains from URDF files: the revolute joints from a base link to a tip link, their
//! limits, and one collision capsule per moving link fitted to the link's collision geometry
//! (meshes, boxes, cylinders, spheres; the visual geometry where a link has no collision
//! element).
//!
//! Fixed joints are folded into the next revolute joint's origin (or into the flange after the
//! last one). `package://NAME/...` resolves to a folder `NAME` beside the URDF or in one of its
//! parent folders. Continuous joints get limits of ±2π.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::chain::{Chain, Joint, LinkCapsule};

/// Why a URDF could not be turned into a chain.
#[derive(Debug, thiserror::Error)]
pub enum UrdfError {
    /// The file could not be read.
    #[error("cannot read {path}: {reason}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        reason: std::io::Error,
    },
    /// The XML or its content is invalid.
    #[error("{path}: {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A geometry mesh could not be loaded.
    #[error("{path}: collision mesh: {reason}")]
    Mesh {
        /// The URDF.
        path: PathBuf,
        /// The mesh error.
        reason: protocol::mesh_io::MeshIoError,
    },
}

/// Options for reading a URDF chain.
#[derive(Clone, Debug)]
pub struct UrdfOptions {
    /// Base link (default: the root link).
    pub base_link: Option<String>,
    /// Tip link (default: follow the only child joint until a leaf).
    pub tip_link: Option<String>,
    /// Acceleration limit for every joint (URDF has none), rad/s².
    pub max_acceleration: f64,
    /// Capsule radius for links without geometry (m).
    pub default_radius: f64,
}

impl Default for UrdfOptions {
    fn default() -> Self {
        Self {
            base_link: None,
            tip_link: None,
            max_acceleration: 5.0,
            default_radius: 0.03,
        }
    }
}

struct UrdfJoint {
    name: String,
    kind: String,
    parent: String,
    child: String,
    origin: Isometry3<f64>,
    axis: Vector3<f64>,
    lower: f64,
    upper: f64,
    velocity: f64,
}

fn triple(s: Option<&str>, default: [f64; 3]) -> Option<[f64; 3]> {
    let Some(s) = s else {
        return Some(default);
    };
    let v: Vec<f64> = s
        .split_whitespace()
        .map(|t| t.parse::<f64>())
        .collect::<Result<_, _>>()
        .ok()?;
    (v.len() == 3 && v.iter().all(|x| x.is_finite())).then(|| [v[0], v[1], v[2]])
}

fn origin_of(node: roxmltree::Node<'_, '_>) -> Result<Isometry3<f64>, String> {
    let Some(o) = node.children().find(|n| n.has_tag_name("origin")) else {
        return Ok(Isometry3::identity());
    };
    let xyz = triple(o.attribute("xyz"), [0.0; 3]).ok_or("bad origin xyz")?;
    let rpy = triple(o.attribute("rpy"), [0.0; 3]).ok_or("bad origin rpy")?;
    Ok(Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    ))
}

fn resolve_package(urdf_dir: &Path, filename: &str) -> PathBuf {
    let Some(rest) = filename.strip_prefix("package://") else {
        return urdf_dir.join(filename);
    };
    let (package, inner) = rest.split_once('/').unwrap_or((rest, ""));
    let mut dir = Some(urdf_dir);
    while let Some(d) = dir {
        let candidate = d.join(package);
        if candidate.is_dir() {
            return candidate.join(inner);
        }
        dir = d.parent();
    }
    urdf_dir.join(package).join(inner)
}

/// Points of one geometry element in its link frame (mesh vertices, box corners, sampled
/// cylinder rims and sphere points).
fn geometry_points(
    urdf: &Path,
    element: roxmltree::Node<'_, '_>,
) -> Result<Vec<Point3<f64>>, UrdfError> {
    let invalid = |reason: String| UrdfError::Invalid {
        path: urdf.to_path_buf(),
        reason,
    };
    let link_from_geometry = origin_of(element).map_err(invalid)?;
    let Some(geometry) = element.children().find(|n| n.has_tag_name("geometry")) else {
        return Ok(Vec::new());
    };
    let mut local = Vec::new();
    for shape in geometry.children().filter(|n| n.is_element()) {
        match shape.tag_name().name() {
            "mesh" => {
                let file = shape
                    .attribute("filename")
                    .ok_or_else(|| invalid("mesh without filename".into()))?;
                let scale = triple(shape.attribute("scale"), [1.0; 3])
                    .ok_or_else(|| invalid("bad mesh scale".into()))?;
                let path = resolve_package(urdf.parent().unwrap_or(Path::new(".")), file);
                let mesh =
                    protocol::mesh_io::load_mesh(&path).map_err(|reason| UrdfError::Mesh {
                        path: urdf.to_path_buf(),
                        reason,
                    })?;
                local.extend(
                    mesh.positions
                        .iter()
                        .map(|p| Point3::new(p.x * scale[0], p.y * scale[1], p.z * scale[2])),
                );
            }
            "box" => {
                let s = triple(shape.attribute("size"), [0.0; 3])
                    .ok_or_else(|| invalid("bad box size".into()))?;
                for k in 0..8 {
                    let sign = |bit: usize| if k & bit == 0 { -0.5 } else { 0.5 };
                    local.push(Point3::new(s[0] * sign(1), s[1] * sign(2), s[2] * sign(4)));
                }
            }
            "cylinder" | "sphere" => {
                let num = |name: &str| {
                    shape
                        .attribute(name)
                        .and_then(|v| v.parse::<f64>().ok())
                        .filter(|v| v.is_finite() && *v >= 0.0)
                        .ok_or_else(|| invalid(format!("bad {} {name}", shape.tag_name().name())))
                };
                let r = num("radius")?;
                let half = if shape.has_tag_name("cylinder") {
                    num("length")? * 0.5
                } else {
                    0.0
                };
                for k in 0..16 {
                    let phi = k as f64 * std::f64::consts::TAU / 16.0;
                    for z in [-half, half] {
                        local.push(Point3::new(r * phi.cos(), r * phi.sin(), z));
                    }
                }
                if shape.has_tag_name("sphere") {
                    local.push(Point3::new(0.0, 0.0, r));
                    local.push(Point3::new(0.0, 0.0, -r));
                }
            }
            other => return Err(invalid(format!("unsupported geometry <{other}>"))),
        }
    }
    Ok(local.into_iter().map(|p| link_from_geometry * p).collect())
}

/// The tightest capsule along the points' principal axis that contains all of them; `None` for
/// no points.
pub fn fit_capsule(points: &[Point3<f64>]) -> Option<(Point3<f64>, Point3<f64>, f64)> {
    if points.is_empty() {
        return None;
    }
    let n = points.len() as f64;
    let mean = points.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / n;
    let mut cov = nalgebra::Matrix3::zeros();
    for p in points {
        let d = p.coords - mean;
        cov += d * d.transpose();
    }
    let eig = cov.symmetric_eigen();
    let (imax, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .fold(
            (0, f64::MIN),
            |best, (i, &v)| if v > best.1 { (i, v) } else { best },
        );
    let axis = eig.eigenvectors.column(imax).into_owned();
    let axis = axis.try_normalize(1e-12).unwrap_or_else(Vector3::z);
    let along: Vec<(f64, f64)> = points
        .iter()
        .map(|p| {
            let d = p.coords - mean;
            let t = d.dot(&axis);
            (t, (d - axis * t).norm())
        })
        .collect();
    let radius = along.iter().map(|&(_, r)| r).fold(0.0, f64::max).max(1e-4);
    // A point at (t, r) lies inside when the segment reaches within √(R² − r²) of t.
    let mut s0 = f64::MAX;
    let mut s1 = f64::MIN;
    for &(t, r) in &along {
        let h = (radius * radius - r * r).max(0.0).sqrt();
        s0 = s0.min(t + h);
        s1 = s1.max(t - h);
    }
    if s0 > s1 {
        let mid = 0.5 * (s0 + s1);
        s0 = mid;
        s1 = mid;
    }
    Some((
        Point3::from(mean + axis * s0),
        Point3::from(mean + axis * s1),
        radius,
    ))
}

/// Reads a chain from a URDF file.
pub fn chain_from_urdf(path: &Path, options: &UrdfOptions) -> Result<Chain, UrdfError> {
    let invalid = |reason: String| UrdfError::Invalid {
        path: path.to_path_buf(),
        reason,
    };
    let text = std::fs::read_to_string(path).map_err(|reason| UrdfError::Io {
        path: path.to_path_buf(),
        reason,
    })?;
    let doc = roxmltree::Document::parse(&text).map_err(|e| invalid(e.to_string()))?;
    let robot = doc.root_element();
    if !robot.has_tag_name("robot") {
        return Err(invalid("the root element is not <robot>".into()));
    }
    let mut joints = Vec::new();
    for j in robot.children().filter(|n| n.has_tag_name("joint")) {
        let name = j.attribute("name").unwrap_or("").to_string();
        let kind = j.attribute("type").unwrap_or("").to_string();
        let link_of = |tag: &str| {
            j.children()
                .find(|n| n.has_tag_name(tag))
                .and_then(|n| n.attribute("link"))
                .map(str::to_string)
                .ok_or_else(|| invalid(format!("joint {name} has no {tag} link")))
        };
        let parent = link_of("parent")?;
        let child = link_of("child")?;
        let origin = origin_of(j).map_err(|e| invalid(format!("joint {name}: {e}")))?;
        let axis = triple(
            j.children()
                .find(|n| n.has_tag_name("axis"))
                .and_then(|n| n.attribute("xyz")),
            [1.0, 0.0, 0.0],
        )
        .ok_or_else(|| invalid(format!("joint {name}: bad axis")))?;
        let limit = j.children().find(|n| n.has_tag_name("limit"));
        let attr = |k: &str, default: f64| -> Result<f64, UrdfError> {
            match limit.and_then(|l| l.attribute(k)) {
                None => Ok(default),
                Some(v) => v
                    .parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| invalid(format!("joint {name}: bad limit {k}"))),
            }
        };
        let two_pi = std::f64::consts::TAU;
        let (lower, upper) = if kind == "continuous" {
            (-two_pi, two_pi)
        } else {
            (attr("lower", -two_pi)?, attr("upper", two_pi)?)
        };
        let velocity = attr("velocity", 3.0)?;
        joints.push(UrdfJoint {
            name,
            kind,
            parent,
            child,
            origin,
            axis: Vector3::from(axis),
            lower,
            upper,
            velocity,
        });
    }
    let links: Vec<roxmltree::Node<'_, '_>> = robot
        .children()
        .filter(|n| n.has_tag_name("link"))
        .collect();
    let link_node = |name: &str| links.iter().find(|l| l.attribute("name") == Some(name));
    let base = match &options.base_link {
        Some(b) => b.clone(),
        None => links
            .iter()
            .filter_map(|l| l.attribute("name"))
            .find(|name| !joints.iter().any(|j| j.child == *name))
            .ok_or_else(|| invalid("no root link".into()))?
            .to_string(),
    };
    if link_node(&base).is_none() {
        return Err(invalid(format!("no link named {base}")));
    }
    let tip = match &options.tip_link {
        Some(t) => t.clone(),
        None => {
            let mut at = base.clone();
            loop {
                let children: Vec<&UrdfJoint> = joints.iter().filter(|j| j.parent == at).collect();
                match children.as_slice() {
                    [] => break at,
                    [only] => at = only.child.clone(),
                    _ => return Err(invalid(format!("link {at} branches; name the tip link"))),
                }
            }
        }
    };
    // Walk up from the tip to the base.
    let mut path_joints = Vec::new();
    let mut at = tip.clone();
    while at != base {
        let j = joints
            .iter()
            .find(|j| j.child == at)
            .ok_or_else(|| invalid(format!("link {tip} is not below {base}")))?;
        path_joints.push(j);
        at = j.parent.clone();
        if path_joints.len() > joints.len() {
            return Err(invalid("the joint tree has a cycle".into()));
        }
    }
    path_joints.reverse();

    let geometry_of = |link: &str| -> Result<Vec<Point3<f64>>, UrdfError> {
        let Some(node) = link_node(link) else {
            return Ok(Vec::new());
        };
        let collisions: Vec<_> = node
            .children()
            .filter(|n| n.has_tag_name("collision"))
            .collect();
        let elements = if collisions.is_empty() {
            node.children()
                .filter(|n| n.has_tag_name("visual"))
                .collect()
        } else {
            collisions
        };
        let mut pts = Vec::new();
        for e in elements {
            pts.extend(geometry_points(path, e)?);
        }
        Ok(pts)
    };

    let mut chain_joints = Vec::new();
    // Geometry points of each moving link (index = link), in that link's frame.
    let mut link_points: Vec<Vec<Point3<f64>>> = vec![geometry_of(&base)?];
    // Next-joint origins per link, for links without geometry.
    let mut link_ends: Vec<Point3<f64>> = Vec::new();
    let mut pending = Isometry3::identity();
    for j in path_joints {
        match j.kind.as_str() {
            "fixed" => {
                pending *= j.origin;
                let pts = geometry_of(&j.child)?;
                let last = link_points.len() - 1;
                link_points[last].extend(pts.into_iter().map(|p| pending * p));
            }
            "revolute" | "continuous" => {
                if j.lower.partial_cmp(&j.upper) != Some(std::cmp::Ordering::Less) {
                    return Err(invalid(format!(
                        "joint {} has lower limit {} ≥ upper {}",
                        j.name, j.lower, j.upper
                    )));
                }
                let axis = Unit::try_new(j.axis, 1e-9)
                    .ok_or_else(|| invalid(format!("joint {} has a zero axis", j.name)))?;
                let parent_from_joint = pending * j.origin;
                link_ends.push(Point3::from(parent_from_joint.translation.vector));
                chain_joints.push(Joint {
                    name: j.name.clone(),
                    parent_from_joint,
                    axis,
                    lower: j.lower,
                    upper: j.upper,
                    max_velocity: if j.velocity > 0.0 { j.velocity } else { 3.0 },
                    max_acceleration: options.max_acceleration,
                });
                pending = Isometry3::identity();
                link_points.push(geometry_of(&j.child)?);
            }
            other => {
                return Err(invalid(format!(
                    "joint {} is {other}; only revolute, continuous and fixed joints are supported",
                    j.name
                )))
            }
        }
    }
    if chain_joints.is_empty() {
        return Err(invalid(format!(
            "no revolute joint between {base} and {tip}"
        )));
    }
    link_ends.push(Point3::from(pending.translation.vector));
    let mut capsules = Vec::new();
    for (link, pts) in link_points.iter().enumerate() {
        let (a, b, radius) =
            fit_capsule(pts).unwrap_or((Point3::origin(), link_ends[link], options.default_radius));
        capsules.push(LinkCapsule { link, a, b, radius });
    }
    Ok(Chain {
        name: robot.attribute("name").unwrap_or("urdf").to_string(),
        joints: chain_joints,
        last_from_flange: pending,
        capsules,
        dh: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fitted_capsule_contains_every_point() {
        let pts: Vec<Point3<f64>> = (0..200)
            .map(|i| {
                let t = i as f64 * 0.37;
                Point3::new(t.sin() * 0.05, (t * 1.3).cos() * 0.04, (i as f64) * 0.002)
            })
            .collect();
        let (a, b, r) = fit_capsule(&pts).expect("fits");
        let ab = b - a;
        for p in &pts {
            let t = ((p - a).dot(&ab) / ab.norm_squared().max(1e-18)).clamp(0.0, 1.0);
            assert!((p - (a + ab * t)).norm() <= r + 1e-9);
        }
        assert!(ab.norm() > 0.2, "the axis follows the long direction");
    }

    #[test]
    fn a_two_joint_urdf_with_fixed_joints_and_primitives() {
        let dir = tempfile::tempdir().expect("tempdir");
        let file = dir.path().join("arm.urdf");
        std::fs::write(
            &file,
            r#"<robot name="two">
              <link name="world"/>
              <joint name="mount" type="fixed"><parent link="world"/><child link="base"/><origin xyz="0 0 0.1"/></joint>
              <link name="base"><collision><geometry><cylinder radius="0.05" length="0.1"/></geometry></collision></link>
              <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="2"/></joint>
              <link name="l1"><collision><origin xyz="0.25 0 0"/><geometry><box size="0.5 0.04 0.04"/></geometry></collision></link>
              <joint name="j2" type="continuous"><parent link="l1"/><child link="l2"/><origin xyz="0.5 0 0"/><axis xyz="0 1 0"/></joint>
              <link name="l2"/>
              <joint name="tool" type="fixed"><parent link="l2"/><child link="tool0"/><origin xyz="0.2 0 0"/></joint>
              <link name="tool0"/>
            </robot>"#,
        )
        .expect("write");
        let chain = chain_from_urdf(&file, &UrdfOptions::default()).expect("parses");
        assert_eq!(chain.dof(), 2);
        let p = chain.fk(&[0.0, 0.0]).translation.vector;
        assert!((p - Vector3::new(0.7, 0.0, 0.2)).norm() < 1e-12, "{p}");
        let p = chain
            .fk(&[std::f64::consts::FRAC_PI_2, 0.0])
            .translation
            .vector;
        assert!((p - Vector3::new(0.0, 0.7, 0.2)).norm() < 1e-12, "{p}");
        assert_eq!(chain.joints[1].upper, std::f64::consts::TAU);
        // Link 1's capsule follows the box along x.
        let c = &chain.capsules[1];
        assert!((c.b - c.a).norm() > 0.4 && c.radius < 0.04, "{c:?}");

        std::fs::write(&file, "<robot><joint name='x' type='prismatic'><parent link='a'/><child link='b'/></joint><link name='a'/><link name='b'/></robot>").expect("write");
        let err = chain_from_urdf(&file, &UrdfOptions::default()).expect_err("prismatic");
        assert!(err.to_string().contains("prismatic"), "{err}");
        std::fs::write(&file, "<robot").expect("write");
        assert!(chain_from_urdf(&file, &UrdfOptions::default()).is_err());
    }
}
