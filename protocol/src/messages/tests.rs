//! Round trips, framing and version checks of the wire messages.

use super::*;
use rand::{Rng, SeedableRng};

fn capture() -> PosedCapture {
    let intr = Intrinsics::default().scaled_to(4, 3);
    PosedCapture {
        intrinsics: intr,
        world_from_camera: WirePose::from(&Isometry3::translation(0.1, 0.2, 0.3)),
        image: WireImage::rgb(&RgbImage::new(4, 3)),
        mask: Some(WireImage::mask(&Mask::new(4, 3))),
    }
}

fn samples() -> Vec<Message> {
    vec![
        Message::Hello {
            robot: "r1".into(),
            protocol_version: PROTOCOL_VERSION,
            description: RobotDescription {
                arm: "ur5".into(),
                dof: 6,
                world_from_base: WirePose::from(&Isometry3::identity()),
                intrinsics: Intrinsics::default(),
            },
            resume_job: None,
        },
        Message::CarvingCapture {
            job: "j1".into(),
            captures: vec![capture(), capture()],
        },
        Message::Reachability {
            job: "j1".into(),
            reachable: vec![true, false, true],
            reference_views: vec![2],
            captures: vec![capture()],
        },
        Message::Error {
            job: None,
            kind: ErrorKind::BadMessage,
            message: "x".into(),
        },
        Message::ProxyReply {
            job: "j1".into(),
            positions: vec![[0.0; 3]; 3],
            triangles: vec![[0, 1, 2]],
            colors: vec![[0.5; 3]; 3],
            iou: Some(0.93),
        },
        Message::ProxyProgress {
            job: "j1".into(),
            progress: 0.35,
            note: "running".into(),
        },
        Message::ProxyCancel {
            job: "j1".into(),
            reason: "cancelled".into(),
        },
        Message::WorkerInfo {
            worker: "w1".into(),
            slots: 2,
            backend: "exec".into(),
        },
        Message::ProxyRequest {
            job: "j1".into(),
            robot: "r1".into(),
            center: [0.5, 0.0, 0.1],
            size: 0.08,
            references: vec![capture()],
        },
        Message::JobStatus {
            job: "j1".into(),
            stage: JobStage::Executing,
            received: vec![0, 1, 3],
        },
    ]
}

#[test]
fn proxy_mesh_survives_the_wire_with_baked_colours() {
    let mesh = crate::Mesh {
        positions: vec![
            nalgebra::Point3::new(0.0, 0.0, 0.0),
            nalgebra::Point3::new(1.0, 0.0, 0.0),
            nalgebra::Point3::new(0.0, 1.0, 0.0),
            nalgebra::Point3::new(0.0, 0.0, 1.0),
        ],
        triangles: vec![[0, 2, 1], [0, 1, 3]],
        vertex_colors: vec![[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.5; 3]],
        ..crate::Mesh::default()
    };
    let bytes = encode(&proxy_reply("j1", &mesh, None)).expect("encodes");
    let Message::ProxyReply {
        positions,
        triangles,
        colors,
        ..
    } = decode(&bytes).expect("decodes")
    else {
        panic!("not a proxy reply");
    };
    let back = proxy_mesh(&positions, &triangles, &colors);
    assert_eq!(back.positions, mesh.positions);
    assert_eq!(back.triangles, mesh.triangles);
    assert_eq!(back.vertex_colors, mesh.vertex_colors);
}

#[test]
fn a_png_larger_than_declared_is_refused_before_decoding() {
    let big = crate::dataset::encode_png(&RgbImage::new(64, 64)).expect("png");
    let image = WireImage {
        width: 4,
        height: 4,
        encoding: ImageEncoding::Png,
        data: big,
    };
    let err = image.to_rgb().expect_err("refused");
    assert!(err.contains("PNG"), "{err}");
}

#[test]
fn round_trip() {
    for m in samples() {
        let bytes = encode(&m).expect("encodes");
        assert_eq!(decode(&bytes).expect("decodes"), m);
    }
}

#[test]
fn trailing_truncated_wrong_version_and_invalid_are_rejected() {
    let m = &samples()[1];
    let bytes = encode(m).expect("encodes");
    let mut trailing = bytes.clone();
    trailing.push(0);
    assert_eq!(decode(&trailing), Err(WireError::TrailingBytes(1)));
    for cut in [0, 1, bytes.len() / 2, bytes.len() - 1] {
        assert!(
            matches!(decode(&bytes[..cut]), Err(WireError::Malformed(_))),
            "cut {cut}"
        );
    }
    let other = postcard::to_stdvec(&(PROTOCOL_VERSION + 1, m)).expect("encodes");
    assert_eq!(
        decode(&other),
        Err(WireError::Version {
            got: PROTOCOL_VERSION + 1
        })
    );
    assert!(matches!(
        decode(&vec![0u8; MAX_MESSAGE_BYTES + 1]),
        Err(WireError::TooLarge(_))
    ));
    // Structurally valid but inconsistent: a non-unit quaternion and a bad id.
    let mut c = capture();
    c.world_from_camera.rotation = [0.0, 0.0, 0.0, 2.0];
    let bad = Message::CarvingCapture {
        job: "j1".into(),
        captures: vec![c],
    };
    let bytes = postcard::to_stdvec(&(PROTOCOL_VERSION, &bad)).expect("encodes");
    assert!(matches!(decode(&bytes), Err(WireError::Invalid(_))));
    let bad = Message::Cancel {
        job: "a/b".into(),
        reason: String::new(),
    };
    let bytes = postcard::to_stdvec(&(PROTOCOL_VERSION, &bad)).expect("encodes");
    assert!(matches!(decode(&bytes), Err(WireError::Invalid(_))));
}

#[test]
fn random_bytes_never_panic() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let valid = encode(&samples()[2]).expect("encodes");
    for _ in 0..5000 {
        let mut bytes = valid.clone();
        let flips = rng.random_range(1..6);
        for _ in 0..flips {
            let i = rng.random_range(0..bytes.len());
            bytes[i] = rng.random();
        }
        let _ = decode(&bytes);
        let len = rng.random_range(0..64);
        let noise: Vec<u8> = (0..len).map(|_| rng.random()).collect();
        let _ = decode(&noise);
    }
}

#[test]
fn wire_images_decode_and_check_sizes() {
    let mut img = RgbImage::new(3, 2);
    img.data[0] = 200;
    let png = WireImage {
        width: 3,
        height: 2,
        encoding: ImageEncoding::Png,
        data: crate::dataset::encode_png(&img).expect("png"),
    };
    assert_eq!(png.to_rgb().expect("decodes"), img);
    let short = WireImage {
        width: 3,
        height: 2,
        encoding: ImageEncoding::Rgb8,
        data: vec![0; 5],
    };
    assert!(short.to_rgb().is_err());
    let huge = WireImage {
        width: u32::MAX,
        height: u32::MAX,
        encoding: ImageEncoding::Png,
        data: vec![],
    };
    assert!(huge.to_rgb().is_err());
}
