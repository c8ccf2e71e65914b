//! The worker messages' wire layout is frozen: golden files (`tests/data/worker/*.bin`) hold
//! one encoding of each worker message; the current encoder must produce exactly those bytes
//! and decode them back, and the documented examples (`protocol::messages::worker_wire`) are
//! checked byte by byte. A change of the layout fails here — bump the protocol version,
//! update the document, and regenerate the files with `OSVP_BLESS=1`.

use std::path::PathBuf;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use protocol::image::{Mask, RgbImage};
use protocol::messages::{
    decode, encode, worker_wire, ErrorKind, Message, PosedCapture, WireImage, WirePose,
};
use protocol::{Distortion, Intrinsics};

fn golden() -> Vec<(&'static str, Message)> {
    let mut image = RgbImage::new(2, 2);
    image.data = vec![10, 20, 30, 40, 50, 60, 70, 80, 90, 100, 110, 120];
    let mut mask = Mask::new(2, 2);
    mask.data = vec![0, 255, 255, 0];
    let capture = PosedCapture {
        intrinsics: Intrinsics {
            width: 2,
            height: 2,
            fx: 2.5,
            fy: 2.5,
            cx: 1.0,
            cy: 1.0,
            distortion: Distortion {
                k1: -0.25,
                k2: 0.125,
                p1: 0.001,
                p2: -0.002,
                k3: 0.0,
            },
        },
        world_from_camera: WirePose::from(&Isometry3::from_parts(
            Translation3::new(0.5, -0.25, 0.75),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
        )),
        image: WireImage::rgb(&image),
        mask: Some(WireImage::mask(&mask)),
    };
    vec![
        (
            "proxy_request",
            Message::ProxyRequest {
                job: "job-000001.s1".into(),
                robot: "robot0".into(),
                center: [0.5, 0.0, 0.08],
                size: 0.08,
                references: vec![capture],
            },
        ),
        (
            "proxy_progress",
            Message::ProxyProgress {
                job: "job-000001.s1".into(),
                progress: 0.35,
                note: "running".into(),
            },
        ),
        (
            "proxy_reply",
            Message::ProxyReply {
                job: "job-000001.s1".into(),
                positions: vec![
                    [0.5, 0.0, 0.0],
                    [0.6, 0.0, 0.0],
                    [0.5, 0.1, 0.0],
                    [0.5, 0.0, 0.1],
                ],
                triangles: vec![[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]],
                colors: vec![
                    [1.0, 0.0, 0.0],
                    [0.0, 1.0, 0.0],
                    [0.0, 0.0, 1.0],
                    [0.5, 0.5, 0.5],
                ],
                iou: Some(0.93),
            },
        ),
        (
            "proxy_error",
            Message::Error {
                job: Some("job-000001.s1".into()),
                kind: ErrorKind::Proxy,
                message: "the command failed (exit status: 1)".into(),
            },
        ),
        (
            "proxy_cancel",
            Message::ProxyCancel {
                job: "job-000001.s1".into(),
                reason: "robot0's liveliness token disappeared".into(),
            },
        ),
        (
            "worker_info",
            Message::WorkerInfo {
                worker: "gpu0".into(),
                slots: 2,
                backend: "exec".into(),
            },
        ),
    ]
}

fn data_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/worker")
}

#[test]
fn the_golden_files_are_what_the_encoder_writes_and_reads() {
    let bless = std::env::var_os("OSVP_BLESS").is_some();
    for (name, message) in golden() {
        let path = data_dir().join(format!("{name}.bin"));
        let bytes = encode(&message).expect("encodes");
        if bless {
            std::fs::create_dir_all(data_dir()).expect("data dir");
            std::fs::write(&path, &bytes).expect("written");
        }
        let file = std::fs::read(&path)
            .unwrap_or_else(|e| panic!("{}: {e} (OSVP_BLESS=1 writes it)", path.display()));
        assert_eq!(bytes, file, "{name}: the wire layout changed");
        assert_eq!(decode(&file).expect("decodes"), message, "{name}");
    }
}

#[test]
fn the_documented_examples_are_exact() {
    let cases: Vec<(Message, &str)> = vec![
        (
            Message::ProxyProgress {
                job: "j1".into(),
                progress: 0.35,
                note: "running".into(),
            },
            "04 10 02 6a 31 33 33 b3 3e 07 72 75 6e 6e 69 6e 67",
        ),
        (
            Message::WorkerInfo {
                worker: "w1".into(),
                slots: 2,
                backend: "exec".into(),
            },
            "04 12 02 77 31 02 04 65 78 65 63",
        ),
        (
            Message::Error {
                job: Some("j1".into()),
                kind: ErrorKind::Proxy,
                message: "oom".into(),
            },
            "04 09 01 02 6a 31 05 03 6f 6f 6d",
        ),
        (
            Message::ProxyCancel {
                job: "j1".into(),
                reason: "timeout".into(),
            },
            "04 11 02 6a 31 07 74 69 6d 65 6f 75 74",
        ),
    ];
    for (message, hex) in cases {
        let expected: Vec<u8> = hex
            .split_whitespace()
            .map(|b| u8::from_str_radix(b, 16).expect("hex"))
            .collect();
        assert_eq!(encode(&message).expect("encodes"), expected, "{message:?}");
    }
    // The reply example: header, positions, one varint triangle, colours, the IoU.
    let reply = Message::ProxyReply {
        job: "j1".into(),
        positions: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
        triangles: vec![[0, 1, 2]],
        colors: vec![[0.5; 3]; 3],
        iou: Some(1.0),
    };
    let mut expected = vec![0x04, 0x0f, 0x02, 0x6a, 0x31, 0x03];
    for p in [[0.0f32; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
        p.iter().for_each(|v| expected.extend(v.to_le_bytes()));
    }
    expected.extend([0x01, 0x00, 0x01, 0x02, 0x03]);
    for _ in 0..9 {
        expected.extend(0.5f32.to_le_bytes());
    }
    expected.extend([0x01, 0x00, 0x00, 0x80, 0x3f]);
    assert_eq!(encode(&reply).expect("encodes"), expected);
    // The variant indices the document names.
    let index = |m: &Message| encode(m).expect("encodes")[1];
    for (name, message) in golden() {
        let want = match name {
            "proxy_request" => worker_wire::PROXY_REQUEST,
            "proxy_progress" => worker_wire::PROXY_PROGRESS,
            "proxy_reply" => worker_wire::PROXY_REPLY,
            "proxy_error" => worker_wire::ERROR,
            "proxy_cancel" => worker_wire::PROXY_CANCEL,
            _ => worker_wire::WORKER_INFO,
        };
        assert_eq!(u32::from(index(&message)), want, "{name}");
    }
}
