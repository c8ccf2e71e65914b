//! The server's Zenoh edge: a tokio task that turns samples, liveliness changes, finished work
//! and timer ticks into [`Event`]s for the [`Core`], and carries out its [`Effect`]s without
//! ever waiting on the network in the loop — messages to each robot go through that robot's own
//! send queue, queries run as tasks of their own, computation on the rayon pools and files on a
//! blocking thread, each answering through the loop's event channel. The core itself, with its
//! store commits, runs on a thread of its own, fed in order through a bounded queue.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use protocol::keys;
use protocol::messages::{self, JobStage};
use protocol::monitoring::{AgentStatus, JobRecord, ServerStatus};
use tokio::sync::{mpsc, watch};
use zenoh::sample::SampleKind;

use super::config::{router_config, zerr, ServerConfig, ServerError};
use super::core::{Core, Effect, Event, RemoteProxy, Work, WorkDone};
use super::store::Store;
use super::work::Pool;
use super::workers::{self, ProxyCall};

/// How often the monitoring snapshot (status and job records) is refreshed when idle.
const STATUS_REFRESH: Duration = Duration::from_millis(250);
/// Events waiting for the core at most (then the loop waits for it).
const CORE_QUEUE: usize = 1024;
/// How often timers are checked.
const TICK: Duration = Duration::from_millis(100);
/// How long to wait for the configured peer routers before checking that no live server has
/// this server's id.
const PEER_WAIT: Duration = Duration::from_secs(2);

/// What monitoring reads (refreshed by the loop).
#[derive(Default)]
struct Snapshot {
    status: ServerStatus,
    jobs: Vec<JobRecord>,
}

/// A running server.
pub struct ServerHandle {
    server_id: String,
    snapshot: Arc<Mutex<Snapshot>>,
    service: crate::service::Service,
}

impl ServerHandle {
    /// This server's id (the last chunk of its keys).
    pub fn server_id(&self) -> &str {
        &self.server_id
    }

    /// Snapshot of the jobs in memory.
    pub fn jobs(&self) -> Vec<JobRecord> {
        self.snapshot
            .lock()
            .map(|s| s.jobs.clone())
            .unwrap_or_default()
    }

    /// Snapshot of the status.
    pub fn status(&self) -> ServerStatus {
        self.snapshot
            .lock()
            .map(|s| s.status.clone())
            .unwrap_or_default()
    }

    /// Stops the server: the loop ends, the store is closed (every commit is already durable),
    /// the liveliness token is undeclared and the session closed. Dropping the handle does the
    /// same.
    pub fn stop(mut self) {
        self.service.stop();
    }
}

/// Starts the server: opens the store, recovers unfinished jobs, opens the router session,
/// checks that no live server has its id, and subscribes; returns once it serves.
pub fn start(config: ServerConfig) -> Result<ServerHandle, ServerError> {
    config.validate()?;
    let runtime = crate::service::Service::runtime("osvp-server")
        .map_err(|e| ServerError::Config(format!("runtime: {e}")))?;
    let (stop, stop_rx) = watch::channel(false);
    let snapshot = Arc::new(Mutex::new(Snapshot::default()));
    let (server_id, serving) = runtime.block_on(open(config, snapshot.clone(), stop_rx))?;
    Ok(ServerHandle {
        server_id,
        snapshot,
        service: crate::service::Service::spawn(runtime, stop, serving),
    })
}

type Serving = std::pin::Pin<Box<dyn std::future::Future<Output = ()> + Send>>;

async fn open(
    config: ServerConfig,
    snapshot: Arc<Mutex<Snapshot>>,
    stop: watch::Receiver<bool>,
) -> Result<(String, Serving), ServerError> {
    let planning_pool = rayon::ThreadPoolBuilder::new()
        .num_threads(config.planning_threads)
        .thread_name(|i| format!("osvp-plan-{i}"))
        .build()
        .map_err(|e| ServerError::Config(format!("planning pool: {e}")))?;
    // Localization and the other compute work get a pool of their own too, not the process's
    // global one: a program embedding the server (the simulated fleet) may run its own work
    // there at another priority.
    let compute_pool = rayon::ThreadPoolBuilder::new()
        .thread_name(|i| format!("osvp-compute-{i}"))
        .build()
        .map_err(|e| ServerError::Config(format!("compute pool: {e}")))?;
    let store = Store::open(&config.state_dir)?;
    let server_id = match &config.server_id {
        Some(id) => id.clone(),
        None => store.server_id()?,
    };
    let key =
        |r: Result<String, keys::InvalidId>| r.map_err(|e| ServerError::Config(e.to_string()));
    let status_key = key(keys::server_status(&server_id))?;
    let jobs_key = key(keys::server_jobs(&server_id))?;
    let alive_key = key(keys::server_liveliness(&server_id))?;
    let session = zenoh::open(router_config(&config)?).await.map_err(zerr)?;
    // Fencing: two servers with one id would both act on every message of its robots.
    if !config.connect.is_empty() {
        let deadline = Instant::now() + PEER_WAIT;
        while session.info().routers_zid().await.next().is_none() && Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
    let replies = session
        .liveliness()
        .get(&alive_key)
        .timeout(Duration::from_millis(500))
        .await
        .map_err(zerr)?;
    while let Ok(reply) = replies.recv_async().await {
        if reply.result().is_ok() {
            let _ = session.close().await;
            return Err(ServerError::Config(format!(
                "another live server already has the id {server_id} (a copied state dir or \
                 config?): give each server its own id"
            )));
        }
    }
    let planning_slots = planning_pool.current_num_threads();
    // Recovery rebuilds the stored jobs in parallel, on the compute pool.
    let mut core = compute_pool.install(|| {
        Core::new(
            server_id.clone(),
            config,
            store,
            planning_slots,
            Instant::now(),
        )
    })?;
    let uplinks = session
        .declare_subscriber(key(keys::uplinks_to(&server_id))?)
        .await
        .map_err(zerr)?;
    let agents = session
        .liveliness()
        .declare_subscriber(keys::all_agents_liveliness())
        .history(true)
        .await
        .map_err(zerr)?;
    let worker_tokens = session
        .liveliness()
        .declare_subscriber(keys::all_workers_liveliness())
        .history(true)
        .await
        .map_err(zerr)?;
    let servers = session
        .liveliness()
        .declare_subscriber(keys::all_servers_liveliness())
        .history(true)
        .await
        .map_err(zerr)?;
    if let Ok(mut s) = snapshot.lock() {
        s.status = core.status(Instant::now());
        s.jobs = core.records();
    }
    let status_q = snapshot.clone();
    let reply_key = status_key.clone();
    let status_queryable = session
        .declare_queryable(&status_key)
        .callback(move |query| {
            let body = status_q
                .lock()
                .ok()
                .and_then(|s| serde_json::to_string(&s.status).ok())
                .unwrap_or_else(|| "{}".into());
            json_reply(&query, &reply_key, body);
        })
        .await
        .map_err(zerr)?;
    let jobs_q = snapshot.clone();
    let id_q = server_id.clone();
    let jobs_queryable = session
        .declare_queryable(&jobs_key)
        .callback(move |query| {
            let Ok(s) = jobs_q.lock() else { return };
            for j in s.jobs.iter() {
                let Ok(key) = keys::server_job(&id_q, &j.robot, &j.job) else {
                    continue;
                };
                let Ok(ke) = zenoh::key_expr::KeyExpr::try_from(key.as_str()) else {
                    continue;
                };
                if query.key_expr().intersects(&ke) {
                    if let Ok(body) = serde_json::to_string(j) {
                        json_reply(&query, &key, body);
                    }
                }
            }
        })
        .await
        .map_err(zerr)?;
    let token = session
        .liveliness()
        .declare_token(alive_key)
        .await
        .map_err(zerr)?;
    let (events, events_rx) = mpsc::unbounded_channel::<Event>();
    let mut edge = Edge {
        server_id: server_id.clone(),
        session: session.clone(),
        planning_pool: Arc::new(planning_pool),
        compute_pool: Arc::new(compute_pool),
        events,
        senders: HashMap::new(),
    };
    let serving = async move {
        let start = core.start(Instant::now());
        edge.perform(start);
        // The core, and with it every store commit, runs on a thread of its own: this task
        // only moves events in and effects out.
        let (core_tx, core_rx) = mpsc::channel::<(Event, bool)>(CORE_QUEUE);
        let (effects_tx, effects_rx) = mpsc::unbounded_channel::<Vec<Effect>>();
        let core_thread =
            tokio::task::spawn_blocking(move || run_core(core, core_rx, effects_tx, snapshot));
        run(
            &mut edge,
            Subscriptions {
                uplinks,
                agents,
                worker_tokens,
                servers,
            },
            events_rx,
            core_tx,
            effects_rx,
            stop,
        )
        .await;
        // The core thread ends once the loop has dropped its sender.
        let stopped = core_thread.await;
        drop(status_queryable);
        drop(jobs_queryable);
        let _ = token.undeclare().await;
        drop(edge);
        let _ = session.close().await;
        match stopped {
            Ok(core) => tracing::info!("server {} stopped", core.server_id()),
            Err(e) => tracing::error!("the server's core thread failed: {e}"),
        }
    };
    Ok((server_id, Box::pin(serving)))
}

struct Subscriptions {
    uplinks: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    agents: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    worker_tokens:
        zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    servers: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
}

fn token_event(sample: &zenoh::sample::Sample, after: &str) -> Option<(String, bool)> {
    let id = keys::id_after(sample.key_expr().as_str(), after)?;
    Some((id.to_string(), sample.kind() != SampleKind::Delete))
}

/// The core's thread: events in order, effects back to the loop, and the monitoring snapshot.
fn run_core(
    mut core: Core,
    mut events: mpsc::Receiver<(Event, bool)>,
    effects: mpsc::UnboundedSender<Vec<Effect>>,
    snapshot: Arc<Mutex<Snapshot>>,
) -> Core {
    let mut last_publish = Instant::now();
    while let Some((event, changed)) = events.blocking_recv() {
        let out = core.handle(event, Instant::now());
        let changed = changed || !out.is_empty();
        // The snapshot clones the job records in memory: refresh it after messages and
        // results, and otherwise a few times a second. It is refreshed before the effects go
        // out, so a client that reads the status after a reply sees the state behind it.
        if changed || last_publish.elapsed() >= STATUS_REFRESH {
            let now = Instant::now();
            let (status, jobs) = (core.status(now), core.records());
            if let Ok(mut s) = snapshot.lock() {
                s.status = status;
                s.jobs = jobs;
            }
            last_publish = now;
        }
        if !out.is_empty() && effects.send(out).is_err() {
            break;
        }
    }
    core
}

async fn run(
    edge: &mut Edge,
    subs: Subscriptions,
    mut events_rx: mpsc::UnboundedReceiver<Event>,
    core: mpsc::Sender<(Event, bool)>,
    mut effects_rx: mpsc::UnboundedReceiver<Vec<Effect>>,
    mut stop: watch::Receiver<bool>,
) {
    let mut tick = tokio::time::interval(TICK);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        let (event, changed) = tokio::select! {
            _ = stop.changed() => break,
            Some(effects) = effects_rx.recv() => {
                edge.perform(effects);
                continue;
            }
            sample = subs.uplinks.recv_async() => match sample {
                Ok(sample) => (Event::Uplink {
                    key: sample.key_expr().as_str().to_string(),
                    payload: sample.payload().to_bytes().to_vec(),
                }, true),
                Err(_) => break,
            },
            sample = subs.agents.recv_async() => match sample.ok().as_ref().and_then(|s| token_event(s, "agent")) {
                Some((robot, present)) => (Event::AgentToken { robot, present }, true),
                None => continue,
            },
            sample = subs.worker_tokens.recv_async() => match sample.ok().as_ref().and_then(|s| token_event(s, "worker")) {
                Some((worker, present)) => (Event::WorkerToken { worker, present }, true),
                None => continue,
            },
            sample = subs.servers.recv_async() => match sample.ok().as_ref().and_then(|s| token_event(s, "server")) {
                Some((server, present)) => (Event::PeerToken { server, present }, true),
                None => continue,
            },
            Some(event) = events_rx.recv() => (event, true),
            _ = tick.tick() => (Event::Tick, false),
        };
        // A full queue holds the loop (and so the subscribers) back: the core sets the pace.
        if core.send((event, changed)).await.is_err() {
            break;
        }
    }
}

fn json_reply(query: &zenoh::query::Query, key: &str, body: String) {
    use zenoh::Wait;
    let _ = query
        .reply(key, body)
        .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
        .wait();
}

/// Carries out effects.
struct Edge {
    server_id: String,
    session: zenoh::Session,
    planning_pool: Arc<rayon::ThreadPool>,
    compute_pool: Arc<rayon::ThreadPool>,
    events: mpsc::UnboundedSender<Event>,
    /// One ordered send queue per robot: a slow robot holds up only its own messages.
    senders: HashMap<String, mpsc::UnboundedSender<Vec<u8>>>,
}

impl Edge {
    fn perform(&mut self, effects: Vec<Effect>) {
        for effect in effects {
            match effect {
                Effect::Send { robot, message } => self.send(&robot, &message),
                Effect::CheckRobot { robot } => self.check_robot(robot),
                Effect::FindJobsElsewhere { purpose, jobs } => {
                    let (session, events, me) = (
                        self.session.clone(),
                        self.events.clone(),
                        self.server_id.clone(),
                    );
                    tokio::spawn(async move {
                        let found = find_elsewhere(&session, &me, &jobs).await;
                        let _ = events.send(Event::JobsElsewhere {
                            purpose,
                            asked: jobs,
                            found,
                        });
                    });
                }
                Effect::ReconcileWithPeer { server, jobs } => {
                    let (session, events, me) = (
                        self.session.clone(),
                        self.events.clone(),
                        self.server_id.clone(),
                    );
                    tokio::spawn(async move {
                        for (job, robot) in held_elsewhere(&session, &me, &server, &jobs).await {
                            let _ = events.send(Event::HeldElsewhere { job, robot });
                        }
                    });
                }
                Effect::QueryPeerStatus { server } => {
                    let Ok(key) = keys::server_status(&server) else {
                        continue;
                    };
                    let (session, events) = (self.session.clone(), self.events.clone());
                    tokio::spawn(async move {
                        let Ok(replies) = session.get(key).timeout(Duration::from_secs(2)).await
                        else {
                            return;
                        };
                        while let Ok(reply) = replies.recv_async().await {
                            let Ok(sample) = reply.result() else { continue };
                            let bytes = sample.payload().to_bytes();
                            if let Ok(status) = serde_json::from_slice::<ServerStatus>(&bytes) {
                                let _ = events.send(Event::PeerSettings {
                                    server,
                                    plan_settings: status.plan_settings,
                                });
                                return;
                            }
                        }
                    });
                }
                Effect::QueryWorkerInfo { worker } => {
                    let (session, events) = (self.session.clone(), self.events.clone());
                    tokio::task::spawn_blocking(move || {
                        if let Some((slots, backend)) = workers::query_info(&session, &worker) {
                            let done = WorkDone::WorkerInfo {
                                worker,
                                slots,
                                backend,
                            };
                            let _ = events.send(Event::Done(done));
                        }
                    });
                }
                Effect::CancelOnWorker {
                    worker,
                    job,
                    reason,
                } => {
                    let session = self.session.clone();
                    tokio::task::spawn_blocking(move || {
                        let patience = Duration::from_secs(30);
                        if !workers::send_cancel(&session, &worker, &job, &reason, patience) {
                            tracing::warn!("{job}: {worker} did not confirm the cancellation");
                        }
                    });
                }
                Effect::RequestProxy(remote) => self.request_proxy(*remote),
                Effect::Work(work) => self.work(*work),
            }
        }
    }

    fn send(&mut self, robot: &str, message: &messages::Message) {
        let Ok(key) = keys::robot_downlink(robot, &self.server_id) else {
            return;
        };
        let bytes = match messages::encode(message) {
            Ok(b) => b,
            Err(e) => return tracing::warn!("encoding for {robot}: {e}"),
        };
        let queue = self.senders.entry(robot.to_string()).or_insert_with(|| {
            let (tx, mut rx) = mpsc::unbounded_channel::<Vec<u8>>();
            let session = self.session.clone();
            let robot = robot.to_string();
            tokio::spawn(async move {
                while let Some(bytes) = rx.recv().await {
                    let put = session
                        .put(&key, bytes)
                        .congestion_control(zenoh::qos::CongestionControl::Block)
                        .await;
                    if let Err(e) = put {
                        tracing::warn!("sending to {robot}: {e}");
                    }
                }
            });
            tx
        });
        let _ = queue.send(bytes);
    }

    fn check_robot(&self, robot: String) {
        let Ok(key) = keys::agent_liveliness(&robot) else {
            return;
        };
        let (session, events) = (self.session.clone(), self.events.clone());
        tokio::spawn(async move {
            let mut alive = false;
            if let Ok(replies) = session
                .liveliness()
                .get(key)
                .timeout(Duration::from_millis(500))
                .await
            {
                while let Ok(reply) = replies.recv_async().await {
                    alive |= reply.result().is_ok();
                }
            }
            let _ = events.send(Event::RobotChecked { robot, alive });
        });
    }

    fn request_proxy(&self, remote: RemoteProxy) {
        let (session, events) = (self.session.clone(), self.events.clone());
        // The request waits for minutes on a worker: its own thread, not the runtime's.
        let spawned = std::thread::Builder::new()
            .name(format!("proxy-{}", remote.job))
            .spawn(move || {
                let t = Instant::now();
                let call = ProxyCall {
                    session: &session,
                    worker: &remote.worker,
                    job: &remote.job,
                    request: remote.request,
                    timeout: remote.timeout,
                    stall_timeout: remote.stall_timeout,
                    stop: &remote.stop,
                    center: remote.center,
                    size: remote.size,
                    limits: remote.limits,
                };
                let progress = events.clone();
                let job = remote.job.clone();
                let result = workers::request_proxy(call, &|p, note| {
                    let _ = progress.send(Event::Done(WorkDone::ProxyProgress {
                        job: job.clone(),
                        progress: p,
                        note,
                    }));
                });
                let _ = events.send(Event::Done(WorkDone::Proxied {
                    job: remote.job,
                    worker: Some(remote.worker),
                    result,
                    ms: t.elapsed().as_secs_f64() * 1e3,
                }));
            });
        if let Err(e) = spawned {
            tracing::warn!("spawning a proxy request: {e}");
        }
    }

    fn work(&self, work: Work) {
        let events = self.events.clone();
        let pool = work.pool();
        let run = move || {
            let _ = events.send(Event::Done(work.run()));
        };
        match pool {
            Pool::Planning => self.planning_pool.spawn(run),
            Pool::Compute => self.compute_pool.spawn(run),
            Pool::Files => {
                tokio::task::spawn_blocking(run);
            }
        }
    }
}

/// Asks every other server for each job; returns the ones found active or finished there
/// (not handed over), with the server.
async fn find_elsewhere(
    session: &zenoh::Session,
    me: &str,
    jobs: &[String],
) -> Vec<(String, String)> {
    let mut found = Vec::new();
    for job in jobs {
        let Ok(key) = keys::job_on_any_server(job) else {
            continue;
        };
        let Ok(replies) = session.get(key).timeout(Duration::from_millis(1_000)).await else {
            continue;
        };
        while let Ok(reply) = replies.recv_async().await {
            let Ok(sample) = reply.result() else { continue };
            let Some(server) = keys::id_after(sample.key_expr().as_str(), "server") else {
                continue;
            };
            if server == me {
                continue;
            }
            let Ok(record) = serde_json::from_slice::<JobRecord>(&sample.payload().to_bytes())
            else {
                continue;
            };
            if record.stage != JobStage::HandedOver {
                found.push((job.clone(), server.to_string()));
                break;
            }
        }
    }
    found
}

/// Of this server's active jobs (`(job, robot)`), those the peer `server` holds too (not as
/// handed over) and whose robot works with another server or on another job: each with what
/// its robot says.
async fn held_elsewhere(
    session: &zenoh::Session,
    me: &str,
    peer: &str,
    jobs: &[(String, String)],
) -> Vec<(String, AgentStatus)> {
    let (Ok(key), Ok(status_key)) = (keys::server_jobs(peer), keys::server_status(peer)) else {
        return Vec::new();
    };
    // Right after the servers meet, the routes to the peer's queryables may still be forming
    // (its token can arrive first): a server always answers its status, so wait for that.
    let mut reachable = false;
    for _ in 0..RECONCILE_TRIES {
        if answers(session, &status_key, Duration::from_millis(500)).await {
            reachable = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    if !reachable {
        tracing::warn!("peer {peer} does not answer: its jobs are not reconciled with ours");
        return Vec::new();
    }
    let Ok(replies) = session.get(key).timeout(Duration::from_secs(2)).await else {
        return Vec::new();
    };
    let mut both = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else { continue };
        let Ok(record) = serde_json::from_slice::<JobRecord>(&sample.payload().to_bytes()) else {
            continue;
        };
        if record.stage != JobStage::HandedOver
            && jobs
                .iter()
                .any(|(j, r)| *j == record.job && *r == record.robot)
        {
            both.push((record.job, record.robot));
        }
    }
    let mut found = Vec::new();
    for (job, robot) in both {
        let Ok(key) = keys::robot_status(&robot) else {
            continue;
        };
        for _ in 0..RECONCILE_TRIES {
            let Some(status) = robot_status(session, &key).await else {
                tokio::time::sleep(Duration::from_millis(250)).await;
                continue;
            };
            // A robot works on one job with one server: the truth about which copy is live.
            let elsewhere = status.server.as_deref().is_some_and(|s| s != me);
            if elsewhere || status.job.as_deref() != Some(job.as_str()) {
                found.push((job.clone(), status));
            }
            break;
        }
    }
    found
}

/// Times a reconciliation asks a peer or a robot that does not answer (a quarter second
/// apart).
const RECONCILE_TRIES: usize = 20;

/// Whether anything answers a query on `key` within `timeout`.
async fn answers(session: &zenoh::Session, key: &str, timeout: Duration) -> bool {
    let Ok(replies) = session.get(key).timeout(timeout).await else {
        return false;
    };
    while let Ok(reply) = replies.recv_async().await {
        if reply.result().is_ok() {
            return true;
        }
    }
    false
}

/// A robot's answer on `osvp/robot/{robot}/status`, if it answers.
async fn robot_status(session: &zenoh::Session, key: &str) -> Option<AgentStatus> {
    let replies = session
        .get(key)
        .timeout(Duration::from_millis(500))
        .await
        .ok()?;
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else { continue };
        if let Ok(status) = serde_json::from_slice(&sample.payload().to_bytes()) {
            return Some(status);
        }
    }
    None
}
