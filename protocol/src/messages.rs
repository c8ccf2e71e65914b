//! The fleet's wire messages: one versioned [`Message`] enum, postcard-encoded, with exactly
//! one [`encode`] / [`decode`] pair. The wire form is `(version: u16, message)`; decoding
//! rejects other versions before looking at the body, rejects trailing bytes and anything
//! larger than [`MAX_MESSAGE_BYTES`], and never panics on arbitrary input. Decoded messages are
//! validated ([`Message::validate`]): finite poses, unit quaternions, consistent image sizes,
//! valid ids.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

mod validate;
pub mod worker_wire;

use crate::camera::Intrinsics;
use crate::image::{Mask, RgbImage};
use crate::keys::valid_id;

/// The protocol version spoken by this build (4: the camera's lens distortion in
/// [`Intrinsics`]; 3: the worker messages `ProxyProgress`,
/// `ProxyCancel`, `WorkerInfo` and the registration IoU of `ProxyReply`).
pub const PROTOCOL_VERSION: u16 = 4;

/// Largest accepted encoded message (64 MiB: a few dozen PNG captures).
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

/// A rigid pose on the wire: translation (m) and unit quaternion `[x, y, z, w]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WirePose {
    /// Translation.
    pub translation: [f64; 3],
    /// Rotation quaternion `[x, y, z, w]`.
    pub rotation: [f64; 4],
}

impl From<&Isometry3<f64>> for WirePose {
    fn from(p: &Isometry3<f64>) -> Self {
        let q = p.rotation.coords;
        Self {
            translation: p.translation.vector.into(),
            rotation: [q.x, q.y, q.z, q.w],
        }
    }
}

impl WirePose {
    /// The isometry; `None` unless finite with a unit quaternion (within 1e-6).
    pub fn isometry(&self) -> Option<Isometry3<f64>> {
        let [x, y, z, w] = self.rotation;
        let q = Quaternion::new(w, x, y, z);
        let finite = self
            .translation
            .iter()
            .chain(&self.rotation)
            .all(|v| v.is_finite());
        if !finite || (q.norm() - 1.0).abs() > 1e-6 {
            return None;
        }
        Some(Isometry3::from_parts(
            Translation3::new(
                self.translation[0],
                self.translation[1],
                self.translation[2],
            ),
            UnitQuaternion::from_quaternion(q),
        ))
    }
}

/// How image bytes are encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ImageEncoding {
    /// PNG file bytes.
    Png,
    /// Raw RGB8 rows, `3 · width · height` bytes.
    Rgb8,
    /// Raw single-channel rows (masks), `width · height` bytes.
    Gray8,
}

/// An image on the wire.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WireImage {
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// Encoding of `data`.
    pub encoding: ImageEncoding,
    /// The bytes.
    pub data: Vec<u8>,
}

impl WireImage {
    /// Raw RGB8 from an image.
    pub fn rgb(image: &RgbImage) -> Self {
        Self {
            width: image.width,
            height: image.height,
            encoding: ImageEncoding::Rgb8,
            data: image.data.clone(),
        }
    }

    /// Raw mask bytes.
    pub fn mask(mask: &Mask) -> Self {
        Self {
            width: mask.width,
            height: mask.height,
            encoding: ImageEncoding::Gray8,
            data: mask.data.clone(),
        }
    }

    fn check_size(&self) -> Result<(), String> {
        let pixels = u64::from(self.width) * u64::from(self.height);
        if pixels == 0 || pixels > 64 << 20 {
            return Err(format!("image size {}×{}", self.width, self.height));
        }
        let expected = match self.encoding {
            ImageEncoding::Png => return Ok(()),
            ImageEncoding::Rgb8 => 3 * pixels,
            ImageEncoding::Gray8 => pixels,
        };
        if self.data.len() as u64 != expected {
            return Err(format!(
                "{}×{} {:?} image has {} bytes, expected {expected}",
                self.width,
                self.height,
                self.encoding,
                self.data.len()
            ));
        }
        Ok(())
    }

    /// Decodes to an RGB image.
    pub fn to_rgb(&self) -> Result<RgbImage, String> {
        self.check_size()?;
        match self.encoding {
            ImageEncoding::Rgb8 => Ok(RgbImage {
                width: self.width,
                height: self.height,
                data: self.data.clone(),
            }),
            ImageEncoding::Gray8 => Ok(RgbImage {
                width: self.width,
                height: self.height,
                data: self.data.iter().flat_map(|&v| [v, v, v]).collect(),
            }),
            ImageEncoding::Png => {
                // The PNG header's own size is bounded by the declared one before decoding, so
                // a small message cannot make the decoder allocate a huge image.
                let mut reader = image::ImageReader::with_format(
                    std::io::Cursor::new(&self.data),
                    image::ImageFormat::Png,
                );
                let mut limits = image::Limits::default();
                limits.max_image_width = Some(self.width);
                limits.max_image_height = Some(self.height);
                limits.max_alloc = Some(8 * u64::from(self.width) * u64::from(self.height) + 4096);
                reader.limits(limits);
                let img = reader.decode().map_err(|e| format!("PNG: {e}"))?.to_rgb8();
                if img.width() != self.width || img.height() != self.height {
                    return Err("PNG size differs from the declared size".into());
                }
                Ok(RgbImage {
                    width: self.width,
                    height: self.height,
                    data: img.into_raw(),
                })
            }
        }
    }

    /// Decodes to a mask (non-zero = object).
    pub fn to_mask(&self) -> Result<Mask, String> {
        self.check_size()?;
        match self.encoding {
            ImageEncoding::Gray8 => Ok(Mask {
                width: self.width,
                height: self.height,
                data: self.data.clone(),
            }),
            _ => {
                let rgb = self.to_rgb()?;
                Ok(Mask {
                    width: rgb.width,
                    height: rgb.height,
                    data: rgb
                        .data
                        .chunks_exact(3)
                        .map(|c| c[0].max(c[1]).max(c[2]))
                        .collect(),
                })
            }
        }
    }
}

/// A posed capture.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PosedCapture {
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
    /// `world_from_camera`, OpenCV axes.
    pub world_from_camera: WirePose,
    /// The image.
    pub image: WireImage,
    /// The object mask, when the agent has one.
    pub mask: Option<WireImage>,
}

/// Which arm an agent drives (for reachability bookkeeping and monitoring).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotDescription {
    /// Arm model name (`ur5`, or the URDF's robot name).
    pub arm: String,
    /// Joint count.
    pub dof: u32,
    /// The arm base in the world.
    pub world_from_base: WirePose,
    /// The camera's intrinsics.
    pub intrinsics: Intrinsics,
}

/// Machine-readable error kinds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ErrorKind {
    /// The message could not be decoded or validated.
    BadMessage,
    /// The protocol version is not supported.
    UnsupportedVersion,
    /// The request is not valid in the job's current state.
    WrongState,
    /// Localization failed (e.g. object not in view).
    Localization,
    /// Planning failed.
    Planning,
    /// The proxy stage failed.
    Proxy,
    /// Execution failed on the robot.
    Execution,
    /// The job was cancelled.
    Cancelled,
    /// Anything else.
    Internal,
}

/// A job's stage, as reported to agents and monitoring.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum JobStage {
    /// Waiting for the carving captures.
    Localize,
    /// Waiting for reachability and the reference captures.
    Reference,
    /// Building the proxy model.
    Proxy,
    /// Solving the covering.
    Covering,
    /// Solving the path.
    Path,
    /// The robot executes the plan.
    Executing,
    /// Finished.
    Done,
    /// Failed.
    Failed,
    /// Cancelled.
    Cancelled,
    /// Carried on by another server (this server was down when the robot moved it).
    HandedOver,
}

/// The reachability report of a handed-over job (as in [`Message::Reachability`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandedReachability {
    /// One flag per candidate.
    pub reachable: Vec<bool>,
    /// Candidate indices of the reference captures.
    pub reference_views: Vec<u32>,
    /// The reference captures.
    pub captures: Vec<PosedCapture>,
}

/// The plan of a handed-over job (as in [`Message::Plan`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandedPlan {
    /// Visiting order (candidate indices).
    pub path: Vec<u32>,
    /// Poses of the path's views.
    pub poses: Vec<WirePose>,
    /// Movement cost of the path (m).
    pub movement_cost: f64,
}

/// Every message of the fleet.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Message {
    /// Agent → server: a robot joins (or rejoins after a restart, naming its current job).
    Hello {
        /// Robot id.
        robot: String,
        /// The agent's protocol version.
        protocol_version: u16,
        /// The arm.
        description: RobotDescription,
        /// The job the agent is in the middle of, if any.
        resume_job: Option<String>,
    },
    /// Server → agent: accepted; the carving poses to capture for a new job.
    HelloAck {
        /// The job id (new, or the resumed one).
        job: String,
        /// The job's stage.
        stage: JobStage,
        /// Carving poses (`world_from_camera`).
        carving_poses: Vec<WirePose>,
    },
    /// Agent → server: the carving captures.
    CarvingCapture {
        /// Job id.
        job: String,
        /// Captures in pose order.
        captures: Vec<PosedCapture>,
    },
    /// Server → agent: the candidate views around the localized object.
    ViewSpace {
        /// Job id.
        job: String,
        /// Object centre.
        center: [f64; 3],
        /// Object size.
        size: f64,
        /// Candidate camera poses.
        candidates: Vec<WirePose>,
        /// How many reference views to capture.
        reference_count: u32,
    },
    /// Agent → server: which candidates are reachable, and the reference captures.
    Reachability {
        /// Job id.
        job: String,
        /// One flag per candidate.
        reachable: Vec<bool>,
        /// Candidate indices of the reference captures.
        reference_views: Vec<u32>,
        /// The reference captures.
        captures: Vec<PosedCapture>,
    },
    /// Server → agent: the plan: candidate indices in visiting order.
    Plan {
        /// Job id.
        job: String,
        /// Visiting order (candidate indices).
        path: Vec<u32>,
        /// Poses of the path's views.
        poses: Vec<WirePose>,
        /// Movement cost of the path (m).
        movement_cost: f64,
    },
    /// Agent → server: execution progress.
    Progress {
        /// Job id.
        job: String,
        /// Views captured so far.
        captured: u32,
        /// Views in the plan.
        total: u32,
        /// Candidate indices found unreachable at execution.
        unreachable: Vec<u32>,
    },
    /// Agent → server: one captured view of the plan (uploaded as it is taken).
    CaptureUpload {
        /// Job id.
        job: String,
        /// Position in the path.
        sequence: u32,
        /// Candidate index.
        view: u32,
        /// The capture.
        capture: PosedCapture,
    },
    /// Agent → server: all views done.
    ExecutionDone {
        /// Job id.
        job: String,
        /// Views captured.
        captured: u32,
        /// Views reported unreachable.
        unreachable: Vec<u32>,
    },
    /// Either way: an error.
    Error {
        /// Job id, when it concerns one.
        job: Option<String>,
        /// Kind.
        kind: ErrorKind,
        /// Human-readable message.
        message: String,
    },
    /// Either way: cancel a job.
    Cancel {
        /// Job id.
        job: String,
        /// Why.
        reason: String,
    },
    /// Server → agent: the server is at capacity for this request.
    Busy {
        /// Retry after this many milliseconds.
        retry_after_ms: u64,
    },
    /// Server → agent: what the server holds of a job (reply to `ExecutionDone` and to a
    /// resuming hello in the executing stage). Captures missing from `received` are to be
    /// uploaded again; the job is over for the agent once `stage` is `Done`.
    JobStatus {
        /// Job id.
        job: String,
        /// The job's stage on the server.
        stage: JobStage,
        /// Sequences of the captures the server has stored (acknowledged), ascending.
        received: Vec<u32>,
    },
    /// Agent → server: the agent's server is gone and its job moves here. Carries what the
    /// agent sent and received for the job so far, so the server carries on where the job was
    /// (captures already taken are re-uploaded on the server's `JobStatus`). Answered like a
    /// resuming hello.
    Handover {
        /// Robot id.
        robot: String,
        /// The arm.
        description: RobotDescription,
        /// The job.
        job: String,
        /// The carving captures sent (empty if not yet sent).
        carving: Vec<PosedCapture>,
        /// The reachability report sent, if any.
        reachability: Option<HandedReachability>,
        /// The plan received, if any.
        plan: Option<HandedPlan>,
    },
    /// Server → worker: build a proxy (query on `osvp/worker/{id}/proxy`; byte layout in
    /// [`worker_wire`]).
    ProxyRequest {
        /// Job id.
        job: String,
        /// Robot whose object it is.
        robot: String,
        /// Object centre.
        center: [f64; 3],
        /// Object size.
        size: f64,
        /// Reference captures.
        references: Vec<PosedCapture>,
    },
    /// Worker → server: the proxy mesh (world frame, vertex colours); the final reply to a
    /// `ProxyRequest` query.
    ProxyReply {
        /// Job id.
        job: String,
        /// Vertex positions.
        positions: Vec<[f32; 3]>,
        /// Triangles.
        triangles: Vec<[u32; 3]>,
        /// Vertex colours in `[0, 1]`.
        colors: Vec<[f32; 3]>,
        /// Mean silhouette IoU of the mesh against the reference masks, when the worker
        /// measured it (registration).
        iou: Option<f32>,
    },
    /// Worker → server: an intermediate reply to a `ProxyRequest` query, sent at least every
    /// few seconds while the model runs, so the server tells a slow worker from a dead one.
    ProxyProgress {
        /// Job id.
        job: String,
        /// Fraction done in `[0, 1]` (as last reported by the model).
        progress: f32,
        /// What the worker is doing (`queued`, `running`, `registering`, ...).
        note: String,
    },
    /// Server → worker (query on `osvp/worker/{id}/cancel`): stop building a job's proxy (the
    /// worker kills the model's process group); answered with `ProxyCancel` echoed.
    ProxyCancel {
        /// Job id.
        job: String,
        /// Why.
        reason: String,
    },
    /// Worker → server (reply on `osvp/worker/{id}/info`): what the worker offers.
    WorkerInfo {
        /// Worker id.
        worker: String,
        /// Requests it runs at once (the server keeps at most this many on it).
        slots: u32,
        /// Backend name (`exec`, `oracle`).
        backend: String,
    },
    /// Agent → server: views of the plan failed during execution (no collision-free motion,
    /// or the motion itself failed). The server re-solves the covering for the rest with the
    /// failed views excluded and the captured ones fixed, and answers with [`Message::Replanned`]
    /// (the same remaining path when it cannot re-solve). Added after the worker messages so
    /// that their variant numbers stay.
    ReplanRequest {
        /// Job id.
        job: String,
        /// The revision of the plan the agent holds (0: the first [`Message::Plan`]).
        revision: u32,
        /// Views of the path attempted so far (the position in the path the agent goes on
        /// from).
        attempted: u32,
        /// Candidate indices that failed so far in this job (all of them).
        failed: Vec<u32>,
    },
    /// Server → agent: the plan's next revision. The path keeps the `attempted` views it was
    /// asked from as its start and replaces the rest, so a capture's `sequence` stays its
    /// position in the path.
    Replanned {
        /// Job id.
        job: String,
        /// The revision (one more than the request's).
        revision: u32,
        /// Visiting order (candidate indices): the attempted views, then the new remainder.
        path: Vec<u32>,
        /// Poses of the path's views.
        poses: Vec<WirePose>,
        /// Movement cost of the new remainder from where the arm stood (m).
        movement_cost: f64,
    },
}

/// Most slots a worker may declare.
pub const MAX_WORKER_SLOTS: u32 = 1024;

/// Why bytes could not be decoded (or a message encoded).
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum WireError {
    /// Larger than [`MAX_MESSAGE_BYTES`].
    #[error("message of {0} bytes exceeds the limit of {MAX_MESSAGE_BYTES}")]
    TooLarge(usize),
    /// Another protocol version.
    #[error("unsupported protocol version {got} (this build speaks {PROTOCOL_VERSION})")]
    Version {
        /// What the message carried.
        got: u16,
    },
    /// Not a valid message.
    #[error("malformed message: {0}")]
    Malformed(String),
    /// Bytes after the message.
    #[error("{0} trailing bytes after the message")]
    TrailingBytes(usize),
    /// Decoded but inconsistent.
    #[error("invalid message: {0}")]
    Invalid(String),
}

/// Encodes a message with the protocol version.
pub fn encode(message: &Message) -> Result<Vec<u8>, WireError> {
    let bytes = postcard::to_stdvec(&(PROTOCOL_VERSION, message))
        .map_err(|e| WireError::Malformed(e.to_string()))?;
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(WireError::TooLarge(bytes.len()));
    }
    Ok(bytes)
}

/// Decodes and validates a message (see the module documentation).
pub fn decode(bytes: &[u8]) -> Result<Message, WireError> {
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(WireError::TooLarge(bytes.len()));
    }
    let (version, rest): (u16, &[u8]) =
        postcard::take_from_bytes(bytes).map_err(|e| WireError::Malformed(e.to_string()))?;
    if version != PROTOCOL_VERSION {
        return Err(WireError::Version { got: version });
    }
    let (message, rest): (Message, &[u8]) =
        postcard::take_from_bytes(rest).map_err(|e| WireError::Malformed(e.to_string()))?;
    if !rest.is_empty() {
        return Err(WireError::TrailingBytes(rest.len()));
    }
    message.validate().map_err(WireError::Invalid)?;
    Ok(message)
}

/// The wire reply carrying a proxy mesh (world frame): positions, triangles and one colour per
/// vertex (baked from the mesh's colour source), with the registration IoU if measured.
pub fn proxy_reply(job: &str, mesh: &crate::Mesh, iou: Option<f32>) -> Message {
    Message::ProxyReply {
        job: job.to_string(),
        positions: mesh
            .positions
            .iter()
            .map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .collect(),
        triangles: mesh.triangles.clone(),
        colors: mesh.baked_vertex_colors(),
        iou,
    }
}

/// The mesh of a (validated) `ProxyReply`'s fields.
pub fn proxy_mesh(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    colors: &[[f32; 3]],
) -> crate::Mesh {
    crate::Mesh {
        positions: positions
            .iter()
            .map(|p| nalgebra::Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
            .collect(),
        triangles: triangles.to_vec(),
        vertex_colors: colors.to_vec(),
        ..crate::Mesh::default()
    }
}

#[cfg(test)]
mod tests;
