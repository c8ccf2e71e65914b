//! Fuzzing of every decoder and loader (wire messages, wire PNG images, OBJ/MTL/PNG, PLY, GLB,
//! URDF) with proptest, on a fixed budget so that CI runs it:
//! random bytes and mutations (byte changes, truncation, insertion) of valid seeds must give an
//! error or a value, never a panic, a hang or an unbounded allocation. A decoded message is
//! re-encoded and decoded to the same value.
//!
//! Budget: `OSVP_FUZZ_CASES` cases per property (default 200). A longer run:
//! `OSVP_FUZZ_CASES=20000 cargo test --release -p protocol --test fuzz`.

use std::path::Path;

use nalgebra::Isometry3;
use proptest::prelude::*;
use protocol::mesh_io::{load_mesh_with_limits, load_texture, LoadLimits};
use protocol::messages::{
    self, ErrorKind, JobStage, Message, PosedCapture, RobotDescription, WireImage, WirePose,
};
use protocol::{Intrinsics, Mask, RgbImage};

fn cases() -> u32 {
    std::env::var("OSVP_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200)
}

fn capture() -> PosedCapture {
    let intr = Intrinsics::default().scaled_to(4, 3);
    PosedCapture {
        intrinsics: intr,
        world_from_camera: WirePose::from(&Isometry3::translation(0.1, 0.2, 0.3)),
        image: WireImage::rgb(&RgbImage::new(4, 3)),
        mask: Some(WireImage::mask(&Mask::new(4, 3))),
    }
}

/// One valid encoding of every message kind.
fn seeds() -> Vec<Vec<u8>> {
    let pose = WirePose::from(&Isometry3::identity());
    let messages = vec![
        Message::Hello {
            robot: "r1".into(),
            protocol_version: messages::PROTOCOL_VERSION,
            description: RobotDescription {
                arm: "ur5".into(),
                dof: 6,
                world_from_base: pose,
                intrinsics: Intrinsics::default(),
            },
            resume_job: Some("job-000001".into()),
        },
        Message::HelloAck {
            job: "j1".into(),
            stage: JobStage::Localize,
            carving_poses: vec![pose, pose],
        },
        Message::CarvingCapture {
            job: "j1".into(),
            captures: vec![capture()],
        },
        Message::ViewSpace {
            job: "j1".into(),
            center: [0.5, 0.0, 0.1],
            size: 0.1,
            candidates: vec![pose; 3],
            reference_count: 3,
        },
        Message::Reachability {
            job: "j1".into(),
            reachable: vec![true, false, true],
            reference_views: vec![0],
            captures: vec![capture()],
        },
        Message::Plan {
            job: "j1".into(),
            path: vec![0, 2],
            poses: vec![pose, pose],
            movement_cost: 1.5,
        },
        Message::ReplanRequest {
            job: "j1".into(),
            revision: 0,
            attempted: 2,
            failed: vec![2],
        },
        Message::Replanned {
            job: "j1".into(),
            revision: 1,
            path: vec![0, 2, 1],
            poses: vec![pose, pose, pose],
            movement_cost: 0.7,
        },
        Message::Progress {
            job: "j1".into(),
            captured: 1,
            total: 2,
            unreachable: vec![2],
        },
        Message::CaptureUpload {
            job: "j1".into(),
            sequence: 0,
            view: 0,
            capture: capture(),
        },
        Message::ExecutionDone {
            job: "j1".into(),
            captured: 1,
            unreachable: vec![],
        },
        Message::Error {
            job: None,
            kind: ErrorKind::Proxy,
            message: "x".into(),
        },
        Message::Cancel {
            job: "j1".into(),
            reason: "r".into(),
        },
        Message::Busy {
            retry_after_ms: 2000,
        },
        Message::JobStatus {
            job: "j1".into(),
            stage: JobStage::Done,
            received: vec![0, 1],
        },
        Message::Handover {
            robot: "r1".into(),
            description: RobotDescription {
                arm: "ur5".into(),
                dof: 6,
                world_from_base: pose,
                intrinsics: Intrinsics::default(),
            },
            job: "job-000001.s1".into(),
            carving: vec![capture()],
            reachability: Some(messages::HandedReachability {
                reachable: vec![true, false],
                reference_views: vec![0],
                captures: vec![capture()],
            }),
            plan: Some(messages::HandedPlan {
                path: vec![1, 0],
                poses: vec![pose, pose],
                movement_cost: 0.5,
            }),
        },
        Message::ProxyRequest {
            job: "j1".into(),
            robot: "r1".into(),
            center: [0.0; 3],
            size: 1.0,
            references: vec![capture()],
        },
        Message::ProxyReply {
            job: "j1".into(),
            positions: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            triangles: vec![[0, 1, 2]],
            colors: vec![[0.5; 3]; 3],
            iou: Some(0.9),
        },
        Message::ProxyProgress {
            job: "j1".into(),
            progress: 0.5,
            note: "running".into(),
        },
        Message::ProxyCancel {
            job: "j1".into(),
            reason: "timeout".into(),
        },
        Message::WorkerInfo {
            worker: "w1".into(),
            slots: 2,
            backend: "exec".into(),
        },
    ];
    messages
        .iter()
        .map(|m| messages::encode(m).expect("seed encodes"))
        .collect()
}

/// A mutation of `seed`: changed bytes, truncations and inserted bytes.
fn mutate(seed: &[u8], edits: &[(usize, u8, u8)]) -> Vec<u8> {
    let mut bytes = seed.to_vec();
    for &(pos, value, kind) in edits {
        if bytes.is_empty() {
            bytes.push(value);
            continue;
        }
        let i = pos % bytes.len();
        match kind % 4 {
            0 | 1 => bytes[i] = value,
            2 => bytes.truncate(i),
            _ => bytes.insert(i, value),
        }
    }
    bytes
}

fn edits() -> impl Strategy<Value = Vec<(usize, u8, u8)>> {
    prop::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..8)
}

fn check_message(bytes: &[u8]) {
    if let Ok(m) = messages::decode(bytes) {
        let again = messages::encode(&m).expect("a decoded message encodes");
        assert_eq!(messages::decode(&again).expect("re-decodes"), m);
    }
}

/// Small valid files of every mesh format (and a texture); the OBJ's MTL and texture and the
/// URDF's mesh are written beside them into `dir`.
fn mesh_seeds(dir: &Path) -> Vec<(&'static str, Vec<u8>)> {
    let obj = b"mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl a\nf 1/1 2/2 3/3\nf 1/1 2/2 4/3\n".to_vec();
    std::fs::write(
        dir.join("m.mtl"),
        b"newmtl a\nKd 0.5 0.2 0.1\nmap_Kd t.png\n",
    )
    .expect("mtl");
    let png = protocol::dataset::encode_png(&RgbImage::new(4, 4)).expect("png");
    std::fs::write(dir.join("t.png"), &png).expect("png");
    let ply = b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0 255 0 0\n1 0 0 0 255 0\n0 1 0 0 0 255\n3 0 1 2\n".to_vec();
    let urdf = b"<robot name=\"o\"><link name=\"l\"><visual><geometry><mesh filename=\"m.obj\" scale=\"1 1 1\"/></geometry></visual></link></robot>".to_vec();
    std::fs::write(dir.join("m.obj"), &obj).expect("obj");
    vec![
        ("obj", obj),
        ("ply", ply),
        ("glb", minimal_glb()),
        ("urdf", urdf),
        ("png", png),
    ]
}

/// A one-triangle GLB: JSON chunk + binary chunk (3 positions, 3 indices).
fn minimal_glb() -> Vec<u8> {
    let mut bin = Vec::new();
    for p in [[0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
        for c in p {
            bin.extend_from_slice(&c.to_le_bytes());
        }
    }
    for i in [0u16, 1, 2] {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    let json = format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"indices":1}}]}}],"accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}},{{"bufferView":1,"componentType":5123,"count":3,"type":"SCALAR"}}],"bufferViews":[{{"buffer":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":6}}],"buffers":[{{"byteLength":{}}}]}}"#,
        bin.len()
    );
    let mut json = json.into_bytes();
    while json.len() % 4 != 0 {
        json.push(b' ');
    }
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut out = Vec::new();
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    out
}

/// Small limits, so that a mutated size field cannot make a loader allocate much.
fn limits() -> LoadLimits {
    LoadLimits {
        max_file_bytes: 1 << 20,
        max_texture_pixels: 1 << 16,
        max_triangles: 10_000,
    }
}

fn load(dir: &Path, ext: &str, bytes: &[u8]) {
    let path = dir.join(format!("fuzz.{ext}"));
    std::fs::write(&path, bytes).expect("write");
    if ext == "png" {
        let _ = load_texture(&path, &limits());
    } else if let Ok(m) = load_mesh_with_limits(&path, &limits()) {
        // A mesh that loads is a valid mesh within the limits.
        assert!(m.validate().is_ok());
        assert!(m.triangles.len() <= limits().max_triangles);
    }
}

#[test]
fn the_seeds_are_valid() {
    for s in seeds() {
        assert!(messages::decode(&s).is_ok());
    }
    let dir = tempfile::tempdir().expect("tempdir");
    for (ext, bytes) in mesh_seeds(dir.path()) {
        let path = dir.path().join(format!("seed.{ext}"));
        std::fs::write(&path, &bytes).expect("write");
        if ext == "png" {
            assert!(load_texture(&path, &limits()).is_ok());
        } else {
            let m = load_mesh_with_limits(&path, &limits())
                .unwrap_or_else(|e| panic!("{ext} seed: {e}"));
            assert!(!m.triangles.is_empty(), "{ext}");
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(cases()))]

    #[test]
    fn decode_random_bytes(bytes in prop::collection::vec(any::<u8>(), 0..2048)) {
        check_message(&bytes);
    }

    #[test]
    fn decode_mutated_messages(seed in 0usize..16, e in edits()) {
        let seeds = seeds();
        check_message(&mutate(&seeds[seed % seeds.len()], &e));
    }

    #[test]
    fn decode_mutated_wire_pngs(e in edits(), w in 1u32..64, h in 1u32..64) {
        let png = protocol::dataset::encode_png(&RgbImage::new(8, 8)).expect("png");
        let image = WireImage {
            width: w,
            height: h,
            encoding: messages::ImageEncoding::Png,
            data: mutate(&png, &e),
        };
        if let Ok(rgb) = image.to_rgb() {
            prop_assert_eq!(rgb.data.len() as u32, 3 * w * h);
        }
        let _ = image.to_mask();
    }

    #[test]
    fn load_random_files(
        ext in prop::sample::select(vec!["obj", "ply", "glb", "gltf", "urdf", "png"]),
        bytes in prop::collection::vec(any::<u8>(), 0..1024),
    ) {
        let dir = tempfile::tempdir().expect("tempdir");
        load(dir.path(), ext, &bytes);
    }

    #[test]
    fn load_mutated_files(seed in 0usize..5, e in edits()) {
        let dir = tempfile::tempdir().expect("tempdir");
        let seeds = mesh_seeds(dir.path());
        let (ext, bytes) = &seeds[seed % seeds.len()];
        load(dir.path(), ext, &mutate(bytes, &e));
    }
}
