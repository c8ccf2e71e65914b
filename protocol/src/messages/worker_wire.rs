//! The worker messages byte for byte, for native clients in any language.
//!
//! A generative worker speaks four messages with the server: [`Message::ProxyRequest`]
//! (server → worker, the payload of a query on `osvp/worker/{id}/proxy`),
//! [`Message::ProxyProgress`] (worker → server, intermediate replies to that query, at least
//! every few seconds), [`Message::ProxyReply`] or [`Message::Error`] (the final reply), plus
//! [`Message::ProxyCancel`] (server → worker, a query on `osvp/worker/{id}/cancel`, echoed)
//! and [`Message::WorkerInfo`] (the reply to a query on `osvp/worker/{id}/info`). Keys:
//! [`crate::keys`]. Every payload is one envelope, [postcard](https://postcard.jamesmunns.com/wire-format)
//! encoded; golden files of each message are in `protocol/tests/data/worker/` and a test fails
//! when the layout changes.
//!
//! # Primitive encodings (postcard 1.x)
//! - `u16`, `u32`, `u64` and every length: *varint* — unsigned LEB128, 7 bits per byte, low
//!   group first, high bit set on every byte but the last (`2` → `02`, `300` → `ac 02`).
//! - `u8`, `bool`: one byte (`bool`: `00` / `01`).
//! - `f32`: 4 bytes, `f64`: 8 bytes, IEEE 754 little endian.
//! - `String`: varint byte length, then UTF-8 bytes. `Vec<T>`: varint element count, then the
//!   elements. `[T; N]`: the N elements back to back, no length.
//! - `Option<T>`: `00` (none) or `01` followed by `T`.
//! - enum: varint variant index, then the variant's fields in order. struct: fields in order,
//!   no names, no padding.
//!
//! # Envelope
//! `varint(u16 version)` = [`PROTOCOL_VERSION`] (4: one byte `04`), then `varint(variant)` of
//! [`Message`] (the indices below), then the fields. Nothing may follow (trailing bytes are
//! refused); the whole payload is at most [`MAX_MESSAGE_BYTES`].
//!
//! # Messages
//! | variant | index | fields, in order |
//! |---|---|---|
//! | `Error` | 9 ([`ERROR`]) | `job: Option<String>`, `kind: varint` ([`ErrorKind`]; `Proxy` = 5), `message: String` |
//! | `ProxyRequest` | 14 ([`PROXY_REQUEST`]) | `job: String`, `robot: String`, `center: [f64; 3]` (m, world), `size: f64` (bounding radius, m), `references: Vec<PosedCapture>` |
//! | `ProxyReply` | 15 ([`PROXY_REPLY`]) | `job: String`, `positions: Vec<[f32; 3]>` (m, world), `triangles: Vec<[u32; 3]>` (each index a varint), `colors: Vec<[f32; 3]>` (one per position, in [0, 1]), `iou: Option<f32>` |
//! | `ProxyProgress` | 16 ([`PROXY_PROGRESS`]) | `job: String`, `progress: f32` (in [0, 1]), `note: String` |
//! | `ProxyCancel` | 17 ([`PROXY_CANCEL`]) | `job: String`, `reason: String` |
//! | `WorkerInfo` | 18 ([`WORKER_INFO`]) | `worker: String`, `slots: varint u32` (1–1024), `backend: String` |
//!
//! `PosedCapture` = `intrinsics`, `world_from_camera`, `image: WireImage`,
//! `mask: Option<WireImage>`, where
//! - `intrinsics` = `width: varint u32`, `height: varint u32`, `fx, fy, cx, cy: f64` (pixels,
//!   pixel centres at +0.5), then `distortion` = `k1, k2, p1, p2, k3: f64` (OpenCV's lens
//!   distortion of normalised coordinates, all zero for a pinhole; since version 4);
//! - `world_from_camera` = `translation: [f64; 3]`, `rotation: [f64; 4]` (unit quaternion
//!   x, y, z, w), OpenCV camera axes (x right, y down, z forward), metres, world z up;
//! - `WireImage` = `width: varint u32`, `height: varint u32`, `encoding: varint` (0 PNG,
//!   1 raw RGB8 rows, 2 raw single-channel rows), `data: Vec<u8>` (for raw encodings exactly
//!   `3·w·h` or `w·h` bytes). Masks: non-zero = object.
//!
//! # Examples
//! `ProxyProgress { job: "j1", progress: 0.35, note: "running" }`:
//! ```text
//! 04 10 02 6a 31 33 33 b3 3e 07 72 75 6e 6e 69 6e 67
//! │  │  └ "j1"    └ 0.35f32   └ "running"
//! │  └ variant 16
//! └ version 4
//! ```
//! `WorkerInfo { worker: "w1", slots: 2, backend: "exec" }`: `04 12 02 77 31 02 04 65 78 65 63`.
//! `Error { job: Some("j1"), kind: Proxy, message: "oom" }`: `04 09 01 02 6a 31 05 03 6f 6f 6d`.
//! A reply with one triangle `[0, 1, 2]` over positions (0,0,0), (1,0,0), (0,1,0), grey
//! colours and IoU 1.0: `04 0f 02 6a 31 03` + 36 bytes of positions + `01 00 01 02` + `03` +
//! 36 bytes of colours (`00 00 00 3f` each) + `01 00 00 80 3f`.
//!
//! # Conversation
//! The server sends a `ProxyRequest` query (without consolidation, so each reply arrives as
//! it is sent). The worker answers `ProxyProgress` replies while the request waits for a slot
//! and while the model runs — at least every few seconds, or the server gives the request up
//! after its stall timeout — and ends with one `ProxyReply` (world frame) or `Error`. The
//! server checks the reply's job id, vertex and triangle counts, finite coordinates, colours in
//! [0, 1] and that every vertex lies within a few `size` of `center`.

#[allow(unused_imports)]
use super::{ErrorKind, Message, MAX_MESSAGE_BYTES, PROTOCOL_VERSION};

/// Variant index of [`Message::Error`].
pub const ERROR: u32 = 9;
/// Variant index of [`Message::ProxyRequest`].
pub const PROXY_REQUEST: u32 = 14;
/// Variant index of [`Message::ProxyReply`].
pub const PROXY_REPLY: u32 = 15;
/// Variant index of [`Message::ProxyProgress`].
pub const PROXY_PROGRESS: u32 = 16;
/// Variant index of [`Message::ProxyCancel`].
pub const PROXY_CANCEL: u32 = 17;
/// Variant index of [`Message::WorkerInfo`].
pub const WORKER_INFO: u32 = 18;
