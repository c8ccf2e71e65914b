//! `robot_agent`: one arm's agent as a program, configured by a `robot.toml`
//! ([`robot_agent::config`]).
//!
//! - `robot_agent run --config robot.toml [--connect EP,..]` runs jobs until stopped: the
//!   first Ctrl-C / SIGTERM lets the step in progress finish and ends the job (the session's
//!   liveliness token goes, so the server cancels or re-queues it), the second also cancels the
//!   motion in flight.
//! - `robot_agent check --config robot.toml [--object X,Y,Z] [--size R] [--views N]` checks a
//!   config without a server: the arm and its FK at home, the cell's collision model, the
//!   camera, the driver's keys, and which views of a view space around the object the arm
//!   reaches.
//! - `robot_agent calibrate-background --config robot.toml [--out DIR] [--view-space ..]` takes
//!   the empty-cell images that captures without a mask are segmented against (`[masks]`): at
//!   the carving poses the server will ask for, and with `--view-space` at the candidate views
//!   of a view space around a nominal object. The object must be out of the cell (the sim
//!   driver takes it out).
//!
//! The program lives in the `sim_agent` package because `driver = "sim"` needs the simulator;
//! `driver = "ros2"` uses only `robot_agent`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use nalgebra::{Isometry3, Point3};
use protocol::carving;
use protocol::view_space::ViewSpace;
use robot_agent::agent::{client_config, open_client_with, run_job};
use robot_agent::collision::{CollisionChecker, Environment, FixtureShape, SafetyVolume};
use robot_agent::config::{DriverKind, LoadedRobot, MaskSource, RobotConfig};
use robot_agent::motion::MotionConfig;
use robot_agent::reachability::reachability;
use robot_agent::ros2::Ros2Arm;
use robot_agent::segmentation::{self, CalibrationStep};
use robot_agent::{Robot, StopSignal};
use zenoh::Wait;

#[derive(Parser)]
#[command(name = "robot_agent", version, about = "One arm's osvp agent")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the agent until stopped (Ctrl-C / SIGTERM) or `agent.jobs` jobs are done.
    Run(RunArgs),
    /// Check a config without a server: arm, FK at home, cell, camera, reachability.
    Check(CheckArgs),
    /// Take the empty-cell images captures are segmented against (`[masks]`), at the carving
    /// poses (and with `--view-space` the view-space candidates); the object must be out of
    /// the cell (the sim driver takes it out).
    CalibrateBackground(CalibrateArgs),
}

/// The connection flags (kept to these so that a shared connection group can replace them).
#[derive(Args)]
struct ConnectArgs {
    /// Server endpoints, replacing the config's `server.connect` (comma lists and repeats).
    #[arg(long, value_delimiter = ',')]
    connect: Vec<String>,
}

#[derive(Args)]
struct RunArgs {
    /// The robot.toml.
    #[arg(long)]
    config: PathBuf,
    #[command(flatten)]
    connect: ConnectArgs,
}

#[derive(Args)]
struct CheckArgs {
    /// The robot.toml.
    #[arg(long)]
    config: PathBuf,
    #[command(flatten)]
    space: ViewSpaceArgs,
}

/// A view space around a nominal object (`check`, `calibrate-background --view-space`).
#[derive(Args)]
struct ViewSpaceArgs {
    /// Object centre in the world (m; default: the sim object's, else 0.5, 0, 0.1).
    #[arg(long, value_delimiter = ',')]
    object: Option<Vec<f64>>,
    /// Object radius (m; default: the sim object's, else 0.1).
    #[arg(long)]
    size: Option<f64>,
    /// Views in the view space (the server's `plan.views`).
    #[arg(long, default_value_t = 144)]
    views: usize,
    /// View sphere radius as a multiple of the object radius (the server's
    /// `plan.radius_factor`).
    #[arg(long, default_value_t = 3.0)]
    radius_factor: f64,
}

/// The carving poses depend on the server's settings: these flags must equal the `[server]`
/// table of the server's config (their defaults are the server's defaults).
#[derive(Args)]
struct CalibrateArgs {
    /// The robot.toml.
    #[arg(long)]
    config: PathBuf,
    /// The calibration folder to write (default: the config's `masks.dir`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Distance of the carving cameras from the region centre (m): the server's
    /// `carving_distance`.
    #[arg(long, default_value_t = carving::DEFAULT_CARVING_DISTANCE)]
    carving_distance: f64,
    /// Carving views per job: the server's `carving_views`.
    #[arg(long, default_value_t = carving::DEFAULT_CARVING_VIEWS)]
    carving_views: usize,
    /// Centre of the carving region in the robot's base frame (m): the server's
    /// `region_center_in_base`.
    #[arg(
        long,
        value_delimiter = ',',
        default_values_t = carving::DEFAULT_REGION_CENTER_IN_BASE
    )]
    region_center_in_base: Vec<f64>,
    /// Half extent of the carving region (m): the server's `region_half`.
    #[arg(long, default_value_t = carving::DEFAULT_REGION_HALF)]
    region_half: f64,
    /// Height of the carving region (m): the server's `region_height`.
    #[arg(long, default_value_t = carving::DEFAULT_REGION_HEIGHT)]
    region_height: f64,
    /// Also calibrate the candidate views of a view space around the nominal object
    /// (`--object`, `--size`, `--views`, `--radius-factor`) that the arm reaches with the
    /// object's keep-out sphere. A reference or plan capture is segmented only where the
    /// server's view space (around the localized object) puts a view within the matching
    /// tolerance of one of them: in practice when the object stands where a previous job
    /// localized it and `--object`/`--size` are that job's centre and radius.
    #[arg(long)]
    view_space: bool,
    #[command(flatten)]
    space: ViewSpaceArgs,
    #[command(flatten)]
    connect: ConnectArgs,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(args) => run(args),
        Command::Check(args) => check(args),
        Command::CalibrateBackground(args) => calibrate_background(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

fn load(path: &std::path::Path) -> Result<LoadedRobot> {
    RobotConfig::load(path).with_context(|| format!("loading {}", path.display()))
}

/// The driver the config names, with what must live as long as it.
fn driver(
    loaded: &LoadedRobot,
    server_session: Option<&zenoh::Session>,
    stop: &StopSignal,
) -> Result<(Box<dyn Robot>, Option<zenoh::Session>)> {
    match loaded.config.driver {
        DriverKind::Sim => {
            let cell = sim_agent::sim_driver::sim_workcell(loaded).context("the sim driver")?;
            if let Some(dir) = loaded
                .config
                .sim
                .as_ref()
                .and_then(|s| s.world_dir.as_ref())
            {
                std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
                protocol::mesh_io::write_obj(&cell.scene.object, &dir.join("object.obj"))
                    .context("writing the simulated object")?;
            }
            Ok((
                Box::new(sim_agent::sim_driver::sim_arm(&cell, loaded)),
                None,
            ))
        }
        DriverKind::Ros2 => ros2_driver(loaded, server_session, stop),
    }
}

/// The ROS 2 driver, through its own bridge connection or the server's session.
fn ros2_driver(
    loaded: &LoadedRobot,
    server_session: Option<&zenoh::Session>,
    stop: &StopSignal,
) -> Result<(Box<dyn Robot>, Option<zenoh::Session>)> {
    let Some(ros2) = loaded.config.ros2.clone() else {
        bail!("driver = \"ros2\" needs a [ros2] table");
    };
    // The bridge's own Zenoh network, or the server's when the bridge joins that.
    let bridge = if ros2.bridge_connect.is_empty() {
        None
    } else {
        let config = client_config(&ros2.bridge_connect)?;
        Some(
            open_client_with(config, loaded.config.server.reply_timeout())
                .context("connecting to the ROS 2 bridge")?,
        )
    };
    let session = match (&bridge, server_session) {
        (Some(b), _) => b.clone(),
        (None, Some(s)) => s.clone(),
        (None, None) => bail!("ros2.bridge_connect is empty and there is no server connection"),
    };
    let arm = Ros2Arm::new(
        loaded.arm.clone(),
        loaded.intrinsics,
        ros2,
        session,
        stop.clone(),
    )?;
    Ok((Box::new(arm), bridge))
}

fn run(args: RunArgs) -> Result<()> {
    let loaded = load(&args.config)?;
    // Before any connection: a required calibration that is missing is a start error.
    let backgrounds = loaded.backgrounds().with_context(|| {
        format!(
            "{}: the background calibration ([masks])",
            args.config.display()
        )
    })?;
    let stop = StopSignal::default();
    let signals = Arc::new(AtomicU32::new(0));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || {
            if signals.fetch_add(1, Ordering::SeqCst) == 0 {
                tracing::warn!("stopping after the step in progress (again to cancel the motion)");
                stop.request_stop();
            } else {
                tracing::warn!("cancelling the motion in flight");
                stop.abort();
            }
        })
        .context("installing the signal handler")?;
    }
    let config = loaded.server_client_config(&args.connect.connect, None)?;
    // Retried in short rounds so that a signal ends the wait for a router too.
    let deadline = std::time::Instant::now() + loaded.config.server.reply_timeout();
    let session = loop {
        match open_client_with(config.clone(), Duration::from_secs(1)) {
            Ok(session) => break session,
            Err(_) if stop.stop_requested() => return Ok(()),
            Err(e) if std::time::Instant::now() >= deadline => {
                return Err(e).context("connecting to the planning servers")
            }
            Err(_) => {}
        }
    };
    let (mut robot, bridge) = driver(&loaded, Some(&session), &stop)?;
    let mut agent = loaded.agent_config(stop.clone());
    match backgrounds {
        Some(b) => {
            tracing::info!(
                "masks: the driver's, else segmented against {} empty-cell views in {}",
                b.views.len(),
                loaded.config.masks.dir.display()
            );
            agent.backgrounds = Some(Arc::new(b));
        }
        None => tracing::info!("masks: the driver's only (no background calibration)"),
    }
    let jobs = loaded.config.agent.jobs;
    tracing::info!(
        "{}: {} driver, {} joints; jobs: {}",
        loaded.config.robot,
        match loaded.config.driver {
            DriverKind::Sim => "sim",
            DriverKind::Ros2 => "ros2",
        },
        loaded.arm.dof(),
        if jobs == 0 {
            "until stopped".to_string()
        } else {
            jobs.to_string()
        }
    );
    let mut done = 0u32;
    let mut failed = 0u32;
    while !stop.stop_requested() && (jobs == 0 || done + failed < jobs) {
        match run_job(&session, &agent, robot.as_mut()) {
            Ok(report) => {
                done += 1;
                tracing::info!(
                    "job {} done: {}/{} views captured, {} unreachable, server {}",
                    report.job,
                    report.captured,
                    report.planned,
                    report.unreachable.len(),
                    report.server
                );
            }
            Err(e) if stop.stop_requested() => {
                tracing::warn!("job ended: {e}");
            }
            Err(e) => {
                failed += 1;
                tracing::error!("job failed: {e}");
                // A persistent fault must not spin.
                std::thread::sleep(Duration::from_secs(1));
            }
        }
    }
    drop(robot);
    if let Some(bridge) = bridge {
        let _ = bridge.close().wait();
    }
    session
        .close()
        .wait()
        .map_err(|e| anyhow::anyhow!("closing the session: {e}"))?;
    tracing::info!("{done} jobs done, {failed} failed");
    if jobs > 0 && failed > 0 && !stop.stop_requested() {
        bail!("{failed} of {jobs} jobs failed");
    }
    Ok(())
}

fn fmt_pose(p: &Isometry3<f64>) -> String {
    let t = p.translation.vector;
    let (r, pi, y) = p.rotation.euler_angles();
    format!(
        "xyz [{:.4}, {:.4}, {:.4}] m, rpy [{:.4}, {:.4}, {:.4}] rad",
        t.x, t.y, t.z, r, pi, y
    )
}

fn check(args: CheckArgs) -> Result<()> {
    let loaded = load(&args.config)?;
    let config = &loaded.config;
    let arm = &loaded.arm;
    println!("robot {} ({})", config.robot, args.config.display());
    println!("arm: {} with {} joints", arm.chain.name, arm.dof());
    for (i, j) in arm.chain.joints.iter().enumerate() {
        println!(
            "  joint {i}: [{:.3}, {:.3}] rad, {:.2} rad/s, {:.2} rad/s²",
            j.lower, j.upper, j.max_velocity, j.max_acceleration
        );
    }
    println!("  base:   {}", fmt_pose(&arm.world_from_base));
    println!(
        "  home:   {:?}",
        arm.home
            .iter()
            .map(|q| (q * 1e4).round() / 1e4)
            .collect::<Vec<_>>()
    );
    let flange = arm.world_from_base * arm.chain.fk(&arm.home);
    println!("  FK at home, flange: {}", fmt_pose(&flange));
    println!(
        "  FK at home, camera: {}",
        fmt_pose(&arm.world_from_camera(&arm.home))
    );
    let t = &loaded.cell.table;
    println!(
        "cell: table top z = {:.3} m, centre [{:.3}, {:.3}], size {:.3} × {:.3} m",
        t.top_z,
        t.center_xy[0],
        t.center_xy[1],
        2.0 * t.half_extents_xy[0],
        2.0 * t.half_extents_xy[1]
    );
    for f in &loaded.cell.fixtures {
        let shape = match &f.shape {
            FixtureShape::Box { half_extents: h } => {
                format!(
                    "box {:.3} × {:.3} × {:.3} m",
                    2.0 * h[0],
                    2.0 * h[1],
                    2.0 * h[2]
                )
            }
            FixtureShape::Cylinder {
                radius,
                half_height,
            } => format!("cylinder r {radius:.3} m, h {:.3} m", 2.0 * half_height),
            FixtureShape::Hull(points) => format!("mesh hull of {} points", points.len()),
        };
        println!(
            "  fixture {:?}: {shape} at {}",
            f.name,
            fmt_pose(&f.world_from_fixture)
        );
    }
    let c = &loaded.intrinsics;
    let (h, v) = c.fov();
    let d = c.distortion;
    println!(
        "camera: {}×{} px, fx {:.2} fy {:.2} cx {:.2} cy {:.2}, fov {:.1}° × {:.1}°, distortion k1 {} k2 {} p1 {} p2 {} k3 {}",
        c.width, c.height, c.fx, c.fy, c.cx, c.cy, h.to_degrees(), v.to_degrees(), d.k1, d.k2, d.p1, d.p2, d.k3
    );
    match (&config.driver, &config.sim, &config.ros2) {
        (DriverKind::Sim, Some(sim), _) => println!(
            "driver: sim, object {:?} at [{:.3}, {:.3}], radius {:.3} m",
            sim.object, sim.object_xy[0], sim.object_xy[1], sim.object_radius
        ),
        (DriverKind::Ros2, _, Some(r)) => {
            println!(
                "driver: ros2 ({:?}), bridge {}",
                r.distribution,
                if r.bridge_connect.is_empty() {
                    "through the server connection".to_string()
                } else {
                    r.bridge_connect.join(", ")
                }
            );
            println!("  Zenoh keys:");
            for part in ["send_goal", "get_result", "cancel_goal"] {
                println!("    {} (query)", r.action_key(part));
            }
            for part in ["feedback", "status"] {
                println!(
                    "    {} (the controller publishes it; not read)",
                    r.action_key(part)
                );
            }
            let topics = [&r.joint_states_topic, &r.image_topic, &r.camera_info_topic];
            for topic in topics.into_iter().chain(r.mask_topic.as_ref()) {
                println!("    {} (subscribed)", r.key(topic));
            }
            println!("  joints: {}", r.joint_names.join(", "));
        }
        _ => println!("driver: {:?}", config.driver),
    }
    let (center, size) = nominal_object(&args.space, &loaded)?;
    let (space, reach) = view_space_reach(&args.space, &loaded, center, size)?;
    println!(
        "reachability: {} views on a {:.3} m sphere around [{:.3}, {:.3}, {:.3}] (object radius {:.3} m)",
        space.len(),
        space.radius,
        center.x,
        center.y,
        center.z,
        size
    );
    println!("  elevation   views  IK ok  reachable");
    let bands = 6;
    for b in 0..bands {
        let lo = 90.0 * b as f64 / bands as f64;
        let hi = 90.0 * (b + 1) as f64 / bands as f64;
        let (mut n, mut ik, mut ok) = (0, 0, 0);
        for (view, r) in space.views.iter().zip(&reach.views) {
            let d = (view.position - center).normalize();
            let elevation = d.z.clamp(-1.0, 1.0).asin().to_degrees();
            if elevation >= lo && (elevation < hi || b + 1 == bands) {
                n += 1;
                ik += usize::from(r.ik_solutions > 0);
                ok += usize::from(r.joints.is_some());
            }
        }
        println!("  {lo:>4.0}–{hi:<3.0}°  {n:>6}  {ik:>5}  {ok:>9}");
    }
    println!(
        "  total       {:>5}  {:>5}  {:>9}  ({:.0} %, {:.2} s)",
        space.len(),
        reach.views.iter().filter(|r| r.ik_solutions > 0).count(),
        reach.count(),
        100.0 * reach.count() as f64 / space.len().max(1) as f64,
        reach.elapsed.as_secs_f64()
    );
    Ok(())
}

/// The nominal object of `--object` / `--size`: by default the sim object, else a 0.1 m
/// object 0.5 m along the world's x on the table.
fn nominal_object(args: &ViewSpaceArgs, loaded: &LoadedRobot) -> Result<(Point3<f64>, f64)> {
    let sim = loaded.config.sim.as_ref();
    let top = loaded.cell.table.top_z;
    let size = args.size.or(sim.map(|s| s.object_radius)).unwrap_or(0.1);
    if !(size.is_finite() && size > 0.0) {
        bail!("--size must be > 0");
    }
    let center = match &args.object {
        Some(v) if v.len() == 3 => Point3::new(v[0], v[1], v[2]),
        Some(v) => bail!("--object takes x,y,z, got {} values", v.len()),
        None => match sim {
            Some(s) => Point3::new(s.object_xy[0], s.object_xy[1], top + s.object_radius),
            None => Point3::new(0.5, 0.0, top + size),
        },
    };
    if !center.coords.iter().all(|c| c.is_finite()) {
        bail!("--object must be finite");
    }
    Ok((center, size))
}

/// The view space around the nominal object and which of its views the arm reaches from home
/// with the object's keep-out sphere, as a job plans.
fn view_space_reach(
    args: &ViewSpaceArgs,
    loaded: &LoadedRobot,
    center: Point3<f64>,
    size: f64,
) -> Result<(ViewSpace, robot_agent::reachability::Reachability)> {
    let space = ViewSpace::hemisphere(center, args.radius_factor * size, args.views)?;
    let env = Environment {
        table: Some(loaded.cell.table),
        object: Some(SafetyVolume::Sphere {
            center,
            radius: size * loaded.config.agent.safety_margin,
        }),
        fixtures: loaded.cell.fixtures.clone(),
    };
    let arm = &loaded.arm;
    let checker = CollisionChecker::new(arm.clone(), &env)?;
    let poses: Vec<_> = space.views.iter().map(|v| v.world_from_camera).collect();
    let margin = MotionConfig::default().margin;
    let reach = reachability(&checker, &poses, &arm.home, margin);
    Ok((space, reach))
}

fn calibrate_background(args: CalibrateArgs) -> Result<()> {
    let loaded = load(&args.config)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| loaded.config.masks.dir.clone());
    let [cx, cy, cz] = args.region_center_in_base[..] else {
        bail!("--region-center-in-base takes x,y,z");
    };
    for (name, v) in [
        ("--carving-distance", args.carving_distance),
        ("--region-half", args.region_half),
        ("--region-height", args.region_height),
    ] {
        if !(v.is_finite() && v > 0.0) {
            bail!("{name} must be > 0");
        }
    }
    if args.carving_views == 0 {
        bail!("--carving-views must be ≥ 1");
    }
    // Exactly the server's computation (`carving_poses`): the same region and poses.
    let region = carving::CarvingRegion::in_front_of(
        &loaded.arm.world_from_base,
        [cx, cy, cz],
        args.region_half,
        args.region_height,
    );
    let mut poses = carving::overview_poses(
        &region,
        carving::base_heading(&loaded.arm.world_from_base),
        args.carving_distance,
        args.carving_views,
    );
    let mut labels: Vec<String> = (0..poses.len()).map(|k| format!("carving {k}")).collect();
    if args.view_space {
        let (center, size) = nominal_object(&args.space, &loaded)?;
        let (space, reach) = view_space_reach(&args.space, &loaded, center, size)?;
        let mut unreachable = 0;
        for (k, (view, r)) in space.views.iter().zip(&reach.views).enumerate() {
            if r.joints.is_some() {
                poses.push(view.world_from_camera);
                labels.push(format!("view {k}"));
            } else {
                unreachable += 1;
            }
        }
        println!(
            "view space: {} views on a {:.3} m sphere around [{:.4}, {:.4}, {:.4}] (object radius {:.4} m): {} reachable, {unreachable} not (skipped)",
            space.len(),
            space.radius,
            center.x,
            center.y,
            center.z,
            size,
            space.len() - unreachable
        );
    }

    let stop = StopSignal::default();
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || {
            tracing::warn!("stopping: the motion in flight is cancelled, nothing is written");
            stop.abort();
        })
        .context("installing the signal handler")?;
    }
    let mut server_session = None;
    let (mut robot, bridge): (Box<dyn Robot>, Option<zenoh::Session>) = match loaded.config.driver {
        DriverKind::Sim => {
            let cell = sim_agent::sim_driver::sim_workcell(&loaded).context("the sim driver")?;
            let arm = sim_agent::sim_driver::empty_cell_sim_arm(&cell, &loaded)
                .context("the sim driver's empty cell")?;
            println!("sim driver: the object is taken out of the cell for the calibration");
            (Box::new(arm), None)
        }
        DriverKind::Ros2 => {
            eprintln!(
                "the object must be out of the cell: every image is taken as the empty cell (Ctrl-C stops)"
            );
            let needs_server = loaded
                .config
                .ros2
                .as_ref()
                .is_some_and(|r| r.bridge_connect.is_empty());
            if needs_server {
                // The bridge joined the server's router: reach it through that network.
                let config = loaded.server_client_config(&args.connect.connect, None)?;
                server_session = Some(
                    open_client_with(config, loaded.config.server.reply_timeout())
                        .context("connecting to the server's router (the bridge is there)")?,
                );
            }
            ros2_driver(&loaded, server_session.as_ref(), &stop)?
        }
    };

    let bar = indicatif::ProgressBar::new(poses.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("calibrating [{bar:30}] {pos}/{len} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let started = std::time::Instant::now();
    let result = segmentation::calibrate_background_with(
        robot.as_mut(),
        &loaded.cell,
        &MotionConfig::default(),
        &poses,
        &out,
        &stop,
        &mut |step| {
            bar.inc(1);
            match step {
                CalibrationStep::Taken { index, .. } => bar.set_message(labels[index].clone()),
                CalibrationStep::Skipped { index, .. } => {
                    bar.set_message(format!("{} skipped", labels[index]))
                }
            }
        },
    );
    bar.finish_and_clear();
    drop(robot);
    for session in [bridge, server_session].into_iter().flatten() {
        let _ = session.close().wait();
    }
    let calibration = result.with_context(|| format!("calibrating into {}", out.display()))?;
    let n = calibration.backgrounds.views.len();
    println!(
        "wrote {n} empty-cell views to {} in {:.1} s: backgrounds.json, view_000.png … view_{:03}.png",
        out.display(),
        started.elapsed().as_secs_f64(),
        n.saturating_sub(1)
    );
    for (k, (view, &index)) in calibration
        .backgrounds
        .views
        .iter()
        .zip(&calibration.taken)
        .enumerate()
    {
        let s = view.noise_sigma;
        println!(
            "  view_{k:03}.png  {:<12} camera {}, noise σ [{:.2}, {:.2}, {:.2}]",
            labels[index],
            fmt_pose(&view.world_from_camera),
            s[0],
            s[1],
            s[2]
        );
    }
    if !calibration.skipped.is_empty() {
        println!("skipped {} unreachable poses:", calibration.skipped.len());
        for (index, reason) in &calibration.skipped {
            println!("  {}: {reason}", labels[*index]);
        }
    }
    let masks = &loaded.config.masks;
    if out != masks.dir {
        println!(
            "note: the config's [masks] dir is {}; `robot_agent run` reads this folder only if dir names it",
            masks.dir.display()
        );
    } else if masks.source == MaskSource::Robot {
        println!("note: [masks] source = \"robot\": `robot_agent run` ignores the folder");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn points_are_comma_lists_and_the_calibration_defaults_are_the_servers() {
        Cli::command().debug_assert();
        let cli = Cli::try_parse_from([
            "robot_agent",
            "check",
            "--config",
            "r.toml",
            "--object",
            "0.5,0,0.1",
        ])
        .expect("parses");
        let Command::Check(check) = cli.command else {
            panic!("check");
        };
        assert_eq!(check.space.object, Some(vec![0.5, 0.0, 0.1]));
        let cli =
            Cli::try_parse_from(["robot_agent", "calibrate-background", "--config", "r.toml"])
                .expect("parses");
        let Command::CalibrateBackground(c) = cli.command else {
            panic!("calibrate-background");
        };
        assert_eq!(
            c.region_center_in_base,
            carving::DEFAULT_REGION_CENTER_IN_BASE.to_vec()
        );
        assert_eq!(c.carving_views, carving::DEFAULT_CARVING_VIEWS);
        assert!(!c.view_space && c.out.is_none());
        let cli = Cli::try_parse_from([
            "robot_agent",
            "calibrate-background",
            "--config",
            "r.toml",
            "--region-center-in-base",
            "0.6,0.1,0.02",
            "--view-space",
            "--object",
            "0.6,0.1,0.1",
            "--out",
            "bg",
        ])
        .expect("parses");
        let Command::CalibrateBackground(c) = cli.command else {
            panic!("calibrate-background");
        };
        assert_eq!(c.region_center_in_base, vec![0.6, 0.1, 0.02]);
        assert_eq!(c.space.object, Some(vec![0.6, 0.1, 0.1]));
        assert!(c.view_space);
    }
}
