//! `planner_server`: the offline planner (`plan`), the stage benchmark (`bench`), the planning
//! server (`serve`), monitoring (`status`) and the generative worker (`worker`).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use planner_server::covering::CoverageRule;
use planner_server::live_view::LiveViewArgs;
use planner_server::plan::{plan_mesh, Plan, PlanConfig};
use planner_server::planners::PlannerKind;
use protocol::assets::{self, UpAxis};
use protocol::client::args::{ConnectArgs, PasswordArgs};

#[derive(Parser)]
#[command(
    name = "planner_server",
    version,
    about = "DM-OSVP++ one-shot view planning"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Plan the views and path for one mesh, offline.
    Plan(PlanArgs),
    /// Time every stage on the asset objects and print a table.
    Bench(BenchArgs),
    /// Run the planning server (a Zenoh router) until interrupted.
    Serve(ServeArgs),
    /// Print the server's JSON status (or any monitoring key).
    Status(StatusArgs),
    /// A generative worker: serves proxy requests with a command (any image-to-3D model) or
    /// the simulation's oracle.
    Worker(WorkerArgs),
}

#[derive(clap::Args)]
struct WorkerArgs {
    #[command(flatten)]
    connect: ConnectArgs,
    /// The command run per request through `sh -c`, with OSVP_INPUT, OSVP_OUTPUT, OSVP_JOB and
    /// OSVP_SLOT set (see README, "Writing a generative worker").
    #[arg(
        long,
        conflicts_with = "oracle_world",
        required_unless_present = "oracle_world"
    )]
    exec: Option<String>,
    /// Simulation only: answer with the degraded true object of each robot from the fleet's
    /// `{out}/world` folder instead of running a command.
    #[arg(long)]
    oracle_world: Option<PathBuf>,
    /// Oracle: simulated inference time per request (ms).
    #[arg(long, default_value_t = 200)]
    delay_ms: u64,
    /// Requests run at once (e.g. one per GPU; OSVP_SLOT tells the command which).
    #[arg(long, default_value_t = 1)]
    slots: u32,
    /// Worker id (its username under access control).
    #[arg(long, default_value = "gpu-worker")]
    id: String,
    /// Longest run of one request (e.g. 1800s, 30m); its process group is killed after it.
    #[arg(long, default_value = "1800s", value_parser = planner_server::worker::parse_duration)]
    timeout: std::time::Duration,
    /// Longest time between two progress replies to the server.
    #[arg(long, default_value = "2s", value_parser = planner_server::worker::parse_duration)]
    heartbeat: std::time::Duration,
    /// Meshes whose mean silhouette IoU on the reference views is below this are refused.
    #[arg(long)]
    min_iou: Option<f64>,
    /// Where the per-request folders are made [default: the system's temporary directory].
    #[arg(long)]
    work_dir: Option<PathBuf>,
    /// Keep the per-request folders (to debug a model's wrapper).
    #[arg(long)]
    keep: bool,
    /// The worker's password (its username is --id).
    #[command(flatten)]
    password: PasswordArgs,
}

#[derive(clap::Args)]
struct ServeArgs {
    /// Server configuration file (TOML, the fields of `ServerConfig`); flags override it.
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// Zenoh endpoints to listen on, comma-separated or repeated [default: tcp/127.0.0.1:7447].
    #[arg(long, value_name = "ENDPOINT", value_delimiter = ',')]
    listen: Vec<String>,
    /// Zenoh endpoints of other servers' routers to join, comma-separated or repeated (servers
    /// of one network share the robots; give each its own --server-id or state dir).
    #[arg(long, value_name = "ENDPOINT", value_delimiter = ',')]
    connect: Vec<String>,
    /// This server's id [default: drawn once per state dir].
    #[arg(long)]
    server_id: Option<String>,
    /// PEM certificate for `tls/` endpoints (with --tls-private-key).
    #[arg(long, requires = "tls_private_key")]
    tls_certificate: Option<std::path::PathBuf>,
    /// PEM private key of --tls-certificate.
    #[arg(long, requires = "tls_certificate")]
    tls_private_key: Option<std::path::PathBuf>,
    /// PEM root CA that other servers' certificates are checked against (`tls/` in --connect).
    #[arg(long, requires = "tls_certificate")]
    tls_root_ca: Option<std::path::PathBuf>,
    /// The store and the dataset archive [default: osvp-state].
    #[arg(long)]
    state_dir: Option<std::path::PathBuf>,
    /// Concurrent proxy builds [default: 1].
    #[arg(long)]
    gpu_slots: Option<usize>,
    /// Threads of the planning pool (covering and path) [default: one per core].
    #[arg(long, alias = "workers")]
    planning_threads: Option<usize>,
    /// Unfinished jobs accepted at once; beyond it hellos get "busy" [default: 64].
    #[arg(long)]
    max_active_jobs: Option<usize>,
    /// α of the covering [default: 6].
    #[arg(long)]
    alpha: Option<f64>,
    /// Candidate views [default: 144].
    #[arg(long)]
    views: Option<usize>,
    /// How long a generative worker may take for one proxy (e.g. 31m) [default: 31m].
    #[arg(long, value_parser = planner_server::worker::parse_duration)]
    worker_timeout: Option<std::time::Duration>,
    /// How long a worker may go without a progress report before its request is retried
    /// elsewhere [default: 60s].
    #[arg(long, value_parser = planner_server::worker::parse_duration)]
    worker_stall_timeout: Option<std::time::Duration>,
    /// Serve a non-loopback address without `[access]` and TLS (an open network: anyone on it
    /// can act as a robot, a worker or a server).
    #[arg(long)]
    insecure: bool,
    #[command(flatten)]
    live: LiveViewArgs,
}

#[derive(clap::Args)]
struct StatusArgs {
    #[command(flatten)]
    connect: ConnectArgs,
    /// Key expression to query.
    #[arg(long, default_value = "osvp/server/*/status")]
    key: String,
    /// Username, for a server with access control (a monitor's); its password comes from
    /// --password-file or OSVP_PASSWORD.
    #[arg(long)]
    user: Option<String>,
    #[command(flatten)]
    password: PasswordArgs,
}

#[derive(Args)]
struct PlannerFlags {
    /// Multi-view constraint α.
    #[arg(long, default_value_t = 6.0)]
    alpha: f64,
    /// Planner variant.
    #[arg(long, value_enum, ignore_case = true, default_value_t = PlannerKind::default())]
    planner: PlannerKind,
    /// Candidate views on the hemisphere.
    #[arg(long, default_value_t = 144)]
    views: usize,
    /// View sphere radius / object size.
    #[arg(long, default_value_t = 3.0)]
    radius_factor: f64,
    /// Voxels per axis.
    #[arg(long, default_value_t = 50)]
    grid: usize,
    /// Surface samples drawn from the mesh.
    #[arg(long, default_value_t = 500_000)]
    samples: usize,
    /// Points seen by at most this many candidates carry no constraint (public code: 20).
    #[arg(long, default_value_t = 20)]
    min_views: usize,
    /// N for the uniform and random planners.
    #[arg(long)]
    num_views: Option<usize>,
    /// Seed for sampling and the random planner.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Time limit per solver call, seconds.
    #[arg(long, default_value_t = 60.0)]
    time_limit: f64,
    /// Back-face test angle in degrees; 0 turns the test off.
    #[arg(long, default_value_t = 90.0)]
    max_incidence: f64,
    /// How points without a covering row are seen (off: the paper's model).
    #[arg(long, value_enum, default_value_t = CoverageRule::default())]
    coverage: CoverageRule,
}

impl PlannerFlags {
    fn config(&self) -> PlanConfig {
        PlanConfig {
            alpha: self.alpha,
            planner: self.planner,
            views: self.views,
            radius_factor: self.radius_factor,
            grid: self.grid,
            samples: self.samples,
            min_views: self.min_views,
            num_views: self.num_views,
            seed: self.seed,
            time_limit: self.time_limit,
            max_incidence_deg: (self.max_incidence > 0.0).then_some(self.max_incidence),
            coverage: self.coverage,
            ..PlanConfig::default()
        }
    }
}

#[derive(Args)]
struct PlanArgs {
    /// Mesh file (OBJ, PLY, GLB/glTF, URDF) or the name of a fetched asset object.
    #[arg(long)]
    mesh: String,
    #[command(flatten)]
    flags: PlannerFlags,
    /// Start view index (default: the candidate nearest (0, −0.866, 0.5)).
    #[arg(long)]
    start_view: Option<usize>,
    /// Views already captured, fixed into the selection.
    #[arg(long, value_delimiter = ',')]
    fixed_views: Vec<usize>,
    /// Up axis of the mesh file (asset names know theirs).
    #[arg(long, value_enum)]
    up: Option<UpFlag>,
    /// Keep the mesh's own coordinates instead of normalising (centroid to origin, radius 1).
    #[arg(long)]
    no_normalize: bool,
    /// Output plan.json.
    #[arg(long)]
    out: PathBuf,
    /// Also write the plan's scene as GLB: mesh, candidate markers, selected frusta, path.
    #[arg(long)]
    glb: Option<PathBuf>,
    #[command(flatten)]
    live: LiveViewArgs,
}

/// The up axis of a mesh file.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum UpFlag {
    /// z up (the world's).
    Z,
    /// y up (glTF, many OBJ exporters).
    Y,
}

#[derive(Args)]
struct BenchArgs {
    /// Asset objects (names) or mesh files.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "duck,soccerball,mug,jenga,tray,blob0"
    )]
    objects: Vec<String>,
    /// α values.
    #[arg(long, value_delimiter = ',', default_value = "1,6,10,15")]
    alphas: Vec<f64>,
    /// Repetitions per case (the median is reported).
    #[arg(long, default_value_t = 3)]
    runs: usize,
    /// Threads of the planning pool (1 = the one-core figure).
    #[arg(long, alias = "threads", default_value_t = 1)]
    planning_threads: usize,
    #[command(flatten)]
    flags: PlannerFlags,
}

fn load(name: &str, up: Option<UpFlag>) -> Result<(protocol::Mesh, UpAxis)> {
    let (path, default_up) = assets::resolve(name).map_err(anyhow::Error::msg)?;
    let up = match up {
        Some(UpFlag::Y) => UpAxis::Y,
        Some(UpFlag::Z) => UpAxis::Z,
        None => default_up,
    };
    let mesh = protocol::mesh_io::load_mesh(&path)?;
    Ok((mesh, up))
}

fn run_plan(args: PlanArgs) -> Result<()> {
    let view = args.live.open("osvp-plan")?;
    let (mesh, up) = load(&args.mesh, args.up)?;
    let mut cfg = args.flags.config();
    cfg.start_view = args.start_view;
    cfg.fixed_views = args.fixed_views;
    let plan = plan_mesh(&mesh, up.z_up_from_model(), !args.no_normalize, &cfg)?;
    let json = serde_json::to_string_pretty(&plan)?;
    write_atomically(&args.out, json.as_bytes())?;
    if args.glb.is_some() || view.is_some() {
        // The same transform plan_mesh applied (it is also in plan.json).
        let world_from_mesh = if args.no_normalize {
            nalgebra::Similarity3::from_parts(
                nalgebra::Translation3::identity(),
                up.z_up_from_model(),
                1.0,
            )
        } else {
            planner_server::plan::normalization(&mesh, up.z_up_from_model())?
        };
        let mesh_in_world = mesh.transformed(&world_from_mesh);
        if let Some(glb) = &args.glb {
            let scene = planner_server::scene_export::PlanScene::new(&plan, &mesh_in_world)?;
            write_atomically(glb, &scene.to_glb()?)?;
        }
        if let Some(view) = &view {
            view.log_plan(&mesh_label(&args.mesh), &plan, Some(&mesh_in_world));
            view.flush();
        }
    }
    print_summary(&plan);
    Ok(())
}

/// The live view's name for a planned mesh: its file stem (an asset name is its own).
fn mesh_label(mesh: &str) -> String {
    std::path::Path::new(mesh)
        .file_stem()
        .map_or_else(|| "plan".to_string(), |s| s.to_string_lossy().to_string())
}

/// Writes `bytes` to a temporary file beside `path` and renames it over `path`, so a reader
/// sees the old file or the whole new one.
fn write_atomically(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write as _;
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(std::path::Path::new("."));
    let mut builder = tempfile::Builder::new();
    // As `std::fs::write` creates files (0o666 less the umask), not owner-only.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        builder.permissions(std::fs::Permissions::from_mode(0o666));
    }
    let mut tmp = builder
        .tempfile_in(dir)
        .with_context(|| format!("creating a temporary file in {}", dir.display()))?;
    tmp.write_all(bytes)
        .with_context(|| format!("writing {}", tmp.path().display()))?;
    tmp.persist(path)
        .with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
}

fn print_summary(plan: &Plan) {
    let t = &plan.timings_ms;
    println!(
        "view space: {} candidates, min separation {:.2}°",
        plan.candidates.len(),
        plan.view_min_separation_deg
    );
    println!(
        "planner {} α={} β={:.1}: {} views selected ({} for coverage only), movement cost {:.3}, {} surface points ({} constrained, {} coverage-only)",
        plan.planner,
        plan.alpha,
        plan.beta,
        plan.selected.len(),
        plan.coverage_views.len(),
        plan.movement_cost,
        plan.surface_points,
        plan.constrained_points,
        plan.coverage_points
    );
    println!(
        "time [ms]: surface {:.1}, visibility {:.1}, complexity {:.1}, covering {:.1}, path {:.1}, total {:.1} (view space {:.1})",
        t.surface, t.visibility, t.complexity, t.covering, t.path, t.total, t.view_space
    );
    println!(
        "optimality: covering gap {}, path gap {} ({}), β certified: {}",
        plan.optimality.covering_gap,
        plan.optimality.path_gap,
        plan.optimality.path_method,
        plan.optimality.beta_certified
    );
    if let Some(c) = &plan.covering {
        println!("covering: incumbent at {:.1} ms, proof at {:.1} ms, {} HiGHS calls, {} rows after reduction", c.time_to_incumbent_ms, c.time_to_proof_ms, c.solver_calls, c.reduced_rows);
    }
}

fn run_bench(args: BenchArgs) -> Result<()> {
    if args.runs == 0 {
        bail!("--runs must be at least 1");
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.planning_threads.max(1))
        .build()?;
    let cases = args.objects.len() * args.alphas.len();
    let bar = indicatif::ProgressBar::new((cases * args.runs) as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut rows = Vec::new();
    // Warm the per-process view-space cache so it is not charged to the first case.
    let t_vs = Instant::now();
    planner_server::view_space::hemisphere_directions(args.flags.views)?;
    let view_space_ms = t_vs.elapsed().as_secs_f64() * 1e3;
    for object in &args.objects {
        let (mesh, up) = load(object, None)?;
        for &alpha in &args.alphas {
            let mut cfg = args.flags.config();
            cfg.alpha = alpha;
            let mut samples: Vec<Plan> = Vec::new();
            for _ in 0..args.runs {
                bar.set_message(format!("{object} α={alpha}"));
                let plan = pool.install(|| plan_mesh(&mesh, up.z_up_from_model(), true, &cfg))?;
                samples.push(plan);
                bar.inc(1);
            }
            rows.push((object.clone(), alpha, samples));
        }
    }
    bar.finish_and_clear();
    println!("Stage medians over {} runs, {} thread(s), planner {}, coverage rule {}, {} views, grid {}³ (view space solved once per process: {:.0} ms)\n", args.runs, args.planning_threads, args.flags.planner, args.flags.coverage, args.flags.views, args.flags.grid, view_space_ms);
    println!("| object | α | points | constrained | coverage-only | views (coverage) | β | move cost | surface ms | visibility ms | complexity ms | covering ms | incumbent ms | proof ms | path ms | total ms | cov gap | path gap |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (object, alpha, samples) in &rows {
        let med = |f: &dyn Fn(&Plan) -> f64| {
            protocol::numeric::median(&samples.iter().map(f).collect::<Vec<_>>())
        };
        let p = &samples[0];
        println!(
            "| {object} | {alpha} | {} | {} | {} | {} ({}) | {:.1} | {:.2} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {} | {} |",
            p.surface_points,
            p.constrained_points,
            p.coverage_points,
            p.selected.len(),
            p.coverage_views.len(),
            p.beta,
            p.movement_cost,
            med(&|p| p.timings_ms.surface),
            med(&|p| p.timings_ms.visibility),
            med(&|p| p.timings_ms.complexity),
            med(&|p| p.timings_ms.covering),
            med(&|p| p.covering.as_ref().map_or(f64::NAN, |c| c.time_to_incumbent_ms)),
            med(&|p| p.covering.as_ref().map_or(f64::NAN, |c| c.time_to_proof_ms)),
            med(&|p| p.timings_ms.path),
            med(&|p| p.timings_ms.total),
            p.optimality.covering_gap,
            p.optimality.path_gap,
        );
    }
    print_spread(&rows);
    Ok(())
}

/// Per case the p50 / p99 / max over its runs of the whole plan and of covering + path, then
/// the same over every run of every case, and how many cases are proven optimal in every run.
fn print_spread(rows: &[(String, f64, Vec<Plan>)]) {
    use protocol::numeric::percentile;
    let spread = |v: &[f64]| {
        format!(
            "{:.1} / {:.1} / {:.1}",
            percentile(v, 0.5),
            percentile(v, 0.99),
            percentile(v, 1.0)
        )
    };
    let total = |p: &Plan| p.timings_ms.total;
    let solve = |p: &Plan| p.timings_ms.covering + p.timings_ms.path;
    let proof = |p: &Plan| p.covering.as_ref().map_or(f64::NAN, |c| c.time_to_proof_ms);
    println!("\n| object | α | total ms p50 / p99 / max | covering + path ms p50 / p99 / max | covering to proof ms p50 / p99 / max | proven runs |");
    println!("|---|---|---|---|---|---|");
    let (mut all_total, mut all_solve, mut all_proof) = (Vec::new(), Vec::new(), Vec::new());
    let mut proven_cases = 0;
    for (object, alpha, samples) in rows {
        let t: Vec<f64> = samples.iter().map(total).collect();
        let s: Vec<f64> = samples.iter().map(solve).collect();
        let c: Vec<f64> = samples.iter().map(proof).collect();
        let proven = samples.iter().filter(|p| p.proven()).count();
        proven_cases += usize::from(proven == samples.len());
        println!(
            "| {object} | {alpha} | {} | {} | {} | {proven} of {} |",
            spread(&t),
            spread(&s),
            spread(&c),
            samples.len()
        );
        all_total.extend(t);
        all_solve.extend(s);
        all_proof.extend(c);
    }
    println!(
        "| all {} cases | | {} | {} | {} | {proven_cases} cases proven in every run |",
        rows.len(),
        spread(&all_total),
        spread(&all_solve),
        spread(&all_proof)
    );
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            // The highs crate logs "HiGHS emitted a warning: Highs_run" for every solve that
            // stops at its time limit; the planner reports those itself (gaps, a warning).
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,highs=error".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Plan(args) => run_plan(args),
        Command::Bench(args) => run_bench(args),
        Command::Serve(args) => run_serve(args),
        Command::Status(args) => run_status(args),
        Command::Worker(args) => run_worker(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            // One line with the whole cause chain; no backtrace for user errors.
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run_serve(args: ServeArgs) -> Result<()> {
    let mut config = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            toml::from_str::<planner_server::server::ServerConfig>(&text)
                .with_context(|| format!("parsing {}", path.display()))?
        }
        None => planner_server::server::ServerConfig::default(),
    };
    if !args.listen.is_empty() {
        config.listen = args.listen;
    }
    if !args.connect.is_empty() {
        config.connect = args.connect;
    }
    if let Some(v) = args.state_dir {
        config.state_dir = v;
    }
    if let Some(v) = args.server_id {
        config.server_id = Some(v);
    }
    if let (Some(certificate), Some(private_key)) = (args.tls_certificate, args.tls_private_key) {
        config.tls = Some(planner_server::server::access::TlsConfig {
            certificate,
            private_key,
            root_ca: args.tls_root_ca,
        });
    }
    if let Some(v) = args.gpu_slots {
        config.gpu_slots = v;
    }
    if let Some(v) = args.max_active_jobs {
        config.max_active_jobs = v;
    }
    if let Some(v) = args.alpha {
        config.plan.alpha = v;
    }
    if let Some(v) = args.views {
        config.plan.views = v;
    }
    if let Some(n) = args.planning_threads {
        config.planning_threads = n;
    }
    if let Some(d) = args.worker_timeout {
        config.worker_timeout_ms = d.as_millis() as u64;
    }
    if let Some(d) = args.worker_stall_timeout {
        config.worker_stall_timeout_ms = d.as_millis() as u64;
    }
    if args.insecure {
        config.insecure = true;
    }
    let listen = config.listen.clone();
    let view_space = (config.plan.views, config.plan.radius_factor);
    let view = args.live.open("osvp-serve")?;
    let server = planner_server::server::start(config)?;
    tracing::info!("planning server listening on {listen:?}");
    // With a live view, a thread watches the jobs from outside the server until a signal.
    let observer =
        view.map(|v| planner_server::live_view::JobObserver::new(v, Some(view_space), true));
    let stopping = std::sync::atomic::AtomicBool::new(false);
    let signal = std::thread::scope(|scope| {
        if let Some(mut observer) = observer {
            let (server, stopping) = (&server, &stopping);
            scope.spawn(move || {
                while !stopping.load(std::sync::atomic::Ordering::SeqCst) {
                    observer.observe(&server.jobs());
                    std::thread::sleep(std::time::Duration::from_millis(250));
                }
            });
        }
        let signal = wait_for_shutdown_signal();
        stopping.store(true, std::sync::atomic::Ordering::SeqCst);
        signal
    })?;
    tracing::info!("{signal}: stopping");
    // Every commit is already durable: stopping undeclares the token and closes the session.
    server.stop();
    Ok(())
}

/// Blocks until SIGINT or SIGTERM; returns which.
fn wait_for_shutdown_signal() -> Result<&'static str> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    runtime
        .block_on(async {
            let mut term =
                tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
            tokio::select! {
                r = tokio::signal::ctrl_c() => r.map(|()| "SIGINT"),
                _ = term.recv() => Ok("SIGTERM"),
            }
        })
        .context("waiting for a shutdown signal")
}

fn run_worker(args: WorkerArgs) -> Result<()> {
    use planner_server::worker::{self, exec::ExecConfig, oracle::OracleConfig, Backend};
    let backend = match (&args.exec, &args.oracle_world) {
        (Some(command), _) => {
            let mut e = ExecConfig::new(command);
            e.timeout = args.timeout;
            e.keep = args.keep;
            if let Some(dir) = &args.work_dir {
                e.work_dir = dir.clone();
            }
            Backend::Exec(e)
        }
        (None, Some(world)) => {
            let mut o = OracleConfig::new(world.clone());
            o.delay = std::time::Duration::from_millis(args.delay_ms);
            Backend::Oracle(o)
        }
        (None, None) => bail!("give --exec COMMAND (or --oracle-world DIR in simulation)"),
    };
    let mut config = worker::WorkerConfig::new(args.connect.connect, &args.id, backend);
    config.slots = args.slots;
    config.heartbeat = args.heartbeat;
    config.tls_root_ca = args.connect.tls_root_ca;
    if let Some(v) = args.min_iou {
        config.registration.min_iou = v;
    }
    config.password = args.password.password()?;
    let id = config.id.clone();
    let backend = config.backend.name();
    let slots = config.slots;
    let worker = worker::start(config)?;
    tracing::info!("generative worker {id} serving ({backend}, {slots} slot(s))");
    // Serve until the process is stopped (a lost worker's requests are retried elsewhere).
    loop {
        std::thread::sleep(std::time::Duration::from_secs(3600));
        let _ = &worker;
    }
}

fn run_status(args: StatusArgs) -> Result<()> {
    use zenoh::Wait;
    let password = match &args.user {
        Some(user) => Some(args.password.password()?.with_context(|| {
            format!("--user {user} needs a password: --password-file FILE or OSVP_PASSWORD")
        })?),
        None => None,
    };
    let credentials = args.user.as_deref().zip(password.as_deref());
    let entries = args.connect.entries(credentials)?;
    let mut config = zenoh::Config::default();
    for (key, value) in entries {
        config
            .insert_json5(key, &value)
            .map_err(anyhow::Error::from_boxed)?;
    }
    let session = zenoh::open(config)
        .wait()
        .map_err(anyhow::Error::from_boxed)?;
    let replies = session
        .get(&args.key)
        .timeout(std::time::Duration::from_secs(5))
        .wait()
        .map_err(anyhow::Error::from_boxed)?;
    let mut any = false;
    while let Ok(reply) = replies.recv() {
        match reply.result() {
            Ok(sample) => {
                any = true;
                println!(
                    "{}",
                    status_line(sample.key_expr().as_str(), &sample.payload().to_bytes())
                );
            }
            Err(e) => eprintln!(
                "error reply: {}",
                String::from_utf8_lossy(&e.payload().to_bytes())
            ),
        }
    }
    let _ = session.close().wait();
    if !any {
        anyhow::bail!("no reply on {} from {:?}", args.key, args.connect.connect);
    }
    Ok(())
}

/// One reply as one JSON line: `{"key": KEY, "value": VALUE}`, VALUE the reply's JSON (a
/// payload that is not JSON becomes a string), so `jq` reads the output line by line.
fn status_line(key: &str, payload: &[u8]) -> String {
    let value = serde_json::from_slice::<serde_json::Value>(payload)
        .unwrap_or_else(|_| serde_json::Value::String(String::from_utf8_lossy(payload).into()));
    serde_json::json!({ "key": key, "value": value }).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_lines_are_json_objects_with_key_and_value() {
        let line = status_line("osvp/server/s1/status", br#"{"jobs": 2}"#);
        let v: serde_json::Value = serde_json::from_str(&line).expect("json line");
        assert_eq!(v["key"], "osvp/server/s1/status");
        assert_eq!(v["value"]["jobs"], 2);
        assert!(!line.contains('\n'));
        let text = status_line("k", b"not json");
        let v: serde_json::Value = serde_json::from_str(&text).expect("json line");
        assert_eq!(v["value"], "not json");
    }

    #[test]
    fn closed_choices_reject_typos_listing_the_choices() {
        let err = match Cli::try_parse_from([
            "planner_server",
            "plan",
            "--mesh",
            "m",
            "--out",
            "o",
            "--planner",
            "setrw",
        ]) {
            Ok(_) => panic!("a typo parsed"),
            Err(e) => e.to_string(),
        };
        assert!(err.contains("setraw-uni-com"), "{err}");
        assert!(Cli::try_parse_from([
            "planner_server",
            "plan",
            "--mesh",
            "m",
            "--out",
            "o",
            "--up",
            "x"
        ])
        .is_err());
        assert!(Cli::try_parse_from(["planner_server", "status", "--password", "p"]).is_err());
    }

    #[test]
    fn serve_takes_comma_lists_and_the_old_thread_flag() {
        let Ok(cli) = Cli::try_parse_from([
            "planner_server",
            "serve",
            "--connect",
            "tcp/a:1,tcp/b:2",
            "--connect",
            "tcp/c:3",
            "--workers",
            "2",
        ]) else {
            panic!("serve flags");
        };
        let Command::Serve(args) = cli.command else {
            panic!("not serve");
        };
        assert_eq!(args.connect, ["tcp/a:1", "tcp/b:2", "tcp/c:3"]);
        assert_eq!(args.planning_threads, Some(2));
    }
}
