//! The live view of a server and a fleet over real Zenoh on loopback: a `JobObserver` fed
//! from the server's public job records (as `planner_server serve --rerun` does) logs the
//! stages and the archived dataset; the fleet's dataset adds the carved points and the object.
//! Both recordings are read back.
#![cfg(feature = "rerun")]

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use planner_server::live_view::{read_recording, JobObserver, LiveTarget, LiveView};
use planner_server::server::start;

fn has(entities: &BTreeMap<String, BTreeSet<String>>, entity: &str, component: &str) -> bool {
    entities
        .get(entity)
        .is_some_and(|c| c.iter().any(|n| n.contains(component)))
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
        .filter(|(e, c)| {
            e.starts_with(&format!("{robot}/views/"))
                && e.ends_with("/image")
                && c.iter().any(|n| n.contains("EncodedImage:blob"))
        })
        .count();
    assert_eq!(images, results[0].views_captured, "{entities:?}");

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
    assert_eq!(logged, results[0].views_captured);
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
