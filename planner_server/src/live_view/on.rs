//! The live view with the rerun SDK (the `rerun` feature).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;
use std::time::Instant;

use nalgebra::{Isometry3, Point3};
use protocol::dataset::Split;
use protocol::{Intrinsics, Mesh};
use re_sdk_types::archetypes as arch;
use re_sdk_types::{components, datatypes};

use super::{stage_index, LiveTarget, LiveViewError};
use crate::plan::Plan;
use crate::server::JobRecord;
use crate::view_space::ViewSpace;
use protocol::messages::JobStage;

/// A live view (cheap to clone: clones share the stream and its clock; any thread may log).
#[derive(Clone)]
pub struct LiveView {
    rec: re_sdk::RecordingStream,
    opened: Instant,
}

/// The timeline every entry is logged on.
const TIMELINE: &str = "time";

impl LiveView {
    /// Opens the recording stream to `target`; `application` names the recording
    /// (`osvp-plan`, `osvp-serve`, ...; a name in the code, never user input).
    pub fn open(target: &LiveTarget, application: &'static str) -> Result<Self, LiveViewError> {
        let builder = re_sdk::RecordingStreamBuilder::new(application);
        let rec = match target {
            LiveTarget::File(path) => builder.save(path)?,
            LiveTarget::Connect(addr) => builder.connect_grpc_opts(LiveTarget::url(addr))?,
        };
        // World frame: z up, right-handed (as every pose in osvp).
        rec.log_static("robots", &arch::ViewCoordinates::RIGHT_HAND_Z_UP())?;
        Ok(Self {
            rec,
            opened: Instant::now(),
        })
    }

    fn now(&self) {
        self.rec
            .set_duration_secs(TIMELINE, self.opened.elapsed().as_secs_f64());
    }

    /// Logs one entry at the current time; a failed log (e.g. a viewer gone) is a warning,
    /// never an error of the command being watched.
    fn log(&self, path: &str, entry: &impl re_sdk::AsComponents) {
        self.now();
        if let Err(e) = self.rec.log(path, entry) {
            tracing::warn!("live view: {path}: {e}");
        }
    }

    /// The candidate camera centres of a robot's view space.
    pub fn log_view_space(&self, robot: &str, centres: &[Point3<f64>]) {
        let points = arch::Points3D::new(centres.iter().map(point))
            .with_radii([0.01 * spread(centres)])
            .with_colors([components::Color::from_rgb(150, 150, 150)]);
        self.log(&format!("robots/{robot}/view_space"), &points);
    }

    /// One selected or captured view: a pinhole camera at `world_from_camera` (OpenCV axes:
    /// x right, y down, z forward), with its image when given.
    pub fn log_view(
        &self,
        robot: &str,
        index: usize,
        intrinsics: &Intrinsics,
        world_from_camera: &Isometry3<f64>,
        image: Option<arch::EncodedImage>,
    ) {
        let base = format!("robots/{robot}/views/{index}");
        self.log(&base, &transform(world_from_camera));
        let pinhole = arch::Pinhole::from_focal_length_and_resolution(
            [intrinsics.fx as f32, intrinsics.fy as f32],
            [intrinsics.width as f32, intrinsics.height as f32],
        )
        .with_principal_point([intrinsics.cx as f32, intrinsics.cy as f32])
        .with_camera_xyz(components::ViewCoordinates::RDF);
        self.log(&base, &pinhole);
        if let Some(image) = image {
            self.log(&format!("{base}/image"), &image);
        }
    }

    /// The path through `centres` in visiting order.
    pub fn log_path(&self, robot: &str, centres: &[Point3<f64>]) {
        if centres.len() < 2 {
            return;
        }
        let strip = arch::LineStrips3D::new([centres.iter().map(point).collect::<Vec<_>>()])
            .with_radii([0.004 * spread(centres)])
            .with_colors([components::Color::from_rgb(255, 160, 0)]);
        self.log(&format!("robots/{robot}/path"), &strip);
    }

    /// A mesh of the robot's scene: `proxy` (what was planned on) or `object`.
    pub fn log_mesh(&self, robot: &str, name: &str, mesh: &Mesh) {
        let mut entry = arch::Mesh3D::new(
            mesh.positions
                .iter()
                .map(|p| [p.x as f32, p.y as f32, p.z as f32]),
        )
        .with_triangle_indices(mesh.triangles.iter().copied());
        entry = if mesh.vertex_colors.len() == mesh.positions.len() {
            entry.with_vertex_colors(mesh.vertex_colors.iter().map(|c| {
                let [r, g, b] = c.map(srgb_byte);
                components::Color::from_rgb(r, g, b)
            }))
        } else {
            entry.with_albedo_factor(datatypes::Rgba32::from_rgb(190, 190, 200))
        };
        self.log(&format!("robots/{robot}/{name}"), &entry);
    }

    /// The carved volume as coloured points.
    pub fn log_carved(&self, robot: &str, points: &[protocol::point_cloud::ColoredPoint]) {
        let positions: Vec<Point3<f64>> = points.iter().map(|p| p.position).collect();
        let entry = arch::Points3D::new(positions.iter().map(point))
            .with_colors(points.iter().map(|p| {
                let [r, g, b] = p.color;
                components::Color::from_rgb(r, g, b)
            }))
            .with_radii([0.004 * spread(&positions)]);
        self.log(&format!("robots/{robot}/carved"), &entry);
    }

    /// The job's stage (a server stage or an agent phase) and how far execution is.
    pub fn log_stage(
        &self,
        robot: &str,
        job: &str,
        stage: &str,
        stage_index: Option<u8>,
        captured: Option<(usize, usize)>,
    ) {
        let text = match captured {
            Some((done, total)) => format!("{job}: {stage} ({done}/{total} views)"),
            None => format!("{job}: {stage}"),
        };
        self.log(&format!("robots/{robot}/stage"), &arch::TextLog::new(text));
        if let Some(i) = stage_index {
            self.log(
                &format!("robots/{robot}/stage_index"),
                &arch::Scalars::new([f64::from(i)]),
            );
        }
        if let Some((done, _)) = captured {
            self.log(
                &format!("robots/{robot}/captured"),
                &arch::Scalars::new([done as f64]),
            );
        }
    }

    /// An offline plan: view space, selected views, path and the mesh planned on.
    pub fn log_plan(&self, robot: &str, plan: &Plan, mesh_in_world: Option<&Mesh>) {
        let centres: Vec<Point3<f64>> = plan
            .candidates
            .iter()
            .map(|c| Point3::from(c.position))
            .collect();
        self.log_view_space(robot, &centres);
        for &i in &plan.selected {
            let Some(pose) = plan
                .candidates
                .get(i)
                .and_then(|c| protocol::geometry::isometry_from_row_major(&c.world_from_camera))
            else {
                continue;
            };
            self.log_view(robot, i, &plan.intrinsics, &pose, None);
        }
        let path: Vec<Point3<f64>> = plan
            .path
            .iter()
            .filter_map(|&i| centres.get(i).copied())
            .collect();
        self.log_path(robot, &path);
        if let Some(mesh) = mesh_in_world {
            self.log_mesh(robot, "proxy", mesh);
        }
        self.log_stage(
            robot,
            &plan.planner,
            "planned",
            Some(stage_index(JobStage::Done)),
            None,
        );
    }

    /// A finished job's dataset folder (nerfstudio `transforms.json`): its training frames as
    /// cameras with their images, the path through them in order, the seed points
    /// (`ply_file_path`: the carved volume), the proxy (`proxy.obj`) or true object
    /// (`object.obj`) when the folder has one, and, when `view_space` is given (candidate count,
    /// radius as a multiple of the object size) and the file names the object, the view space
    /// around it. Returns the number of views logged.
    pub fn log_dataset(
        &self,
        robot: &str,
        dir: &Path,
        view_space: Option<(usize, f64)>,
    ) -> Result<usize, LiveViewError> {
        let transforms = protocol::dataset::read_transforms(dir)?;
        let intrinsics = transforms.intrinsics();
        let frames = transforms.split_frames(Split::Train);
        let mut centres = Vec::new();
        for (i, frame) in frames.iter().enumerate() {
            let Some(gl) = protocol::geometry::isometry_from_row_major(&frame.transform_matrix)
            else {
                continue;
            };
            // transform_matrix has OpenGL camera axes; the pinhole is logged in OpenCV's.
            let flip = nalgebra::UnitQuaternion::from_axis_angle(
                &nalgebra::Vector3::x_axis(),
                std::f64::consts::PI,
            );
            let world_from_camera = gl * flip;
            centres.push(Point3::from(world_from_camera.translation.vector));
            let image = protocol::dataset::resolve_image(dir, &frame.file_path)
                .map(|path| {
                    std::fs::read(&path)
                        .map(arch::EncodedImage::from_file_contents)
                        .map_err(|reason| LiveViewError::Io { path, reason })
                })
                .transpose()?;
            self.log_view(robot, i, &intrinsics, &world_from_camera, image);
        }
        self.log_path(robot, &centres);
        if let Some(ply) = &transforms.ply_file_path {
            match protocol::point_cloud::read_ply_points(&dir.join(ply)) {
                Ok(points) => self.log_carved(robot, &points),
                Err(e) => tracing::warn!("live view: {}: {e}", dir.join(ply).display()),
            }
        }
        for (file, name) in [("proxy.obj", "proxy"), ("object.obj", "object")] {
            let path = dir.join(file);
            if path.is_file() {
                match protocol::mesh_io::load_mesh(&path) {
                    Ok(mesh) => self.log_mesh(robot, name, &mesh),
                    Err(e) => tracing::warn!("live view: {}: {e}", path.display()),
                }
            }
        }
        let object = transforms
            .osvp
            .as_ref()
            .and_then(|o| Some((Point3::from(o.object_center?), o.object_radius?)));
        if let (Some((n, factor)), Some((center, size))) = (view_space, object) {
            if let Ok(vs) = ViewSpace::hemisphere(center, factor * size, n) {
                let candidates: Vec<Point3<f64>> = vs
                    .views
                    .iter()
                    .map(|v| Point3::from(v.world_from_camera.translation.vector))
                    .collect();
                self.log_view_space(robot, &candidates);
            }
        }
        Ok(centres.len())
    }

    /// Sends what is buffered (at the end of a command; a recording file is complete after it),
    /// waiting at most a few seconds for a viewer that does not take it.
    pub fn flush(&self) {
        if let Err(e) = self
            .rec
            .flush_with_timeout(std::time::Duration::from_secs(5))
        {
            tracing::warn!("live view: flushing: {e}");
        }
    }
}

/// Watches a planning server's jobs from outside (its monitoring records, e.g.
/// `ServerHandle::jobs`): logs every stage change and capture count, and once a job is done,
/// the dataset the server archived. Feed it the records now and then ([`Self::observe`]).
pub struct JobObserver {
    view: LiveView,
    seen: HashMap<String, (JobStage, usize)>,
    archived: BTreeSet<String>,
    view_space: Option<(usize, f64)>,
    datasets: bool,
}

impl JobObserver {
    /// An observer logging to `view`; `view_space` (candidate count, radius factor) draws each
    /// finished job's view space; `datasets: false` skips the archived datasets (when the
    /// caller logs richer ones itself).
    pub fn new(view: LiveView, view_space: Option<(usize, f64)>, datasets: bool) -> Self {
        Self {
            view,
            seen: HashMap::new(),
            archived: BTreeSet::new(),
            view_space,
            datasets,
        }
    }

    /// Logs what changed since the last call, and flushes it (a recording is then complete up
    /// to here even if the process is killed).
    pub fn observe(&mut self, jobs: &[JobRecord]) {
        let mut changed = false;
        for j in jobs {
            let now = (j.stage, j.captured);
            if self.seen.get(&j.job) == Some(&now) {
                continue;
            }
            changed = true;
            self.seen.insert(j.job.clone(), now);
            let captured = (j.planned_views > 0).then_some((j.captured, j.planned_views));
            let stage = format!("{:?}", j.stage).to_lowercase();
            self.view.log_stage(
                &j.robot,
                &j.job,
                &stage,
                Some(stage_index(j.stage)),
                captured,
            );
            if j.stage != JobStage::Done || !self.datasets || self.archived.contains(&j.job) {
                continue;
            }
            self.archived.insert(j.job.clone());
            if let Some(dir) = &j.dataset {
                if let Err(e) = self.view.log_dataset(&j.robot, dir, self.view_space) {
                    tracing::warn!("live view: {}: {e}", j.job);
                }
            }
        }
        if changed {
            self.view.flush();
        }
    }
}

/// What one entity of a recording holds (see [`read_recording`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EntityRecord {
    /// The components logged to it, as `Archetype:field` (e.g. `Pinhole:image_from_camera`).
    pub components: BTreeSet<String>,
    /// The times of its rows on the `time` timeline (s since the view was opened), ascending;
    /// static rows have none.
    pub times: Vec<f64>,
    /// The texts logged to it (`TextLog:text`), in time order.
    pub texts: Vec<String>,
}

impl EntityRecord {
    /// Whether a component whose name contains `component` was logged to it.
    pub fn has(&self, component: &str) -> bool {
        self.components.iter().any(|c| c.contains(component))
    }
}

/// What a recording holds, by entity path (`/robots/…`). For checks of `.rrd` files.
pub fn read_recording(path: &Path) -> Result<BTreeMap<String, EntityRecord>, LiveViewError> {
    let decode = |reason: String| LiveViewError::Decode {
        path: path.to_path_buf(),
        reason,
    };
    let file = std::fs::File::open(path).map_err(|reason| LiveViewError::Io {
        path: path.to_path_buf(),
        reason,
    })?;
    let messages = re_log_encoding::DecoderApp::decode_eager(std::io::BufReader::new(file))
        .map_err(|e| decode(e.to_string()))?;
    let text = arch::TextLog::descriptor_text().component;
    let mut entities: BTreeMap<String, EntityRecord> = BTreeMap::new();
    let mut texts: BTreeMap<String, Vec<(f64, String)>> = BTreeMap::new();
    for message in messages {
        let message = message.map_err(|e| decode(e.to_string()))?;
        let re_sdk::log::LogMsg::ArrowMsg(_, arrow) = message else {
            continue;
        };
        let chunk =
            re_sdk::log::Chunk::from_arrow_msg(&arrow).map_err(|e| decode(e.to_string()))?;
        let entity = chunk.entity_path().to_string();
        let record = entities.entry(entity.clone()).or_default();
        record
            .components
            .extend(chunk.components_identifiers().map(|c| c.to_string()));
        let times: Vec<f64> = chunk
            .timelines()
            .values()
            .find(|t| t.name() == TIMELINE)
            .map(|t| t.times_raw().iter().map(|&ns| ns as f64 * 1e-9).collect())
            .unwrap_or_default();
        record.times.extend(&times);
        let logged = chunk
            .iter_slices::<String>(text)
            .enumerate()
            .flat_map(|(row, batch)| {
                let t = times.get(row).copied().unwrap_or(f64::NEG_INFINITY);
                batch.into_iter().map(move |s| (t, s.as_str().to_string()))
            });
        texts.entry(entity).or_default().extend(logged);
    }
    for (entity, mut logged) in texts {
        logged.sort_by(|a, b| a.0.total_cmp(&b.0));
        if let Some(record) = entities.get_mut(&entity) {
            record.texts = logged.into_iter().map(|(_, s)| s).collect();
        }
    }
    for record in entities.values_mut() {
        record.times.sort_by(f64::total_cmp);
    }
    Ok(entities)
}

fn point(p: &Point3<f64>) -> [f32; 3] {
    [p.x as f32, p.y as f32, p.z as f32]
}

fn transform(pose: &Isometry3<f64>) -> arch::Transform3D {
    let t = pose.translation.vector;
    let q = pose.rotation.into_inner().coords; // (i, j, k, w)
    arch::Transform3D::from_translation_rotation(
        [t.x as f32, t.y as f32, t.z as f32],
        datatypes::Quaternion::from_xyzw([q.x as f32, q.y as f32, q.z as f32, q.w as f32]),
    )
}

/// A size for markers: the extent of the points (1 when there are none).
fn spread(points: &[Point3<f64>]) -> f32 {
    let Some(first) = points.first() else {
        return 1.0;
    };
    let (mut min, mut max) = (first.coords, first.coords);
    for p in points {
        min = min.inf(&p.coords);
        max = max.sup(&p.coords);
    }
    let extent = (max - min).norm() as f32;
    if extent > 0.0 {
        extent
    } else {
        1.0
    }
}

/// Linear `[0, 1]` to an 8-bit sRGB value.
fn srgb_byte(linear: f32) -> u8 {
    let c = linear.clamp(0.0, 1.0);
    let s = if c <= 0.003_130_8 {
        12.92 * c
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0).round() as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn connect_addresses_become_proxy_urls() {
        assert_eq!(
            LiveTarget::url("127.0.0.1:9876"),
            "rerun+http://127.0.0.1:9876/proxy"
        );
        assert_eq!(
            LiveTarget::url("rerun+http://host:1/proxy"),
            "rerun+http://host:1/proxy"
        );
    }

    #[test]
    fn a_recording_holds_the_entities_logged() {
        let dir = tempfile::tempdir().expect("temp dir");
        let file = dir.path().join("view.rrd");
        let view = LiveView::open(&LiveTarget::File(file.clone()), "osvp-test").expect("open");
        let centres = [Point3::new(0.0, 0.0, 1.0), Point3::new(1.0, 0.0, 1.0)];
        view.log_view_space("r1", &centres);
        view.log_view(
            "r1",
            3,
            &Intrinsics::default(),
            &Isometry3::identity(),
            None,
        );
        view.log_path("r1", &centres);
        view.log_stage("r1", "job-1", "proxy", Some(2), Some((0, 5)));
        view.flush();
        drop(view);
        let entities = read_recording(&file).expect("read back");
        let has =
            |entity: &str, component: &str| entities.get(entity).is_some_and(|e| e.has(component));
        assert!(
            has("/robots/r1/view_space", "Points3D:positions"),
            "{entities:?}"
        );
        assert!(
            has("/robots/r1/views/3", "Pinhole:image_from_camera"),
            "{entities:?}"
        );
        assert!(
            has("/robots/r1/views/3", "Transform3D:translation"),
            "{entities:?}"
        );
        assert!(
            has("/robots/r1/path", "LineStrips3D:strips"),
            "{entities:?}"
        );
        assert!(has("/robots/r1/stage", "TextLog:text"), "{entities:?}");
        assert_eq!(
            entities["/robots/r1/stage"].texts,
            ["job-1: proxy (0/5 views)"]
        );
        assert_eq!(entities["/robots/r1/stage"].times.len(), 1);
        assert!(!entities.contains_key("/robots/r2/path"));
    }

    #[test]
    fn a_file_that_is_no_recording_is_an_error() {
        let dir = tempfile::tempdir().expect("temp dir");
        let file = dir.path().join("not.rrd");
        std::fs::write(&file, b"plain text, not a recording").expect("write");
        assert!(matches!(
            read_recording(&file),
            Err(LiveViewError::Decode { .. })
        ));
    }
}
