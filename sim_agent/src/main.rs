//! `sim_agent`: the simulated world's command line.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use nalgebra::Point3;
use planner_server::live_view::{LiveView, LiveViewArgs};
use protocol::client::args::{ConnectArgs, PasswordArgs};
use protocol::numeric::median;
use protocol::{Camera, Intrinsics};
use robot_agent::agent::ProgressHook;
use sim_agent::diffusion_worker::{start_worker, WorkerConfig};
use sim_agent::fleet::{FleetConfig, RobotSummary};
use sim_agent::free_camera::{render_dataset, RenderOptions};
use sim_agent::render::{Lighting, Renderer};
use sim_agent::workcell::{Workcell, WorkcellConfig};

#[derive(Parser)]
#[command(name = "sim_agent", version, about = "osvp simulated world")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Renders an object from a hemisphere view space (free camera) into a nerfstudio /
    /// Instant-NGP dataset: transforms.json, images/, masks/, object.obj.
    Render {
        /// Catalogue name (duck, soccerball, mug, ...), a mesh file, or `generated`.
        #[arg(long)]
        object: String,
        /// Number of hemisphere views.
        #[arg(long, default_value_t = 144)]
        views: usize,
        /// View sphere radius as a multiple of the object radius.
        #[arg(long, default_value_t = 3.0)]
        radius_factor: f64,
        /// Object radius in world units (default: normalised to 1 as `plan` does).
        #[arg(long)]
        size: Option<f64>,
        /// Image width (intrinsics scale from the default 640 × 480 camera).
        #[arg(long, default_value_t = 640)]
        width: u32,
        /// Image height.
        #[arg(long, default_value_t = 480)]
        height: u32,
        /// Output dataset folder (replaced atomically).
        #[arg(long)]
        out: PathBuf,
    },
    /// Reachability of the object's 144 candidate views for a UR5 at the realistic table
    /// layout (object 0.2 m across, 0.5 m in front of the base).
    Reachability {
        /// Object name, file or `generated`.
        #[arg(long, default_value = "generated")]
        object: String,
        /// Distance of the object in front of the base (m).
        #[arg(long, default_value_t = 0.5)]
        distance: f64,
        /// Object radius (m).
        #[arg(long, default_value_t = 0.1)]
        radius: f64,
    },
    /// Benchmarks: rendering, IK, reachability and motion planning (medians).
    Bench {
        /// Repetitions for each figure.
        #[arg(long, default_value_t = 5)]
        repeats: usize,
        /// Only these parts; all by default.
        #[arg(long, value_enum, value_delimiter = ',')]
        only: Vec<BenchPart>,
    },
    /// Localization with 1–4 carving views on random placements of the objects (the paper's
    /// carving table), as Markdown.
    EvalLocalization {
        /// Objects (default: the installed asset objects, else `generated`).
        #[arg(long, value_delimiter = ',')]
        objects: Vec<String>,
        /// Random placements per object.
        #[arg(long, default_value_t = 3)]
        trials: usize,
        /// Seed of the placements.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// |views planned on the hull proxy − views planned on the true mesh| for α and the number
    /// of reference views (the paper's reference-view table), as Markdown.
    EvalProxy {
        /// Objects (default: the installed asset objects, else `generated`).
        #[arg(long, value_delimiter = ',')]
        objects: Vec<String>,
        /// α values.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "1,2,3,4,5,6,7,8,9,10,11,12,13,14,15"
        )]
        alphas: Vec<f64>,
        /// Reference-view counts.
        #[arg(long, value_delimiter = ',', default_value = "1,2,3,5")]
        references: Vec<usize>,
    },
    /// Simulated arms that each run one job against a planning server.
    Fleet {
        #[command(flatten)]
        connect: ConnectArgs,
        /// Number of robots.
        #[arg(long, default_value_t = 3)]
        robots: usize,
        /// Objects, round-robin (default: installed assets, else `generated`).
        #[arg(long, value_delimiter = ',')]
        objects: Vec<String>,
        /// Seed of the object placements.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Held-out test views rendered per robot.
        #[arg(long, default_value_t = 100)]
        test_views: usize,
        /// `robot:password` lines, for a server with access control (each robot
        /// authenticates as its own id).
        #[arg(long, value_name = "FILE")]
        passwords: Option<PathBuf>,
        /// Nice value of the simulated arms' threads (they yield the CPU to a server on this
        /// machine, as real arms on their own machines do); 0 keeps them at its priority.
        #[arg(long, default_value_t = 10)]
        world_nice: i32,
        #[command(flatten)]
        live: LiveViewArgs,
    },
    /// A simulated generative worker: answers proxy requests with the degraded true object of
    /// each simulated robot (read from the fleet's `{world}/{robot}/object.obj`).
    DiffusionWorker {
        #[command(flatten)]
        connect: ConnectArgs,
        /// Worker id.
        #[arg(long, default_value = "sim-worker")]
        id: String,
        /// The simulated world: the fleet's `{out}/world` folder.
        #[arg(long)]
        world: PathBuf,
        /// Simulated inference time per request (ms).
        #[arg(long, default_value_t = 200)]
        delay_ms: u64,
        /// The password of the worker's id.
        #[command(flatten)]
        password: PasswordArgs,
    },
    /// Server + simulated generative worker + simulated fleet in one process (each its own
    /// Zenoh session on loopback), progress bars, a final summary table.
    Demo {
        /// Number of robots.
        #[arg(long, default_value_t = 3)]
        robots: usize,
        /// Objects, round-robin (default: installed assets, else `generated`).
        #[arg(long, value_delimiter = ',')]
        objects: Vec<String>,
        /// Output folder.
        #[arg(long, default_value = "out/demo")]
        out: PathBuf,
        /// Held-out test views rendered per robot.
        #[arg(long, default_value_t = 100)]
        test_views: usize,
        /// Concurrent proxy builds on the server.
        #[arg(long, default_value_t = 1)]
        gpu_slots: usize,
        /// Nice value of the simulated arms' threads (they yield the CPU to a server on this
        /// machine, as real arms on their own machines do); 0 keeps them at its priority.
        #[arg(long, default_value_t = 10)]
        world_nice: i32,
        #[command(flatten)]
        live: LiveViewArgs,
    },
    /// The planner evaluation (README, "Evaluation"): α table, planner ablation, uniform vs ours, the
    /// paper side by side; writes `report.md` and `results.csv`.
    Eval {
        /// Objects (default: installed assets, else `generated`).
        #[arg(long, value_delimiter = ',')]
        objects: Vec<String>,
        /// α values.
        #[arg(long, value_delimiter = ',', default_value = "1,6,10,15")]
        alphas: Vec<f64>,
        /// Planners (uniform/random get setraw-uni-com's number of views).
        #[arg(
            long,
            value_enum,
            ignore_case = true,
            value_delimiter = ',',
            default_value = "setraw,setraw-uni,setraw-uni-com,uni-com,uniform,random"
        )]
        planners: Vec<planner_server::planners::PlannerKind>,
        /// Prior mesh the planner sees.
        #[arg(long, value_enum, default_value = "oracle")]
        prior: sim_agent::evaluation::Prior,
        /// Candidate views.
        #[arg(long, default_value_t = 144)]
        views: usize,
        /// How points without a covering row are seen (off: the paper's model).
        #[arg(long, value_enum, default_value_t = planner_server::covering::CoverageRule::default())]
        coverage: planner_server::covering::CoverageRule,
        /// Output folder.
        #[arg(long, default_value = "out/eval")]
        out: PathBuf,
        /// Also write every run's dataset (plan views + held-out test views) for NeRF tools.
        #[arg(long)]
        datasets: bool,
        /// Held-out test views per dataset.
        #[arg(long, default_value_t = 100)]
        test_views: usize,
        /// No GLB/PNG scene exports.
        #[arg(long)]
        no_scenes: bool,
        /// Train-and-render command run on every dataset through `sh -c` (implies
        /// `--datasets`): it reads `$OSVP_DATASET` and writes one image per held-out view,
        /// named after it (`eval_00012.png`), into `$OSVP_RENDERS`; the report gains PSNR /
        /// SSIM per planner.
        #[arg(long)]
        reconstruct: Option<String>,
    },
    /// Scores a renderer's images of a dataset's held-out views against the ground truth:
    /// PSNR, SSIM and PSNR on the object; writes `scores.json` and `scores.md`.
    Score {
        /// The dataset folder (its transforms.json lists the held-out views).
        #[arg(long)]
        dataset: PathBuf,
        /// The renders: `{stem}.png` (or .jpg) per held-out view, e.g. `eval_00012.png`.
        #[arg(long)]
        renders: PathBuf,
        /// Where `scores.json` and `scores.md` go [default: the renders folder].
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The planning server alone under load: instant protocol-level robots, a simulated
    /// generative worker at a fixed cost; throughput, latency p50/p99, memory per job.
    BenchServer {
        /// Fleet sizes.
        #[arg(long, value_delimiter = ',', default_value = "1,4,16,64")]
        robots: Vec<usize>,
        /// Numbers of planning servers to run each fleet size with (joined into one network,
        /// robots placed by rendezvous hashing).
        #[arg(long, value_delimiter = ',', default_value = "1")]
        servers: Vec<usize>,
        /// Threads of each server's planning pool (0: one per core).
        #[arg(long, default_value_t = 0)]
        planning_threads: usize,
        /// Jobs per robot.
        #[arg(long, default_value_t = 2)]
        jobs: usize,
        /// Simulated generative-model time per proxy (ms).
        #[arg(long, default_value_t = 200)]
        proxy_ms: u64,
        /// Concurrent proxy builds.
        #[arg(long, default_value_t = 1)]
        gpu_slots: usize,
        /// Candidate views.
        #[arg(long, default_value_t = 144)]
        views: usize,
        /// Object.
        #[arg(long, default_value = "duck")]
        object: String,
        /// Finished-job counts at which the server's store size, memory and status-query time
        /// are recorded (e.g. 100,1000).
        #[arg(long, value_delimiter = ',')]
        checkpoints: Vec<usize>,
        /// How long finished jobs stay in the server's memory and store (ms) [default: the
        /// server's].
        #[arg(long)]
        finished_grace_ms: Option<u64>,
    },
    /// A contact sheet: images, or a dataset folder's captured frames, scaled and laid out in
    /// a grid as one PNG (the README's pictures, `scripts/figures.sh`).
    Montage {
        /// Image files and dataset folders (a folder gives its training frames).
        #[arg(required = true)]
        inputs: Vec<PathBuf>,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
        /// Tiles per row.
        #[arg(long, default_value_t = 4)]
        columns: usize,
        /// Width of each tile (px; the aspect ratio is kept).
        #[arg(long, default_value_t = 200)]
        tile_width: u32,
        /// Frames taken from each dataset folder (evenly along the capture order).
        #[arg(long, default_value_t = 8)]
        per_dataset: usize,
    },
    /// Writes a procedurally generated textured test object (OBJ + MTL + PNG).
    GenerateObject {
        /// Output OBJ path.
        #[arg(long)]
        out: PathBuf,
        /// Radius of the object.
        #[arg(long, default_value_t = 1.0)]
        radius: f64,
    },
}

/// A part of `sim_agent bench`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum BenchPart {
    /// The rasteriser.
    Render,
    /// Inverse kinematics.
    Ik,
    /// Reachability of the view space.
    Reachability,
    /// View-to-view motion planning.
    Motion,
}

fn main() -> std::process::ExitCode {
    // The in-process server's, workers' and agents' logs (RUST_LOG, e.g. RUST_LOG=info; by
    // default warnings only, which do not break up the progress bars; the highs crate's
    // per-solve time-limit warnings are reported by the planner itself).
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "warn,highs=error".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<()> {
    match Cli::parse().command {
        Command::Render {
            object,
            views,
            radius_factor,
            size,
            width,
            height,
            out,
        } => {
            if width == 0 || height == 0 {
                anyhow::bail!("image size must be positive, got {width} × {height}");
            }
            let options = RenderOptions {
                views,
                radius_factor,
                size,
                intrinsics: Intrinsics::default().scaled_to(width, height),
            };
            let bar = indicatif::ProgressBar::new(views as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template("rendering {bar:40} {pos}/{len} views")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            let start = Instant::now();
            let summary = render_dataset(&object, &options, &out, &|| bar.inc(1))?;
            bar.finish_and_clear();
            println!(
                "wrote {} frames of {object} (radius {}, views at {}) to {} in {:.1} s",
                summary.frames,
                summary.object_radius,
                summary.view_radius,
                out.display(),
                start.elapsed().as_secs_f64()
            );
            Ok(())
        }
        Command::Reachability {
            object,
            distance,
            radius,
        } => {
            let mut config = WorkcellConfig::ur5_default(&object);
            config.placement.xy = [distance, 0.0];
            config.placement.radius = radius;
            let cell = Workcell::new(config)?;
            let reach = cell.reachability();
            println!(
                "UR5, {object} of radius {radius} m at {distance} m: {} of {} candidate views reachable (checked in {:.1} ms)",
                reach.count(),
                reach.views.len(),
                reach.elapsed.as_secs_f64() * 1e3
            );
            Ok(())
        }
        Command::Bench { repeats, only } => bench(repeats.max(1), &only),
        Command::EvalLocalization {
            objects,
            trials,
            seed,
        } => {
            let objects = default_objects(objects);
            let bar = indicatif::ProgressBar::new_spinner();
            bar.set_message(format!(
                "localizing {} objects × {trials} placements",
                objects.len()
            ));
            let results =
                sim_agent::localization_eval::evaluate_localization(&objects, trials.max(1), seed)
                    .map_err(anyhow::Error::msg)?;
            bar.finish_and_clear();
            println!(
                "Localization on {} placements of {} (radius 0.06–0.11 m, 4 mm voxels):\n",
                results.len(),
                objects.join(", ")
            );
            println!(
                "{}",
                sim_agent::localization_eval::localization_table(&results)
            );
            Ok(())
        }
        Command::EvalProxy {
            objects,
            alphas,
            references,
        } => {
            let objects = default_objects(objects);
            let bar = indicatif::ProgressBar::new(objects.len() as u64);
            let mut trials = Vec::new();
            for object in &objects {
                bar.set_message(object.clone());
                let base = planner_server::plan::PlanConfig::default();
                trials.push(
                    sim_agent::localization_eval::evaluate_proxy(
                        object,
                        &alphas,
                        &references,
                        &base,
                    )
                    .map_err(anyhow::Error::msg)
                    .with_context(|| format!("object {object}"))?,
                );
                bar.inc(1);
            }
            bar.finish_and_clear();
            println!(
                "Hull proxy vs true mesh, setraw-uni-com, 144 views, objects {}:\n",
                objects.join(", ")
            );
            println!("{}", sim_agent::localization_eval::proxy_table(&trials));
            Ok(())
        }
        Command::Fleet {
            connect,
            robots,
            objects,
            seed,
            out,
            test_views,
            passwords,
            world_nice,
            live,
        } => {
            let mut config =
                FleetConfig::new(connect.connect, robots, default_objects(objects), out);
            config.world_nice = lower_world_priority(world_nice);
            config.seed = seed;
            config.test_views = test_views;
            if let Some(file) = passwords {
                config.passwords = read_passwords(&file)?;
            }
            config.tls_root_ca = connect.tls_root_ca;
            let view = live.open("osvp-fleet")?;
            let events = interrupts()?;
            let done = events.0.clone();
            let out = config.out.clone();
            let fleet_view = view.clone();
            std::thread::spawn(move || {
                let result = fleet(config, None, fleet_view.as_ref());
                let _ = done.send(Event::Done(result.map(drop)));
            });
            finish_or_interrupt(&events.1, view.as_ref(), &out, || {})
        }
        Command::DiffusionWorker {
            connect,
            id,
            world,
            delay_ms,
            password,
        } => {
            let mut config = WorkerConfig::new(connect.connect, &id, world);
            config.delay = std::time::Duration::from_millis(delay_ms);
            config.password = password.password()?;
            config.tls_root_ca = connect.tls_root_ca;
            let events = interrupts()?;
            let worker = start_worker(config)?;
            eprintln!("generative worker {id} serving (oracle, degraded); stop with Ctrl-C");
            // Serve until SIGINT/SIGTERM, then leave the network cleanly (its requests in
            // flight are retried elsewhere).
            let _ = events.1.recv();
            eprintln!("generative worker {id}: interrupted, stopping");
            worker.stop();
            Ok(())
        }
        Command::Demo {
            robots,
            objects,
            out,
            test_views,
            gpu_slots,
            world_nice,
            live,
        } => demo(
            robots,
            default_objects(objects),
            &out,
            test_views,
            gpu_slots,
            lower_world_priority(world_nice),
            live.open("osvp-demo")?,
        ),
        Command::Eval {
            objects,
            alphas,
            planners,
            prior,
            views,
            coverage,
            out,
            datasets,
            test_views,
            no_scenes,
            reconstruct,
        } => {
            let config = sim_agent::evaluation::EvalConfig {
                objects: default_objects(objects),
                alphas,
                planners,
                prior,
                base: planner_server::plan::PlanConfig {
                    views,
                    coverage,
                    ..Default::default()
                },
                metrics: sim_agent::coverage_metrics::CoverageOptions::default(),
                out: out.clone(),
                scenes: !no_scenes,
                datasets: (datasets || reconstruct.is_some()).then_some(
                    sim_agent::evaluation::DatasetOptions {
                        test_views,
                        image_size: (640, 480),
                    },
                ),
                reconstruct,
            };
            evaluate(&config, &out)
        }
        Command::Score {
            dataset,
            renders,
            out,
        } => {
            let report = sim_agent::scoring::score_dataset(&dataset, &renders)?;
            let out = out.unwrap_or(renders);
            report.write(&out)?;
            println!("{}", report.summary());
            println!("wrote {}/scores.json and scores.md", out.display());
            Ok(())
        }
        Command::BenchServer {
            robots,
            servers,
            planning_threads,
            jobs,
            proxy_ms,
            gpu_slots,
            views,
            object,
            checkpoints,
            finished_grace_ms,
        } => {
            let scratch = tempfile_dir()?;
            let object = if protocol::assets::resolve(&object).is_ok() {
                object
            } else {
                sim_agent::scene::GENERATED_OBJECT.to_string()
            };
            let config = sim_agent::server_bench::ServerBenchConfig {
                fleets: robots,
                servers,
                planning_threads,
                jobs_per_robot: jobs.max(1),
                proxy_cost: std::time::Duration::from_millis(proxy_ms),
                gpu_slots,
                object,
                image_size: (640, 480),
                views,
                dir: scratch.clone(),
                checkpoints,
                finished_grace_ms,
            };
            let result = sim_agent::server_bench::run_server_bench(&config);
            let _ = std::fs::remove_dir_all(&scratch);
            let rows = result.map_err(|e| anyhow::anyhow!(e))?;
            println!("{}", sim_agent::server_bench::table(&rows));
            if let Some(t) = sim_agent::server_bench::checkpoint_table(&rows) {
                println!("\n{t}");
            }
            Ok(())
        }
        Command::Montage {
            inputs,
            out,
            columns,
            tile_width,
            per_dataset,
        } => {
            let images = sim_agent::montage::collect_images(&inputs, per_dataset)?;
            let sheet = sim_agent::montage::contact_sheet(&images, columns, tile_width)?;
            sim_agent::montage::write_png(&sheet, &out)?;
            println!(
                "wrote {} ({} × {} px, {} images)",
                out.display(),
                sheet.width(),
                sheet.height(),
                images.len()
            );
            Ok(())
        }
        Command::GenerateObject { out, radius } => {
            if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
            }
            let mesh = protocol::shapes::textured_blob(radius);
            protocol::mesh_io::write_obj(&mesh, &out)?;
            println!("wrote {}", out.display());
            Ok(())
        }
    }
}

/// What ends a long-running command: its work, or a signal.
enum Event {
    /// The work is over.
    Done(Result<()>),
    /// SIGINT (Ctrl-C) or SIGTERM.
    Interrupted,
}

/// A channel that gets [`Event::Interrupted`] on every SIGINT / SIGTERM (and its sender, for
/// the work's [`Event::Done`]).
fn interrupts() -> Result<(
    std::sync::mpsc::Sender<Event>,
    std::sync::mpsc::Receiver<Event>,
)> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let (tx, rx) = std::sync::mpsc::channel();
    let signal = tx.clone();
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM])
        .context("installing the SIGINT/SIGTERM handler")?;
    std::thread::spawn(move || {
        for _ in signals.forever() {
            if signal.send(Event::Interrupted).is_err() {
                break;
            }
        }
    });
    Ok((tx, rx))
}

/// Waits for the work or a signal. On a signal: `stop` (the in-process parties), the live
/// view flushed, a note on what is on disk, exit status 130 (the robots' jobs in flight are
/// not finished; a server's store keeps them for a resume).
fn finish_or_interrupt(
    events: &std::sync::mpsc::Receiver<Event>,
    view: Option<&LiveView>,
    out: &std::path::Path,
    stop: impl FnOnce(),
) -> Result<()> {
    match events.recv() {
        Ok(Event::Done(result)) => {
            if let Some(v) = view {
                v.flush();
            }
            result
        }
        Ok(Event::Interrupted) | Err(_) => {
            eprintln!(
                "interrupted: stopping; datasets finished so far are in {}",
                out.display()
            );
            stop();
            if let Some(v) = view {
                v.flush();
            }
            std::process::exit(130);
        }
    }
}

/// Runs the fleet with one progress bar per robot; writes `summary.json` and prints the table.
/// With a live view: each robot's phase over time, then its dataset (views with their images,
/// path, carved points, object).
fn fleet(
    mut config: FleetConfig,
    server: Option<&planner_server::server::ServerHandle>,
    view: Option<&LiveView>,
) -> Result<Vec<RobotSummary>> {
    if config.robots == 0 {
        anyhow::bail!("--robots must be at least 1");
    }
    let bars = indicatif::MultiProgress::new();
    let style =
        indicatif::ProgressStyle::with_template("{prefix:>8} [{bar:30}] {pos:>3}/{len:3} {msg}")?
            .progress_chars("=> ");
    let robot_bars: std::collections::HashMap<String, indicatif::ProgressBar> = (0..config.robots)
        .map(|i| {
            let bar = bars.add(indicatif::ProgressBar::new(1));
            bar.set_style(style.clone());
            bar.set_prefix(format!("robot{i}"));
            bar.set_message("starting");
            (format!("robot{i}"), bar)
        })
        .collect();
    let robot_bars = std::sync::Arc::new(robot_bars);
    let hook_bars = robot_bars.clone();
    let hook_view = view.cloned();
    let last_phase = std::sync::Mutex::new(std::collections::HashMap::new());
    config.on_progress = Some(ProgressHook(std::sync::Arc::new(
        move |s: &robot_agent::agent::AgentStatus| {
            let job = s.job.as_deref().unwrap_or("-");
            if let Some(bar) = hook_bars.get(&s.robot) {
                bar.set_length(s.total.max(1) as u64);
                bar.set_position(s.captured as u64);
                bar.set_message(format!("{job} {}", s.phase));
            }
            if let Some(v) = &hook_view {
                // Only changes: the hook runs on every progress report.
                let now = (s.phase.clone(), s.captured);
                let changed = last_phase
                    .lock()
                    .map(|mut m| m.insert(s.robot.clone(), now.clone()) != Some(now))
                    .unwrap_or(true);
                if changed {
                    let captured = (s.total > 0).then_some((s.captured, s.total));
                    v.log_stage(&s.robot, job, &s.phase, None, captured);
                }
            }
        },
    )));
    let t = Instant::now();
    let results = sim_agent::fleet::run_fleet(&config);
    let wall_s = t.elapsed().as_secs_f64();
    for bar in robot_bars.values() {
        bar.finish();
    }
    let _ = bars.clear();
    let out = &config.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    if let Some(v) = view {
        let defaults = planner_server::plan::PlanConfig::default();
        for r in results.iter().filter(|r| r.error.is_none()) {
            if let Err(e) = v.log_dataset(
                &r.robot,
                &out.join(&r.robot),
                Some((defaults.views, defaults.radius_factor)),
            ) {
                tracing::warn!("live view: {}: {e}", r.robot);
            }
        }
    }
    let status = server.map(|s| s.status());
    let summary = serde_json::json!({
        "robots": results,
        "wall_s": wall_s,
        "server": status.as_ref().map(|s| serde_json::json!({
            "completed": s.completed,
            "failed": s.failed,
            "cancelled": s.cancelled,
            "latency": s.latency,
        })),
    });
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_vec_pretty(&summary)?,
    )?;
    println!(
        "| robot | object | job | planned | captured | unreachable | movement (m) | localize (ms) | proxy (ms) | plan (ms) | execute (s) | proxy by |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    let mut failed = 0;
    for r in &results {
        if let Some(e) = &r.error {
            failed += 1;
            println!(
                "| {} | {} | failed: {e} | | | | | | | | | |",
                r.robot, r.object
            );
            continue;
        }
        let st = r.stage_ms.clone().unwrap_or_default();
        println!(
            "| {} | {} | {} | {} | {} | {} | {:.2} | {:.0} | {:.0} | {:.0} | {:.1} | {} |",
            r.robot,
            r.object,
            r.job.as_deref().unwrap_or("-"),
            r.views_planned,
            r.views_captured,
            r.views_unreachable,
            r.movement_cost,
            st.localize_ms,
            st.proxy_ms,
            st.plan_ms,
            r.execution_s,
            r.proxy_backend.as_deref().unwrap_or("-"),
        );
    }
    let done = results.len() - failed;
    let ok: Vec<_> = results.iter().filter(|r| r.error.is_none()).collect();
    if !ok.is_empty() {
        let motion: Vec<f64> = ok.iter().map(|r| r.motion_s).collect();
        let rest: Vec<f64> = ok.iter().map(|r| r.motion_rest_to_rest_s).collect();
        let solves: Vec<f64> = ok
            .iter()
            .flat_map(|r| r.timing_solve_ms.iter().copied())
            .collect();
        println!(
            "arm motion per job: median {:.1} s time-optimal, {:.1} s rest-to-rest per segment (same paths); cone program on {} motions, solve median {:.1} ms, max {:.1} ms",
            median(&motion),
            median(&rest),
            solves.len(),
            if solves.is_empty() { 0.0 } else { median(&solves) },
            solves.iter().copied().fold(0.0, f64::max),
        );
    }
    println!(
        "{done} of {} jobs done in {wall_s:.1} s ({:.1} jobs/min)",
        results.len(),
        done as f64 / wall_s * 60.0
    );
    if let Some(s) = &status {
        if let Some(job) = s.latency.get("job") {
            println!(
                "server job latency (hello → done): p50 {:.1} s, p99 {:.1} s over {} jobs",
                job.p50_ms / 1e3,
                job.p99_ms / 1e3,
                job.count
            );
        }
        if let Some(solve) = s.latency.get("covering_path") {
            println!(
                "server planning (covering + path per plan and re-plan): p50 {:.2} s, p99 {:.2} s, max {:.2} s over {} solves",
                solve.p50_ms / 1e3,
                solve.p99_ms / 1e3,
                solve.max_ms / 1e3,
                solve.count
            );
        }
    }
    println!(
        "datasets in {}/<robot>/transforms.json (captures + held-out views, points3D.ply), summary in summary.json",
        out.display()
    );
    if failed > 0 {
        anyhow::bail!("{failed} of {} robots failed", results.len());
    }
    Ok(results)
}

/// Server, simulated worker and fleet in one process, each with its own Zenoh session.
/// The simulated world's priority (`--world-nice`): the global rayon pool, where the arms'
/// parallel rendering runs, at `nice` before anything uses it; the value for the robots'
/// threads, or `None` for 0.
fn lower_world_priority(nice: i32) -> Option<i32> {
    if nice <= 0 {
        return None;
    }
    if let Err(e) = sim_agent::world_priority::lower_global_pool(nice) {
        tracing::warn!("the simulated world's pool keeps its priority: {e}");
    }
    Some(nice)
}

fn demo(
    robots: usize,
    objects: Vec<String>,
    out: &std::path::Path,
    test_views: usize,
    gpu_slots: usize,
    world_nice: Option<i32>,
    view: Option<LiveView>,
) -> Result<()> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let state_dir = out.join("server");
    // The demo's own store: a new demo starts fresh instead of resuming the last one's jobs.
    if state_dir.join("osvp.redb").exists() {
        std::fs::remove_file(state_dir.join("osvp.redb"))
            .with_context(|| format!("clearing {}", state_dir.display()))?;
    }
    let config = planner_server::server::ServerConfig {
        listen: vec![endpoint.clone()],
        state_dir,
        gpu_slots,
        ..Default::default()
    };
    let view_space = (config.plan.views, config.plan.radius_factor);
    let events = interrupts()?;
    let server = std::sync::Arc::new(planner_server::server::start(config)?);
    let worker = start_worker(WorkerConfig::new(
        vec![endpoint.clone()],
        "sim-worker",
        out.join("world"),
    ))?;
    let mut config = FleetConfig::new(vec![endpoint], robots, objects, out.to_path_buf());
    config.test_views = test_views;
    config.world_nice = world_nice;
    let fleet_done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    // The server's stages over time, watched from outside (the fleet logs the datasets).
    let observer = view.clone().map(|v| {
        let server = server.clone();
        let done = fleet_done.clone();
        std::thread::spawn(move || {
            let mut observer =
                planner_server::live_view::JobObserver::new(v, Some(view_space), false);
            while !done.load(std::sync::atomic::Ordering::Relaxed) {
                observer.observe(&server.jobs());
                std::thread::sleep(std::time::Duration::from_millis(250));
            }
            observer.observe(&server.jobs());
        })
    });
    let fleet_server = server.clone();
    let fleet_view = view.clone();
    let done = events.0.clone();
    let finished = fleet_done.clone();
    std::thread::spawn(move || {
        let result = fleet(config, Some(fleet_server.as_ref()), fleet_view.as_ref());
        drop(fleet_server);
        finished.store(true, std::sync::atomic::Ordering::Relaxed);
        let _ = done.send(Event::Done(result.map(drop)));
    });
    let result = finish_or_interrupt(&events.1, None, out, || {
        fleet_done.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(v) = &view {
            v.flush();
        }
    });
    // Only after the work: a signal exits in finish_or_interrupt.
    if let Some(o) = observer {
        let _ = o.join();
    }
    if let Some(v) = &view {
        v.flush();
    }
    worker.stop();
    if let Ok(server) = std::sync::Arc::try_unwrap(server) {
        server.stop();
    }
    result
}

/// Runs the evaluation with a progress bar and writes the report.
fn evaluate(config: &sim_agent::evaluation::EvalConfig, out: &std::path::Path) -> Result<()> {
    use sim_agent::evaluation as ev;
    let plans = config.objects.len() * config.alphas.len() * config.planners.len();
    let bar = indicatif::ProgressBar::new(plans as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("eval [{bar:40}] {pos}/{len} plans {msg}")?
            .progress_chars("=> "),
    );
    let t = Instant::now();
    let mut rows = Vec::new();
    for object in &config.objects {
        bar.set_message(object.clone());
        rows.extend(
            ev::evaluate_object(object, config, &|| bar.inc(1)).map_err(|e| anyhow::anyhow!(e))?,
        );
    }
    bar.finish_and_clear();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::write(out.join("results.csv"), ev::csv(&rows)?)?;
    let plots = match sim_agent::eval_plots::write_plots(&rows, &out.join("plots")) {
        Ok(files) => files
            .iter()
            .filter_map(|f| f.file_name().map(|n| n.to_string_lossy().to_string()))
            .map(|n| format!("![{n}](plots/{n})"))
            .collect::<Vec<_>>()
            .join("\n"),
        Err(e) => {
            eprintln!("warning: {e}; the report has no plots");
            format!("(no plots: {e})")
        }
    };
    let findings = ev::findings(&rows);
    let reconstruction = config.reconstruct.as_deref().map_or(String::new(), |c| {
        sim_agent::reconstruct::reconstruction_section(c, &rows)
    });
    let report = format!(
        "# osvp planner evaluation\n\nObjects: {}. Prior: {:?}. {} candidate views at 3 × the object radius; \
         metrics on the true mesh ({} surface samples, facing < 80°, occlusion by ray casting). \
         Regenerate with `sim_agent eval --out {}` ({:.0} s here).\n\n\
         ## α table (setraw-uni-com)\n\n{}\n\n## Planner ablation (mean over objects)\n\n{}\n\n\
         `uniform` and `random` use the number of views setraw-uni-com chose at the same α (the \
         PRV-style comparison: movement cost and metrics at matched N).\n\n\
         ### Metrics against the number of views\n\n{}\n\n## Beside the paper\n\n{}\n\nThe paper's numbers are the mean over 10 HomebrewedDB objects; ours \
         are over the objects above (pybullet's everyday objects), which differ in shape and texture, \
         so only the trends are comparable. Movement is in object radii (the paper normalises \
         objects to radius 1).\n{}\n## Findings (computed)\n\n{}\n",
        config.objects.join(", "),
        config.prior,
        config.base.views,
        config.metrics.samples,
        out.display(),
        t.elapsed().as_secs_f64(),
        ev::alpha_table(&rows),
        ev::ablation_table(&rows),
        plots,
        ev::paper_table(&rows),
        reconstruction,
        findings
    );
    std::fs::write(out.join("report.md"), &report)?;
    println!("{report}");
    println!("wrote {}/report.md and results.csv", out.display());
    Ok(())
}

/// `user:password` lines (Zenoh's dictionary format) as a map.
fn read_passwords(file: &std::path::Path) -> Result<std::collections::HashMap<String, String>> {
    let text =
        std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
    let mut map = std::collections::HashMap::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let (user, password) = line
            .split_once(':')
            .with_context(|| format!("{}:{}: expected user:password", file.display(), n + 1))?;
        map.insert(user.to_string(), password.to_string());
    }
    Ok(map)
}

/// A fresh scratch folder under the system temp dir.
fn tempfile_dir() -> Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("osvp-bench-server-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}

/// The given objects, or the installed asset objects, or the generated one.
fn default_objects(objects: Vec<String>) -> Vec<String> {
    if !objects.is_empty() {
        return objects;
    }
    let installed: Vec<String> = protocol::assets::DEFAULT_OBJECTS
        .iter()
        .filter(|o| protocol::assets::resolve(o).is_ok())
        .map(|o| o.to_string())
        .collect();
    if installed.is_empty() {
        vec![sim_agent::scene::GENERATED_OBJECT.to_string()]
    } else {
        installed
    }
}

/// A textured UV sphere of about 10 000 triangles (the renderer's benchmark object): one 512²
/// texture wrapped once around it, as a scanned object's atlas would be.
fn benchmark_object() -> protocol::Mesh {
    let mut mesh = protocol::shapes::uv_sphere(Point3::origin(), 1.0, 100, 50, [1.0; 3]);
    mesh.tex_coords = mesh
        .positions
        .iter()
        .map(|p| {
            let u = (p.y.atan2(p.x) / std::f64::consts::TAU + 0.5) as f32;
            let v = (p.z.clamp(-1.0, 1.0).acos() / std::f64::consts::PI) as f32;
            [u, 1.0 - v]
        })
        .collect();
    let texture = protocol::shapes::checker_texture(512, 16, [220, 60, 40], [40, 80, 200]);
    for m in &mut mesh.materials {
        m.texture = Some(std::sync::Arc::new(texture.clone()));
    }
    mesh
}

fn bench(repeats: usize, only: &[BenchPart]) -> Result<()> {
    let wanted = |part: BenchPart| only.is_empty() || only.contains(&part);
    if wanted(BenchPart::Render) {
        bench_render(repeats);
    }
    if wanted(BenchPart::Ik) {
        bench_ik(repeats)?;
    }
    if wanted(BenchPart::Reachability) || wanted(BenchPart::Motion) {
        bench_reachability_and_motion(repeats)?;
    }
    Ok(())
}

fn bench_render(repeats: usize) {
    // One core, 640 × 480, the object filling a typical view (radius 1 seen from 3).
    let eye = Point3::new(2.2, -1.6, 1.2);
    let mut objects = vec![("textured sphere".to_string(), benchmark_object())];
    if let Ok((mesh, up)) = sim_agent::scene::load_object("soccerball") {
        if let Ok(scene) = sim_agent::scene::Scene::free(&mesh, up, 1.0) {
            objects.push(("soccerball".to_string(), scene.object));
        }
    }
    for (name, mesh) in objects {
        let triangles = mesh.triangles.len();
        let renderer = Renderer::new(vec![(mesh, true)], [0, 0, 0], Lighting::default());
        let camera = Camera {
            intrinsics: Intrinsics::default(),
            world_from_camera: protocol::geometry::look_at(&eye, &Point3::origin(), None),
        };
        let mut times = Vec::new();
        for _ in 0..repeats * 6 {
            let t = Instant::now();
            let frame = renderer.render(&camera);
            times.push(t.elapsed().as_secs_f64() * 1e3);
            std::hint::black_box(frame);
        }
        println!(
            "render: 640x480, {name}, {triangles} textured triangles: median {:.2} ms/frame over {} frames (one core)",
            median(&times),
            times.len()
        );
    }
}

fn bench_ik(repeats: usize) -> Result<()> {
    // IK: closed form (UR5) per pose.
    let chain = robot_agent::chain::Chain::ur5();
    let options = robot_agent::ik::IkOptions::default();
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
    let poses: Vec<_> = (0..2000)
        .map(|_| {
            let q: Vec<f64> = (0..6)
                .map(|_| rand::Rng::random_range(&mut rng, -3.1..3.1))
                .collect();
            chain.fk(&q)
        })
        .collect();
    let mut per_pose = Vec::new();
    for _ in 0..repeats {
        let t = Instant::now();
        for p in &poses {
            std::hint::black_box(robot_agent::ik::solve(&chain, p, &[0.0; 6], &options));
        }
        per_pose.push(t.elapsed().as_secs_f64() * 1e6 / poses.len() as f64);
    }
    println!(
        "ik: UR5 closed form, all solutions: median {:.1} µs/pose",
        median(&per_pose)
    );
    let xarm = protocol::assets::assets_dir().join(protocol::assets::XARM6_URDF);
    if xarm.is_file() {
        let chain = robot_agent::urdf::chain_from_urdf(
            &xarm,
            &robot_agent::urdf::UrdfOptions {
                base_link: Some("link_base".into()),
                tip_link: Some("link6".into()),
                ..Default::default()
            },
        )?;
        let mut per_pose = Vec::new();
        let mut solved = 0usize;
        let mut total = 0usize;
        for _ in 0..repeats {
            let t = Instant::now();
            for _ in 0..500 {
                let q: Vec<f64> = chain
                    .joints
                    .iter()
                    .map(|j| rand::Rng::random_range(&mut rng, j.lower.max(-3.1)..j.upper.min(3.1)))
                    .collect();
                let seed: Vec<f64> = q
                    .iter()
                    .map(|v| v + rand::Rng::random_range(&mut rng, -0.3..0.3))
                    .collect();
                let sols = robot_agent::ik::solve(&chain, &chain.fk(&q), &seed, &options);
                solved += usize::from(!sols.is_empty());
                total += 1;
            }
            per_pose.push(t.elapsed().as_secs_f64() * 1e6 / 500.0);
        }
        println!(
            "ik: xArm6 numeric (seed within 0.3 rad): median {:.0} µs/pose, solved {solved}/{total}",
            median(&per_pose)
        );
    }
    Ok(())
}

fn bench_reachability_and_motion(repeats: usize) -> Result<()> {
    // Reachability and motion at the realistic layout.
    let cell = Workcell::new(WorkcellConfig::ur5_default("generated"))?;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let mut times = Vec::new();
    let mut reach = None;
    for _ in 0..repeats {
        let r = pool.install(|| cell.reachability());
        times.push(r.elapsed.as_secs_f64() * 1e3);
        reach = Some(r);
    }
    let reach = reach.context("no reachability run")?;
    println!(
        "reachability: UR5, object radius 0.1 m at 0.5 m, 144 views: {} reachable, median {:.1} ms (one core)",
        reach.count(),
        median(&times)
    );
    // Visit the reachable views in index order from home, choosing at each the IK solution
    // nearest the current joints, as the agent does.
    let targets: Vec<_> = cell
        .view_space
        .views
        .iter()
        .zip(&reach.views)
        .filter(|(_, r)| r.joints.is_some())
        .map(|(v, _)| v.world_from_camera)
        .collect();
    let planner = robot_agent::motion::MotionPlanner::new(
        &cell.checker,
        robot_agent::motion::MotionConfig::default(),
        Some((cell.view_space.center, cell.safety_radius)),
    );
    let mut plan_ms = Vec::new();
    let mut methods = std::collections::BTreeMap::new();
    let mut failures = 0;
    let mut current = cell.arm.home.clone();
    let (mut joint_total, mut cartesian_total, mut duration_total) = (0.0, 0.0, 0.0);
    let mut rest_total = 0.0;
    let mut solve_ms = Vec::new();
    for target in &targets {
        let t = Instant::now();
        match planner.plan_to_camera_pose(&current, target) {
            Ok((goal, m)) => {
                *methods.entry(format!("{:?}", m.method)).or_insert(0usize) += 1;
                joint_total += m.joint_length;
                cartesian_total += m.cartesian_length;
                duration_total += m.duration;
                rest_total += m.timing.rest_to_rest_s;
                solve_ms.extend(m.timing.solve.map(|s| s.solve_s * 1e3));
                current = goal;
            }
            Err(e) => {
                failures += 1;
                eprintln!("motion failed: {e}");
            }
        }
        plan_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    println!(
        "motion totals over {} views: joint {joint_total:.1} rad, camera {cartesian_total:.2} m, duration {duration_total:.1} s (rest-to-rest per segment {rest_total:.1} s)",
        targets.len()
    );
    println!(
        "time-optimal timing: cone program on {} motions, solve median {:.2} ms",
        solve_ms.len(),
        if solve_ms.is_empty() {
            0.0
        } else {
            median(&solve_ms)
        }
    );
    println!(
        "motion: {} view-to-view motions: median {:.2} ms, methods {methods:?}, failures {failures}",
        plan_ms.len(),
        median(&plan_ms)
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn error_of(args: &[&str]) -> String {
        match Cli::try_parse_from(args) {
            Ok(_) => panic!("{args:?} parsed"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn closed_choices_reject_typos_listing_the_choices() {
        let err = error_of(&["sim_agent", "bench", "--only", "render,rendr"]);
        assert!(err.contains("reachability"), "{err}");
        let err = error_of(&["sim_agent", "eval", "--planners", "setraw,unifrom"]);
        assert!(err.contains("setraw-uni-com"), "{err}");
        let err = error_of(&["sim_agent", "eval", "--prior", "hul"]);
        assert!(err.contains("oracle") && err.contains("hull"), "{err}");
    }

    #[test]
    fn secrets_never_come_from_argv() {
        let err = error_of(&[
            "sim_agent",
            "diffusion-worker",
            "--world",
            "w",
            "--password",
            "secret",
        ]);
        assert!(err.contains("--password"), "{err}");
    }

    #[test]
    fn connect_takes_comma_lists_and_repeats() {
        let Ok(cli) = Cli::try_parse_from([
            "sim_agent",
            "fleet",
            "--out",
            "o",
            "--connect",
            "tcp/a:1,tcp/b:2",
            "--connect",
            "tcp/c:3",
        ]) else {
            panic!("fleet flags");
        };
        let Command::Fleet { connect, .. } = cli.command else {
            panic!("not fleet");
        };
        assert_eq!(connect.connect, ["tcp/a:1", "tcp/b:2", "tcp/c:3"]);
    }
}
