//! The generative worker (`planner_server worker`): one Zenoh client that serves proxy
//! requests with a backend — [`exec`] (any image-to-3D program, run per request) or
//! [`oracle`] (the simulation's true object, degraded) — in up to `slots` requests at once.
//!
//! Per request (a `ProxyRequest` query on `osvp/worker/{id}/proxy`) the worker waits for a
//! free slot, runs the backend, registers the mesh into the world when it comes in the
//! model's own frame ([`crate::registration`]), measures its silhouette IoU against the
//! reference masks, and answers with `ProxyReply` (or `Error`). While it waits and runs it
//! answers `ProxyProgress` at least every `heartbeat`, so the server tells a slow worker from a
//! dead one. A `ProxyCancel` query on `osvp/worker/{id}/cancel` stops a job (the exec backend
//! kills its command's process group); `osvp/worker/{id}/info` answers `WorkerInfo` (slots).

pub mod exec;
pub mod oracle;

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::Point3;
use protocol::messages::{self, ErrorKind, Message, PosedCapture};
use protocol::Mesh;
use tokio::sync::watch;
use zenoh::Wait;

use crate::registration::{register, silhouette_iou, RefView, RegistrationConfig};

/// Worker options.
#[derive(Clone, Debug)]
pub struct WorkerConfig {
    /// Zenoh endpoints of the servers' routers.
    pub connect: Vec<String>,
    /// Worker id (one key chunk; also its username under access control).
    pub id: String,
    /// Requests run at once (e.g. one per GPU).
    pub slots: u32,
    /// What builds the meshes.
    pub backend: Backend,
    /// Password of the worker's id, for a server with access control.
    pub password: Option<String>,
    /// PEM root CA of the servers' certificates, for `tls/` endpoints.
    pub tls_root_ca: Option<PathBuf>,
    /// Longest time between two progress replies while a request waits or runs.
    pub heartbeat: Duration,
    /// Registration of meshes in the model's frame, and the IoU threshold for all meshes.
    pub registration: RegistrationConfig,
    /// How long to wait for a router at start.
    pub patience: Duration,
}

impl WorkerConfig {
    /// One slot, a progress reply every 2 s, the default registration.
    pub fn new(connect: Vec<String>, id: &str, backend: Backend) -> Self {
        Self {
            connect,
            id: id.into(),
            slots: 1,
            backend,
            password: None,
            tls_root_ca: None,
            heartbeat: Duration::from_secs(2),
            registration: RegistrationConfig::default(),
            patience: Duration::from_secs(60),
        }
    }
}

/// The backend of a worker.
#[derive(Clone, Debug)]
pub enum Backend {
    /// Run a command per request (see [`exec`]).
    Exec(exec::ExecConfig),
    /// The simulation's true object, degraded (see [`oracle`]).
    Oracle(oracle::OracleConfig),
}

impl Backend {
    /// The backend's name (`exec`, `oracle`).
    pub fn name(&self) -> &'static str {
        match self {
            Backend::Exec(_) => "exec",
            Backend::Oracle(_) => "oracle",
        }
    }
}

/// Which frame a backend's mesh is in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MeshFrame {
    /// The world frame (metres, z up): used as it is.
    World,
    /// The model's own canonical frame: registered into the world.
    Model,
}

/// What a backend produced.
#[derive(Clone, Debug)]
pub struct BackendMesh {
    /// The mesh.
    pub mesh: Mesh,
    /// Its frame.
    pub frame: MeshFrame,
}

/// One request as a backend sees it.
pub struct JobContext<'a> {
    /// Job id.
    pub job: &'a str,
    /// Robot id.
    pub robot: &'a str,
    /// Localized object centre (world, m).
    pub center: [f64; 3],
    /// Localized object size (bounding radius, m).
    pub size: f64,
    /// The reference captures.
    pub references: &'a [PosedCapture],
    /// The slot it runs in (`0..slots`, for GPU pinning).
    pub slot: u32,
    /// Set when the job is cancelled or the worker stops.
    pub cancel: &'a AtomicBool,
    /// Where the backend reports its progress.
    pub progress: &'a Progress,
}

/// A job's progress: a fraction in `[0, 1]` and a short note.
#[derive(Debug, Default)]
pub struct Progress(Mutex<(f32, String)>);

impl Progress {
    /// Sets the fraction (clamped to `[0, 1]`; non-finite values are ignored).
    pub fn set(&self, fraction: f32) {
        if fraction.is_finite() {
            if let Ok(mut p) = self.0.lock() {
                p.0 = fraction.clamp(0.0, 1.0);
            }
        }
    }

    /// Sets the note.
    pub fn note(&self, note: &str) {
        if let Ok(mut p) = self.0.lock() {
            p.1 = note.to_string();
        }
    }

    /// The current fraction and note.
    pub fn get(&self) -> (f32, String) {
        self.0.lock().map(|p| p.clone()).unwrap_or_default()
    }
}

/// Why the worker could not start.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// Zenoh failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// Bad configuration.
    #[error("invalid worker configuration: {0}")]
    Config(String),
    /// The Zenoh client configuration could not be made.
    #[error("invalid client configuration: {0}")]
    ClientConfig(#[from] protocol::client::ClientConfigError),
}

fn zerr(e: impl std::fmt::Display) -> WorkerError {
    WorkerError::Zenoh(e.to_string())
}

/// A client configuration: `connect`, multicast scouting off, quick reconnects, and the
/// optional user/password and TLS root CA (the fleet's one client setup,
/// [`protocol::client`]).
pub fn client_config(
    connect: &[String],
    credentials: Option<(&str, &str)>,
    tls_root_ca: Option<&std::path::Path>,
) -> Result<zenoh::Config, WorkerError> {
    let mut entries = protocol::client::client_entries(connect, credentials)?;
    if let Some(ca) = tls_root_ca {
        entries.push(protocol::client::tls_root_ca_entry(ca)?);
    }
    let mut config = zenoh::Config::default();
    for (key, value) in entries {
        config.insert_json5(key, &value).map_err(zerr)?;
    }
    Ok(config)
}

/// A running worker; dropping it stops it (running jobs are cancelled and answered).
pub struct WorkerHandle {
    service: crate::service::Service,
}

impl WorkerHandle {
    /// Stops the worker: running jobs are cancelled and answered, the token undeclared and the
    /// session closed.
    pub fn stop(mut self) {
        self.service.stop();
    }
}

/// State shared by the request loop, the jobs and the cancel queryable.
struct Shared {
    config: WorkerConfig,
    /// Cancel flags of the jobs received and not yet answered.
    running: Mutex<HashMap<String, Arc<AtomicBool>>>,
    /// One permit per slot, handed out first come first served.
    permits: Arc<tokio::sync::Semaphore>,
    /// Which slots are taken (a job takes the first free one with its permit).
    slots: Mutex<Vec<bool>>,
}

impl Shared {
    fn take_slot(&self) -> u32 {
        let Ok(mut slots) = self.slots.lock() else {
            return 0;
        };
        let free = slots.iter().position(|taken| !taken).unwrap_or(0);
        if let Some(s) = slots.get_mut(free) {
            *s = true;
        }
        free as u32
    }

    fn release_slot(&self, slot: u32) {
        if let Ok(mut slots) = self.slots.lock() {
            if let Some(s) = slots.get_mut(slot as usize) {
                *s = false;
            }
        }
    }
}

/// Starts the worker: opens a client session, declares its queryables and liveliness token,
/// and serves on its own tokio runtime until stopped.
pub fn start(config: WorkerConfig) -> Result<WorkerHandle, WorkerError> {
    if config.slots == 0 || config.slots > messages::MAX_WORKER_SLOTS {
        return Err(WorkerError::Config(format!(
            "slots must be 1 to {}",
            messages::MAX_WORKER_SLOTS
        )));
    }
    if let Backend::Exec(e) = &config.backend {
        e.validate().map_err(WorkerError::Config)?;
    }
    let runtime = crate::service::Service::runtime(&format!("worker-{}", config.id))
        .map_err(|e| WorkerError::Config(format!("runtime: {e}")))?;
    let (stop, stop_rx) = watch::channel(false);
    let serving = runtime.block_on(open(config, stop_rx))?;
    Ok(WorkerHandle {
        service: crate::service::Service::spawn(runtime, stop, serving),
    })
}

type Serving = std::pin::Pin<Box<dyn std::future::Future<Output = ()> + Send>>;

async fn open(config: WorkerConfig, stop: watch::Receiver<bool>) -> Result<Serving, WorkerError> {
    let key = |r: Result<String, protocol::keys::InvalidId>| {
        r.map_err(|e| WorkerError::Config(e.to_string()))
    };
    let proxy_key = key(protocol::keys::worker_proxy(&config.id))?;
    let cancel_key = key(protocol::keys::worker_cancel(&config.id))?;
    let info_key = key(protocol::keys::worker_info(&config.id))?;
    let token_key = key(protocol::keys::worker_liveliness(&config.id))?;
    let credentials = config.password.as_deref().map(|p| (config.id.as_str(), p));
    let zconfig = client_config(&config.connect, credentials, config.tls_root_ca.as_deref())?;
    let session = open_with_patience(zconfig, config.patience).await?;
    let shared = Arc::new(Shared {
        permits: Arc::new(tokio::sync::Semaphore::new(config.slots as usize)),
        slots: Mutex::new(vec![false; config.slots as usize]),
        config,
        running: Mutex::new(HashMap::new()),
    });
    let queries = session.declare_queryable(&proxy_key).await.map_err(zerr)?;
    let cancel_shared = shared.clone();
    let cancel_reply_key = cancel_key.clone();
    let cancels = session
        .declare_queryable(&cancel_key)
        .callback(move |query| {
            let bytes = query
                .payload()
                .map(|p| p.to_bytes().to_vec())
                .unwrap_or_default();
            let reply = match messages::decode(&bytes) {
                Ok(Message::ProxyCancel { job, reason }) => {
                    let flag = cancel_shared
                        .running
                        .lock()
                        .ok()
                        .and_then(|r| r.get(&job).cloned());
                    if let Some(flag) = flag {
                        tracing::info!("{job}: cancelled by the server: {reason}");
                        flag.store(true, Ordering::SeqCst);
                    }
                    Message::ProxyCancel { job, reason }
                }
                Ok(_) => error_message(None, "not a proxy cancel".into()),
                Err(e) => error_message(None, e.to_string()),
            };
            if let Ok(bytes) = messages::encode(&reply) {
                let _ = query.reply(&cancel_reply_key, bytes).wait();
            }
        })
        .await
        .map_err(zerr)?;
    let info = Message::WorkerInfo {
        worker: shared.config.id.clone(),
        slots: shared.config.slots,
        backend: shared.config.backend.name().into(),
    };
    let info_bytes = messages::encode(&info).map_err(|e| WorkerError::Config(e.to_string()))?;
    let info_reply_key = info_key.clone();
    let infos = session
        .declare_queryable(&info_key)
        .callback(move |query| {
            let _ = query.reply(&info_reply_key, info_bytes.clone()).wait();
        })
        .await
        .map_err(zerr)?;
    let token = session
        .liveliness()
        .declare_token(token_key)
        .await
        .map_err(zerr)?;
    Ok(Box::pin(async move {
        let mut stop_loop = stop.clone();
        let mut jobs = tokio::task::JoinSet::new();
        loop {
            tokio::select! {
                _ = stop_loop.changed() => break,
                query = queries.recv_async() => match query {
                    Ok(query) => {
                        jobs.spawn(serve(shared.clone(), query, proxy_key.clone(), stop.clone()));
                    }
                    Err(_) => break,
                },
                Some(_) = jobs.join_next(), if !jobs.is_empty() => {}
            }
        }
        if let Ok(running) = shared.running.lock() {
            running
                .values()
                .for_each(|f| f.store(true, Ordering::SeqCst));
        }
        while jobs.join_next().await.is_some() {}
        drop(cancels);
        drop(infos);
        let _ = token.undeclare().await;
        let _ = session.close().await;
    }))
}

async fn open_with_patience(
    config: zenoh::Config,
    patience: Duration,
) -> Result<zenoh::Session, WorkerError> {
    let deadline = Instant::now() + patience;
    loop {
        match zenoh::open(config.clone()).await {
            Ok(session) => return Ok(session),
            Err(e) if Instant::now() >= deadline => return Err(zerr(e)),
            Err(_) => tokio::time::sleep(Duration::from_millis(250)).await,
        }
    }
}

fn error_message(job: Option<String>, message: String) -> Message {
    Message::Error {
        job,
        kind: ErrorKind::Proxy,
        message,
    }
}

async fn reply(query: &zenoh::query::Query, key: &str, message: &Message) {
    match messages::encode(message) {
        Ok(bytes) => {
            if let Err(e) = query.reply(key, bytes).await {
                tracing::warn!("reply failed: {e}");
            }
        }
        Err(e) => tracing::warn!("reply does not encode: {e}"),
    }
}

/// Answers one proxy query: progress while it waits and runs, then the mesh or an error.
async fn serve(
    shared: Arc<Shared>,
    query: zenoh::query::Query,
    key: String,
    mut stop: watch::Receiver<bool>,
) {
    let bytes = query
        .payload()
        .map(|p| p.to_bytes().to_vec())
        .unwrap_or_default();
    let (job, robot, center, size, references) = match messages::decode(&bytes) {
        Ok(Message::ProxyRequest {
            job,
            robot,
            center,
            size,
            references,
        }) => (job, robot, center, size, references),
        Ok(_) => {
            let m = error_message(None, "not a proxy request".into());
            return reply(&query, &key, &m).await;
        }
        Err(e) => return reply(&query, &key, &error_message(None, e.to_string())).await,
    };
    let cancel = Arc::new(AtomicBool::new(false));
    let fresh = match shared.running.lock() {
        Ok(mut running) if !running.contains_key(&job) => {
            running.insert(job.clone(), cancel.clone());
            true
        }
        _ => false,
    };
    if !fresh {
        let message = format!("{job} is already running on this worker");
        return reply(&query, &key, &error_message(Some(job), message)).await;
    }
    let answer = run_job(
        &shared,
        &query,
        &key,
        &mut stop,
        &cancel,
        (job.clone(), robot, center, size, references),
    )
    .await;
    reply(&query, &key, &answer).await;
    if let Ok(mut running) = shared.running.lock() {
        running.remove(&job);
    }
}

type Request = (String, String, [f64; 3], f64, Vec<PosedCapture>);

/// Waits for a slot (reporting "queued"), runs the backend on a blocking thread (reporting its
/// progress), and returns the answer.
async fn run_job(
    shared: &Arc<Shared>,
    query: &zenoh::query::Query,
    key: &str,
    stop: &mut watch::Receiver<bool>,
    cancel: &Arc<AtomicBool>,
    (job, robot, center, size, references): Request,
) -> Message {
    let heartbeat = shared.config.heartbeat;
    let progress_of = |progress: f32, note: String| Message::ProxyProgress {
        job: job.clone(),
        progress,
        note,
    };
    let cancelled = |stop: &watch::Receiver<bool>| cancel.load(Ordering::SeqCst) || *stop.borrow();
    // A slot, first come first served, reporting "queued" meanwhile.
    reply(query, key, &progress_of(0.0, "queued".into())).await;
    let acquire = shared.permits.clone().acquire_owned();
    tokio::pin!(acquire);
    let mut ticks = tokio::time::interval(Duration::from_millis(100));
    let mut last = Instant::now();
    let permit = loop {
        tokio::select! {
            permit = &mut acquire => break permit.ok(),
            _ = ticks.tick() => {
                if cancelled(stop) {
                    break None;
                }
                if last.elapsed() >= heartbeat {
                    reply(query, key, &progress_of(0.0, "queued".into())).await;
                    last = Instant::now();
                }
            }
        }
    };
    let Some(permit) = permit else {
        return error_message(Some(job.clone()), "cancelled before it started".into());
    };
    let slot = shared.take_slot();
    tracing::info!("{job} ({robot}): running in slot {slot}");
    let progress = Arc::new(Progress::default());
    progress.note("running");
    let t = Instant::now();
    let build = {
        let (shared, job, progress, cancel) = (
            shared.clone(),
            job.clone(),
            progress.clone(),
            cancel.clone(),
        );
        tokio::task::spawn_blocking(move || {
            let ctx = JobContext {
                job: &job,
                robot: &robot,
                center,
                size,
                references: &references,
                slot,
                cancel: &cancel,
                progress: &progress,
            };
            build_proxy(&shared.config, &ctx)
        })
    };
    tokio::pin!(build);
    let mut ticks = tokio::time::interval(Duration::from_millis(250));
    let mut last_sent = (f32::NAN, String::new());
    let mut last = Instant::now()
        .checked_sub(heartbeat)
        .unwrap_or_else(Instant::now);
    let result = loop {
        tokio::select! {
            r = &mut build => break r.unwrap_or_else(|_| Err("the backend panicked".into())),
            _ = stop.changed() => cancel.store(true, Ordering::SeqCst),
            _ = ticks.tick() => {
                let now = progress.get();
                // Changes go out at most 4 times a second, the heartbeat regardless.
                if now != last_sent || last.elapsed() >= heartbeat {
                    reply(query, key, &progress_of(now.0, now.1.clone())).await;
                    last_sent = now;
                    last = Instant::now();
                }
            }
        }
    };
    shared.release_slot(slot);
    drop(permit);
    match result {
        Ok((mesh, iou)) => {
            tracing::info!(
                "{job}: proxy of {} vertices, IoU {iou:.3}, {:.1} s",
                mesh.positions.len(),
                t.elapsed().as_secs_f64()
            );
            messages::proxy_reply(&job, &mesh, Some(iou as f32))
        }
        Err(e) => {
            tracing::warn!("{job}: {e}");
            error_message(Some(job.clone()), e)
        }
    }
}

/// Runs the backend and puts its mesh into the world: registered when it is in the model's
/// frame, measured against the reference masks either way; returns the mesh and its IoU.
pub fn build_proxy(config: &WorkerConfig, ctx: &JobContext<'_>) -> Result<(Mesh, f64), String> {
    let out = match &config.backend {
        Backend::Exec(e) => exec::run(e, ctx)?,
        Backend::Oracle(o) => oracle::run(o, ctx)?,
    };
    if ctx.cancel.load(Ordering::SeqCst) {
        return Err("cancelled".into());
    }
    out.mesh
        .validate()
        .map_err(|e| format!("the backend's mesh: {e}"))?;
    let views = reference_views(ctx.references)?;
    ctx.progress.note("registering");
    let center = Point3::from(ctx.center);
    let (mesh, iou) = match out.frame {
        MeshFrame::Model => {
            let r = register(&out.mesh, &views, center, ctx.size, &config.registration)
                .map_err(|e| format!("registration: {e}"))?;
            (r.mesh, r.iou)
        }
        MeshFrame::World => {
            let iou = silhouette_iou(&out.mesh, &views, &config.registration)
                .map_err(|e| format!("silhouette check: {e}"))?;
            if iou < config.registration.min_iou {
                return Err(format!(
                    "the world-frame mesh's silhouette IoU {iou:.3} is below the threshold {:.3}",
                    config.registration.min_iou
                ));
            }
            (out.mesh, iou)
        }
    };
    ctx.progress.set(1.0);
    Ok((mesh, iou))
}

/// The reference captures with masks as registration views (registration measures
/// silhouettes; a robot that could not segment a reference sends it without a mask). None
/// with a mask is an error: the server then falls back to its own proxy.
pub fn reference_views(references: &[PosedCapture]) -> Result<Vec<RefView>, String> {
    let views: Vec<RefView> = references
        .iter()
        .enumerate()
        .filter_map(|(i, c)| c.mask.as_ref().map(|m| (i, c, m)))
        .map(|(i, c, m)| {
            let world_from_camera = c
                .world_from_camera
                .isometry()
                .ok_or(format!("reference {i}: invalid pose"))?;
            let mask = m.to_mask().map_err(|e| format!("reference {i}: {e}"))?;
            Ok(RefView {
                camera: protocol::Camera {
                    intrinsics: c.intrinsics,
                    world_from_camera,
                },
                mask,
            })
        })
        .collect::<Result<_, String>>()?;
    if views.is_empty() && !references.is_empty() {
        return Err("no reference capture has a mask to register against".into());
    }
    Ok(views)
}

/// Parses a duration such as `1800s`, `30m`, `2h`, `500ms` or a plain number of seconds.
pub fn parse_duration(text: &str) -> Result<Duration, String> {
    let t = text.trim();
    let (number, unit) = match t.find(|c: char| !(c.is_ascii_digit() || c == '.')) {
        Some(i) => t.split_at(i),
        None => (t, "s"),
    };
    let value: f64 = number
        .parse()
        .map_err(|_| format!("'{text}' is not a duration (e.g. 1800s, 30m, 500ms)"))?;
    let seconds = match unit.trim() {
        "ms" => value / 1e3,
        "s" | "" => value,
        "m" | "min" => value * 60.0,
        "h" => value * 3600.0,
        other => return Err(format!("unknown duration unit '{other}' in '{text}'")),
    };
    if !(seconds.is_finite() && seconds > 0.0 && seconds < 1e9) {
        return Err(format!("duration '{text}' out of range"));
    }
    Ok(Duration::from_secs_f64(seconds))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_parse_with_units() {
        assert_eq!(parse_duration("1800s"), Ok(Duration::from_secs(1800)));
        assert_eq!(parse_duration("30m"), Ok(Duration::from_secs(1800)));
        assert_eq!(parse_duration("500ms"), Ok(Duration::from_millis(500)));
        assert_eq!(parse_duration("2"), Ok(Duration::from_secs(2)));
        assert!(parse_duration("ten").is_err());
        assert!(parse_duration("5 parsecs").is_err());
        assert!(parse_duration("0s").is_err());
    }
}
