//! `planner_server plan --rerun FILE.rrd`: the recording, read back, holds the plan's view
//! space, a pinhole camera per selected view, the path, the proxy mesh and the stage.
#![cfg(feature = "rerun")]

use std::process::Command;

#[test]
fn plan_writes_a_recording_of_the_plan() {
    let dir = tempfile::tempdir().expect("temp dir");
    let mesh = dir.path().join("blob.obj");
    protocol::mesh_io::write_obj(&protocol::shapes::textured_blob(1.0), &mesh).expect("mesh");
    let rrd = dir.path().join("plan.rrd");
    let out = dir.path().join("plan.json");
    let output = Command::new(env!("CARGO_BIN_EXE_planner_server"))
        .args(["plan", "--mesh"])
        .arg(&mesh)
        .args([
            "--views",
            "40",
            "--samples",
            "20000",
            "--grid",
            "24",
            "--out",
        ])
        .arg(&out)
        .arg("--rerun")
        .arg(&rrd)
        .output()
        .expect("planner_server runs");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let plan: planner_server::plan::Plan =
        serde_json::from_slice(&std::fs::read(&out).expect("plan.json")).expect("plan");
    let entities = planner_server::live_view::read_recording(&rrd).expect("read back");
    let has =
        |entity: &str, component: &str| entities.get(entity).is_some_and(|e| e.has(component));
    assert!(
        has("/robots/blob/view_space", "Points3D:positions"),
        "{entities:?}"
    );
    assert!(
        has("/robots/blob/path", "LineStrips3D:strips"),
        "{entities:?}"
    );
    assert!(
        has("/robots/blob/proxy", "Mesh3D:triangle_indices"),
        "{entities:?}"
    );
    assert!(has("/robots/blob/stage", "TextLog:text"), "{entities:?}");
    let stage = &entities["/robots/blob/stage"];
    assert_eq!(stage.texts, [format!("{}: planned", plan.planner)]);
    assert_eq!(stage.times.len(), 1, "{stage:?}");
    let cameras: Vec<&String> = entities
        .iter()
        .filter(|(e, r)| e.starts_with("/robots/blob/views/") && r.has("Pinhole:"))
        .map(|(e, _)| e)
        .collect();
    assert_eq!(cameras.len(), plan.selected.len(), "{cameras:?}");
    for i in &plan.selected {
        let view = format!("/robots/blob/views/{i}");
        assert!(has(&view, "Pinhole:image_from_camera"), "{view}");
        assert!(has(&view, "Transform3D:translation"), "{view}");
    }
}

#[test]
fn both_live_view_flags_at_once_are_refused() {
    let output = Command::new(env!("CARGO_BIN_EXE_planner_server"))
        .args([
            "plan", "--mesh", "x.obj", "--out", "p.json", "--rerun", "a.rrd",
        ])
        .args(["--rerun-connect", "127.0.0.1:9876"])
        .output()
        .expect("planner_server runs");
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("cannot be used with"));
}
