//! One party of the fleet as its own process, for the multi-process end-to-end tests (which
//! SIGKILL it): `server`, `worker`, `robot`, a bare router `relay` (a partition's link), or the
//! exec worker's stand-in model `canonical-model`, with the tests' bounded configurations. Each
//! role runs the same library code as the product binaries.

use std::path::PathBuf;
use std::time::Duration;

use zenoh::Wait;

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .cloned()
}

fn required(args: &[String], name: &str) -> Result<String, String> {
    arg(args, name).ok_or_else(|| format!("missing {name}"))
}

fn run(args: &[String]) -> Result<(), String> {
    let role = args
        .first()
        .ok_or("usage: osvp_node server|worker|robot ...")?;
    match role.as_str() {
        "server" => {
            // Optional: --server-id (default the tests' `s1`), --connect (other routers, comma
            // separated), --resume-grace-ms, --robot-loss-ms, --finished-grace-ms, --records-ms,
            // --views (candidate views: a server with other planning settings).
            let endpoint = required(args, "--listen")?;
            let state = PathBuf::from(required(args, "--state-dir")?);
            let mut config = osvp_tests::test_server_config(&endpoint, &state);
            if let Some(ms) = arg(args, "--resume-grace-ms") {
                config.resume_grace_ms = ms.parse().map_err(|e| format!("{e}"))?;
            }
            if let Some(ms) = arg(args, "--robot-loss-ms") {
                config.robot_loss_ms = ms.parse().map_err(|e| format!("{e}"))?;
            }
            if let Some(ms) = arg(args, "--finished-grace-ms") {
                config.retention.finished_grace_ms = ms.parse().map_err(|e| format!("{e}"))?;
            }
            if let Some(ms) = arg(args, "--records-ms") {
                config.retention.records_ms = ms.parse().map_err(|e| format!("{e}"))?;
                config.retention.compact_after_jobs = 1;
            }
            if let Some(id) = arg(args, "--server-id") {
                config.server_id = Some(id);
            }
            if let Some(connect) = arg(args, "--connect") {
                config.connect = connect.split(',').map(str::to_string).collect();
            }
            if let Some(views) = arg(args, "--views") {
                config.plan.views = views.parse().map_err(|e| format!("{e}"))?;
            }
            let _server = planner_server::server::start(config).map_err(|e| e.to_string())?;
            eprintln!("server up on {endpoint}");
            loop {
                std::thread::sleep(Duration::from_secs(3600));
            }
        }
        "relay" => {
            // A bare Zenoh router between other routers: killing it partitions them, starting
            // it again heals the partition.
            let listen = required(args, "--listen")?;
            let connect: Vec<String> = arg(args, "--connect")
                .map(|c| c.split(',').map(str::to_string).collect())
                .unwrap_or_default();
            let mut config = zenoh::Config::default();
            let set = |c: &mut zenoh::Config, k: &str, v: String| {
                c.insert_json5(k, &v).map_err(|e| format!("{k}: {e}"))
            };
            set(&mut config, "mode", "\"router\"".into())?;
            set(
                &mut config,
                "listen/endpoints",
                serde_json::json!([listen]).to_string(),
            )?;
            set(
                &mut config,
                "connect/endpoints",
                serde_json::json!(connect).to_string(),
            )?;
            set(&mut config, "scouting/multicast/enabled", "false".into())?;
            set(&mut config, "scouting/gossip/enabled", "false".into())?;
            let _session = zenoh::open(config).wait().map_err(|e| e.to_string())?;
            eprintln!("relay up on {listen}");
            loop {
                std::thread::sleep(Duration::from_secs(3600));
            }
        }
        "worker" => {
            let endpoints = required(args, "--connect")?;
            let mut config = sim_agent::diffusion_worker::WorkerConfig::new(
                endpoints.split(',').map(str::to_string).collect(),
                &required(args, "--id")?,
                PathBuf::from(required(args, "--world")?),
            );
            if let Some(ms) = arg(args, "--delay-ms") {
                config.delay = Duration::from_millis(ms.parse().map_err(|e| format!("{e}"))?);
            }
            let _worker =
                sim_agent::diffusion_worker::start_worker(config).map_err(|e| e.to_string())?;
            eprintln!("worker up");
            loop {
                std::thread::sleep(Duration::from_secs(3600));
            }
        }
        "canonical-model" => {
            // A stand-in image-to-3D model for the exec worker: the robot's true object from
            // the simulated world, returned as a model would (unit radius at the origin, a
            // random yaw, y up for every other job), seeded by the job id.
            let world = PathBuf::from(required(args, "--world")?);
            let input = PathBuf::from(std::env::var("OSVP_INPUT").map_err(|e| e.to_string())?);
            let output = PathBuf::from(std::env::var("OSVP_OUTPUT").map_err(|e| e.to_string())?);
            let request: serde_json::Value = serde_json::from_slice(
                &std::fs::read(input.join("request.json")).map_err(|e| e.to_string())?,
            )
            .map_err(|e| e.to_string())?;
            let robot = request["robot"]
                .as_str()
                .ok_or("request.json without robot")?;
            let job = request["job"].as_str().ok_or("request.json without job")?;
            println!("progress 0.2");
            let mesh = protocol::mesh_io::load_mesh(&world.join(robot).join("object.obj"))
                .map_err(|e| e.to_string())?;
            let model = osvp_tests::canonical_pose(&mesh, job);
            println!("progress 0.8");
            protocol::mesh_io::write_obj(&model, &output.join("mesh.obj"))
                .map_err(|e| e.to_string())?;
            println!("progress 1.0");
            Ok(())
        }
        "robot" => {
            let endpoint = required(args, "--connect")?;
            let out = PathBuf::from(required(args, "--out")?);
            let robot = required(args, "--robot")?;
            // Several endpoints (comma-separated): the routers of a multi-server site.
            let summary = osvp_tests::run_generated_robot(&endpoint, &robot, &out);
            eprintln!("{robot}: {} {:?}", summary.state, summary.error);
            if summary.error.is_some() {
                return Err(format!("{robot} failed"));
            }
            Ok(())
        }
        other => Err(format!("unknown role {other}")),
    }
}

fn main() -> std::process::ExitCode {
    // Warnings and errors go to the node's log (RUST_LOG for more). The highs crate's
    // "Highs_run" warning only says that a solve stopped at a limit, which the planner reports
    // itself (a gap and a warning of its own), as in the product binaries.
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,highs=error")),
        )
        .with_writer(std::io::stderr)
        .init();
    let args: Vec<String> = std::env::args().skip(1).collect();
    match run(&args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
