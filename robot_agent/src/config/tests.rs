//! Tests of `robot.toml` parsing and loading (the shipped examples included).

use super::*;

fn example(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../config")
        .join(name)
}

#[test]
fn the_example_configs_parse_and_build() {
    let sim = RobotConfig::load(&example("robot-sim.toml")).expect("robot-sim.toml");
    assert_eq!(sim.config.driver, DriverKind::Sim);
    assert_eq!(sim.arm.chain.name, "ur5e");
    assert!(!sim.cell.fixtures.is_empty());
    let ros = RobotConfig::load(&example("robot-ros2-ur5e.toml")).expect("robot-ros2");
    assert_eq!(ros.config.driver, DriverKind::Ros2);
    let r = ros.config.ros2.as_ref().expect("[ros2]");
    assert_eq!(
        r.controller,
        "/scaled_joint_trajectory_controller/follow_joint_trajectory"
    );
    assert_eq!(r.joint_names.len(), 6);
    assert!(!ros.intrinsics.distortion.is_zero());
    // Relative paths are the file's folder's.
    let ca = ros.config.server.tls_root_ca.as_ref().expect("a CA");
    assert!(ca.starts_with(example("")), "{}", ca.display());
}

#[test]
fn bad_configs_are_clear_errors() {
    let path = example("robot-sim.toml");
    let text = std::fs::read_to_string(&path).expect("reads");
    let base = path.parent().expect("folder");
    let typo = text.replacen("reply_timeout_s", "reply_timeout", 1);
    let err = RobotConfig::parse(&typo, &path).expect_err("unknown key");
    assert!(err.to_string().contains("reply_timeout"), "{err}");
    for (from, to, needle) in [
        ("robot = \"cell-a\"", "robot = \"cell/a\"", "robot"),
        ("driver = \"sim\"", "driver = \"ros2\"", "driver = \"ros2\""),
        ("fx = 610.4", "fx = -1.0", "camera"),
        (
            "object_radius = 0.1",
            "object_radius = 0.0",
            "object_radius",
        ),
    ] {
        assert!(text.contains(from), "the example has {from}");
        let config = RobotConfig::parse(&text.replacen(from, to, 1), &path).expect(to);
        let err = config.build(base).expect_err(to);
        assert!(err.to_string().contains(needle), "{to}: {err}");
    }
    let ros_path = example("robot-ros2-ur5e.toml");
    let ros = std::fs::read_to_string(&ros_path).expect("reads");
    let short = ros.replacen(", \"wrist_3_joint\"", "", 1);
    let config = RobotConfig::parse(&short, &ros_path).expect("parses");
    let err = config.build(base).expect_err("5 names");
    assert!(err.to_string().contains("joint_names"), "{err}");
    let distro = ros.replacen("distribution = \"humble\"", "distribution = \"iron\"", 1);
    let err = RobotConfig::parse(&distro, &ros_path).expect_err("iron");
    assert!(err.to_string().contains("iron"), "{err}");
}

/// The smallest valid file: every table but the required ones left out.
const MINIMAL: &str = r#"
robot = "r1"
driver = "sim"
[arm]
model = { kind = "ur", model = "ur5" }
world_from_base = { xyz = [0.0, 0.0, 0.0], rpy = [0.0, 0.0, 0.0] }
flange_from_camera = { xyz = [0.0, 0.0, 0.05], rpy = [0.0, 0.0, 0.0] }
camera_radius = 0.04
[camera]
width = 64
height = 48
fx = 60.0
fy = 60.0
cx = 32.0
cy = 24.0
"#;

#[test]
fn masks_default_to_auto_beside_the_config_and_the_examples_show_the_defaults() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("robot.toml");
    let loaded = RobotConfig::parse(MINIMAL, &path)
        .expect("parses")
        .build(dir.path())
        .expect("builds");
    let masks = &loaded.config.masks;
    assert_eq!(masks.source, MaskSource::Auto);
    assert_eq!(masks.dir, dir.path().join("backgrounds"));
    assert_eq!(masks.segmentation, SegmentationConfig::default());
    assert!(loaded.config.sim.as_ref().expect("[sim] defaults").masks);
    assert_eq!(
        loaded.agent_config(StopSignal::default()).segmentation,
        SegmentationConfig::default()
    );
    // The examples write every key at its default (source and dir aside).
    let sim = RobotConfig::load(&example("robot-sim.toml")).expect("robot-sim.toml");
    assert_eq!(sim.config.masks.source, MaskSource::Auto);
    assert_eq!(sim.config.masks.dir, example("").join("backgrounds"));
    assert_eq!(sim.config.masks.segmentation, SegmentationConfig::default());
    let ros = RobotConfig::load(&example("robot-ros2-ur5e.toml")).expect("robot-ros2");
    assert_eq!(ros.config.masks.source, MaskSource::Backgrounds);
    assert_eq!(ros.config.masks.segmentation, SegmentationConfig::default());
    assert!(ros.config.masks.dir.starts_with(example("")));
    // That example requires a calibration nobody took: a start error naming the command.
    let err = ros.backgrounds().expect_err("no calibration");
    assert!(err.to_string().contains("calibrate-background"), "{err}");
}

#[test]
fn masks_paths_resolve_like_the_others_and_bad_keys_are_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("robot.toml");
    let with = |extra: &str| format!("{MINIMAL}{extra}");
    let build = |text: &str| RobotConfig::parse(text, &path).and_then(|c| c.build(dir.path()));
    let relative = build(&with(
        "[masks]\nsource = \"robot\"\ndir = \"calib/a\"\n[masks.segmentation]\nmin_threshold = 30.0\n",
    ))
    .expect("builds");
    assert_eq!(relative.config.masks.source, MaskSource::Robot);
    assert_eq!(relative.config.masks.dir, dir.path().join("calib/a"));
    let seg = &relative.config.masks.segmentation;
    assert_eq!(seg.min_threshold, 30.0);
    assert_eq!(seg.noise_factor, SegmentationConfig::default().noise_factor);
    let absolute = build(&with("[masks]\ndir = \"/srv/osvp/bg\"\n")).expect("builds");
    assert_eq!(absolute.config.masks.dir, Path::new("/srv/osvp/bg"));
    let no_masks = build(&with("[sim]\nmasks = false\n")).expect("builds");
    assert!(!no_masks.config.sim.as_ref().expect("[sim]").masks);
    for (extra, needle) in [
        ("[masks]\nsorce = \"robot\"\n", "sorce"),
        ("[masks]\nsource = \"sometimes\"\n", "sometimes"),
        ("[masks.segmentation]\nnoise = 1.0\n", "noise"),
        ("[sim]\nmask = false\n", "mask"),
        (
            "[masks.segmentation]\nmax_pose_offset = 0.0\n",
            "max_pose_offset",
        ),
        (
            "[masks.segmentation]\nkeep_fraction = 2.0\n",
            "keep_fraction",
        ),
        (
            "[masks.segmentation]\nnoise_factor = -1.0\n",
            "noise_factor",
        ),
    ] {
        let err = build(&with(extra)).expect_err(extra);
        assert!(err.to_string().contains(needle), "{extra}: {err}");
    }
}

#[test]
fn the_calibration_folder_is_read_as_the_source_says() {
    use crate::segmentation::BackgroundView;
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("robot.toml");
    let load = |source: &str| {
        RobotConfig::parse(&format!("{MINIMAL}[masks]\nsource = \"{source}\"\n"), &path)
            .and_then(|c| c.build(dir.path()))
            .expect("builds")
    };
    // No folder: auto and robot go without, backgrounds refuses to start.
    assert!(load("auto").backgrounds().expect("auto").is_none());
    assert!(load("robot").backgrounds().expect("robot").is_none());
    let err = load("backgrounds").backgrounds().expect_err("missing");
    assert!(err.to_string().contains("calibrate-background"), "{err}");
    // A folder of the wrong image size never matches a capture: an error.
    let view = |w, h| BackgroundView {
        world_from_camera: nalgebra::Isometry3::identity(),
        image: protocol::RgbImage::new(w, h),
        noise_sigma: [1.0; 3],
    };
    let folder = dir.path().join("backgrounds");
    Backgrounds {
        views: vec![view(32, 24)],
    }
    .save(&folder)
    .expect("writes");
    for source in ["auto", "backgrounds"] {
        let err = load(source).backgrounds().expect_err("wrong size");
        assert!(err.to_string().contains("64×48"), "{err}");
    }
    Backgrounds {
        views: vec![view(64, 48), view(64, 48)],
    }
    .save(&folder)
    .expect("writes");
    for source in ["auto", "backgrounds"] {
        let b = load(source).backgrounds().expect("reads").expect("some");
        assert_eq!(b.views.len(), 2);
    }
    assert!(load("robot").backgrounds().expect("robot").is_none());
    // A broken index is an error with auto too (the folder is there).
    std::fs::write(folder.join(crate::segmentation::INDEX), b"{").expect("write");
    assert!(load("auto").backgrounds().is_err());
    // An earlier, larger calibration's views go when a smaller one is saved.
    Backgrounds {
        views: vec![view(64, 48)],
    }
    .save(&folder)
    .expect("writes");
    assert!(folder.join("view_000.png").is_file());
    assert!(!folder.join("view_001.png").exists());
}

#[test]
fn the_password_comes_from_the_file_never_the_config() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("pw");
    std::fs::write(&file, "s3cret\nignored\n").expect("write");
    let server = ServerConfig {
        password_file: Some(file),
        ..ServerConfig::default()
    };
    // The variable is not set in the test process (it would win).
    if std::env::var(PASSWORD_ENV).is_err() {
        assert_eq!(
            server.credentials("r1").expect("reads"),
            Some(("r1".to_string(), "s3cret".to_string()))
        );
        assert_eq!(ServerConfig::default().credentials("r1").expect("ok"), None);
    }
    let missing = ServerConfig {
        password_file: Some(dir.path().join("absent")),
        ..ServerConfig::default()
    };
    if std::env::var(PASSWORD_ENV).is_err() {
        assert!(missing.credentials("r1").is_err());
    }
}
