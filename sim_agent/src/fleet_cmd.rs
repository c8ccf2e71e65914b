//! `sim_agent fleet` and `demo`: the simulated fleet with progress bars and a summary, the
//! in-process server and worker of the demo, and the signals that end them. Part of the
//! `sim_agent` binary.

use std::time::Instant;

use anyhow::{Context, Result};
use planner_server::live_view::LiveView;
use protocol::numeric::median;
use robot_agent::agent::ProgressHook;
use sim_agent::diffusion_worker::{start_worker, WorkerConfig};
use sim_agent::fleet::{FleetConfig, RobotSummary};

/// What ends a long-running command: its work, or a signal.
pub(crate) enum Event {
    /// The work is over.
    Done(Result<()>),
    /// SIGINT (Ctrl-C) or SIGTERM.
    Interrupted,
}

/// A channel that gets [`Event::Interrupted`] on every SIGINT / SIGTERM (and its sender, for
/// the work's [`Event::Done`]).
pub(crate) fn interrupts() -> Result<(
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
pub(crate) fn finish_or_interrupt(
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
pub(crate) fn fleet(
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
    // The job record's movement cost is the latest revision's remainder (the protocol's
    // `Replanned.movement_cost`), so the table says which rows are remainders.
    let replanned: Vec<String> = results
        .iter()
        .filter(|r| r.error.is_none() && r.path_replans > 0)
        .map(|r| {
            let n = r.path_replans;
            format!("{} ({n} re-plan{})", r.robot, if n == 1 { "" } else { "s" })
        })
        .collect();
    if !replanned.is_empty() {
        println!(
            "movement of a re-planned job: the latest remainder's, from where the arm stood: {}",
            replanned.join(", ")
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

/// The simulated world's priority (`--world-nice`): the global rayon pool, where the arms'
/// parallel rendering runs, at `nice` before anything uses it; the value for the robots'
/// threads, or `None` for 0.
pub(crate) fn lower_world_priority(nice: i32) -> Option<i32> {
    if nice <= 0 {
        return None;
    }
    if let Err(e) = sim_agent::world_priority::lower_global_pool(nice) {
        tracing::warn!("the simulated world's pool keeps its priority: {e}");
    }
    Some(nice)
}

/// Server, simulated worker and fleet in one process, each with its own Zenoh session.
pub(crate) fn demo(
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
        out.join(sim_agent::fleet::WORLD_DIR),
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
