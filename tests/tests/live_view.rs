//! The live view of a server and a fleet over real Zenoh on loopback: a `JobObserver` fed
//! from the server's public job records (as `planner_server serve --rerun` does) logs the
//! stages and the archived dataset; the fleet's dataset adds the carved points and the object.
//! Both recordings are read back. And the product's binary: `sim_agent demo --rerun FILE.rrd`
//! records its robot's stages over time and its dataset.
#![cfg(feature = "rerun")]

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use planner_server::live_view::{read_recording, EntityRecord, JobObserver, LiveTarget, LiveView};
use planner_server::server::start;

fn has(entities: &BTreeMap<String, EntityRecord>, entity: &str, component: &str) -> bool {
    entities.get(entity).is_some_and(|e| e.has(component))
}

fn open(path: &Path) -> LiveView {
    LiveView::open(&LiveTarget::File(path.to_path_buf()), "osvp-test").expect("live view")
}

#[test]
fn a_served_job_and_its_fleet_dataset_are_recorded() {
    let state = tempfile::tempdir().expect("tempdir");
    let out = tempfile::tempdir().expect("tempdir");
    let endpoint = osvp_tests::free_loopback_endpoint();
    let config = osvp_tests::test_server_config(&endpoint, state.path());
    let view_space = (config.plan.views, config.plan.radius_factor);
    let server = Arc::new(start(config).expect("server starts"));
    let served_rrd = out.path().join("serve.rrd");
    let served = open(&served_rrd);
    let done = Arc::new(AtomicBool::new(false));
    let watcher = {
        let (server, done, view) = (server.clone(), done.clone(), served.clone());
        std::thread::spawn(move || {
            let mut observer = JobObserver::new(view, Some(view_space), true);
            while !done.load(Ordering::Relaxed) {
                observer.observe(&server.jobs());
                std::thread::sleep(Duration::from_millis(100));
            }
            observer.observe(&server.jobs());
        })
    };
    let fleet = osvp_tests::test_fleet_config(&endpoint, 1, &out.path().join("fleet"));
    let results = sim_agent::fleet::run_fleet(&fleet);
    assert_eq!(results[0].error, None);
    done.store(true, Ordering::Relaxed);
    watcher.join().expect("observer thread");
    served.flush();
    drop(served);

    let entities = read_recording(&served_rrd).expect("read back");
    let robot = "/robots/robot0";
    assert!(
        has(&entities, &format!("{robot}/stage"), "TextLog:text"),
        "{entities:?}"
    );
    assert!(
        has(
            &entities,
            &format!("{robot}/stage_index"),
            "Scalars:scalars"
        ),
        "{entities:?}"
    );
    assert!(
        has(&entities, &format!("{robot}/captured"), "Scalars:scalars"),
        "{entities:?}"
    );
    assert!(
        has(
            &entities,
            &format!("{robot}/view_space"),
            "Points3D:positions"
        ),
        "{entities:?}"
    );
    assert!(
        has(&entities, &format!("{robot}/path"), "LineStrips3D:strips"),
        "{entities:?}"
    );
    let images = entities
        .iter()
        .filter(|(e, r)| {
            e.starts_with(&format!("{robot}/views/"))
                && e.ends_with("/image")
                && r.has("EncodedImage:blob")
        })
        .count();
    // The archive's frames: the reference captures, then the plan's.
    assert_eq!(images, results[0].dataset_frames(), "{entities:?}");

    // The fleet's own dataset: captured views with images, carved seed points, the object.
    let fleet_rrd = out.path().join("fleet.rrd");
    let fleet_view = open(&fleet_rrd);
    let logged = fleet_view
        .log_dataset(
            "robot0",
            &out.path().join("fleet").join("robot0"),
            Some(view_space),
        )
        .expect("dataset logged");
    assert_eq!(logged, results[0].dataset_frames());
    fleet_view.flush();
    drop(fleet_view);
    let entities = read_recording(&fleet_rrd).expect("read back");
    assert!(
        has(&entities, &format!("{robot}/carved"), "Points3D:positions"),
        "{entities:?}"
    );
    assert!(
        has(
            &entities,
            &format!("{robot}/object"),
            "Mesh3D:vertex_positions"
        ),
        "{entities:?}"
    );
    assert!(
        has(
            &entities,
            &format!("{robot}/views/0/image"),
            "EncodedImage:blob"
        ),
        "{entities:?}"
    );
    assert!(
        has(
            &entities,
            &format!("{robot}/views/0"),
            "Pinhole:image_from_camera"
        ),
        "{entities:?}"
    );
}

#[test]
fn the_demo_binary_records_its_robot() {
    let out = tempfile::tempdir().expect("tempdir");
    let demo = out.path().join("demo");
    let rrd = out.path().join("demo.rrd");
    let output = Command::new(osvp_tests::workspace_binary("sim_agent"))
        .args(["demo", "--robots", "1", "--objects", "generated"])
        .args(["--test-views", "4", "--out"])
        .arg(&demo)
        .arg("--rerun")
        .arg(&rrd)
        .output()
        .expect("sim_agent runs");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(demo.join("summary.json")).expect("summary.json"))
            .expect("summary");
    let captured = summary["robots"][0]["views_captured"]
        .as_u64()
        .expect("views captured") as usize;
    assert!(captured > 0, "{summary}");
    // The dataset's frames: the reference captures, then the plan's.
    let frames = captured
        + summary["robots"][0]["views_referenced"]
            .as_u64()
            .expect("views referenced") as usize;

    let entities = read_recording(&rrd).expect("read back");
    let robot = "/robots/robot0";
    for (entity, component) in [
        ("view_space", "Points3D:positions"),
        ("path", "LineStrips3D:strips"),
        ("carved", "Points3D:positions"),
        ("object", "Mesh3D:triangle_indices"),
        ("stage", "TextLog:text"),
        ("stage_index", "Scalars:scalars"),
        ("captured", "Scalars:scalars"),
    ] {
        assert!(
            has(&entities, &format!("{robot}/{entity}"), component),
            "{entity}: {entities:?}"
        );
    }
    let views = |component: &str, image: bool| {
        entities
            .iter()
            .filter(|(e, r)| {
                e.strip_prefix(&format!("{robot}/views/"))
                    .is_some_and(|rest| rest.ends_with("/image") == image && r.has(component))
            })
            .count()
    };
    assert_eq!(views("Pinhole:image_from_camera", false), frames);
    assert_eq!(views("Transform3D:translation", false), frames);
    assert_eq!(views("EncodedImage:blob", true), frames);

    // The stage over time: the server's stages (watched) and the agent's phases, up to done.
    let stage = &entities[&format!("{robot}/stage")];
    assert_eq!(stage.times.len(), stage.texts.len(), "{stage:?}");
    assert!(stage.texts.len() >= 3, "{stage:?}");
    assert!(stage.times.first() < stage.times.last(), "{stage:?}");
    assert!(
        stage.texts.iter().any(|t| t.contains(": done")),
        "{stage:?}"
    );
    assert!(
        stage
            .texts
            .iter()
            .any(|t| t.contains(&format!("({captured}/"))),
        "{stage:?}"
    );
}
