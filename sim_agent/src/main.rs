//! `sim_agent`: the simulated world's command line.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use planner_server::live_view::LiveViewArgs;
use protocol::client::args::{ConnectArgs, PasswordArgs};
use protocol::Intrinsics;
use sim_agent::diffusion_worker::{start_worker, WorkerConfig};
use sim_agent::fleet::FleetConfig;
use sim_agent::free_camera::{render_dataset, RenderOptions};
use sim_agent::workcell::{Workcell, WorkcellConfig};

mod fleet_cmd;
mod micro_bench;
use fleet_cmd::{demo, finish_or_interrupt, fleet, interrupts, lower_world_priority, Event};
use micro_bench::{bench, BenchPart};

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
