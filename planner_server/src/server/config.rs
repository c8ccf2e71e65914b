//! The server's configuration (`serve --config server.toml`, every field documented in
//! `config/server.toml`), its validation, and the Zenoh router configuration it implies.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::{access, store, workers::ReplyLimits};
use crate::plan::PlanConfig;

/// Server configuration.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServerConfig {
    /// This server's id (one key chunk, at most 48 characters); none: the id drawn when the
    /// state dir was created (kept across restarts). Servers of one network need distinct ids.
    pub server_id: Option<String>,
    /// Zenoh endpoints to listen on (router mode).
    pub listen: Vec<String>,
    /// Zenoh endpoints of other routers to join (several servers, one network).
    pub connect: Vec<String>,
    /// The store (`{state_dir}/osvp.redb`) and the dataset archive
    /// (`{state_dir}/datasets/{robot}/{job}`).
    pub state_dir: PathBuf,
    /// Concurrent proxy builds.
    pub gpu_slots: usize,
    /// Threads of the planning pool (covering and path); 0: one per core. Localization runs
    /// on rayon's global pool, so a long covering never delays another robot's localization.
    pub planning_threads: usize,
    /// Unfinished jobs the server accepts at once; a hello beyond it is answered "busy".
    pub max_active_jobs: usize,
    /// How long a generative worker may take for one proxy (ms); real image-to-3D models take
    /// minutes.
    pub worker_timeout_ms: u64,
    /// How long a worker may go without a progress report before its request is retried
    /// elsewhere (ms); workers report every few seconds while they run.
    pub worker_stall_timeout_ms: u64,
    /// What the server accepts from a worker (vertex and triangle counts, distance from the
    /// localized centre in object sizes).
    pub proxy_limits: ReplyLimits,
    /// Workers tried per proxy before falling back to `hull`.
    pub worker_attempts: usize,
    /// After a restart, how long recovered jobs wait for their robot to come back (ms).
    pub resume_grace_ms: u64,
    /// How long after a robot's liveliness token disappears its job is cancelled unless a
    /// token is back (ms): longer than an agent takes to reconnect to another router of the
    /// site, shorter than anyone would wait for a dead robot.
    pub robot_loss_ms: u64,
    /// Reference views per job.
    pub reference_views: u32,
    /// Planning configuration (α, planner, views, ...).
    pub plan: PlanConfig,
    /// Centre of the table-top carving region in the robot's base frame (m).
    pub region_center_in_base: [f64; 3],
    /// Half extent of the carving region in x and y (m).
    pub region_half: f64,
    /// Height of the carving region (m).
    pub region_height: f64,
    /// Distance of the overview cameras from the region centre (m).
    pub carving_distance: f64,
    /// Carving views per job.
    pub carving_views: usize,
    /// Authentication and access control (none: an open network, e.g. for tests and demos).
    pub access: Option<access::AccessConfig>,
    /// TLS for `tls/` endpoints in `listen` and `connect`.
    pub tls: Option<access::TlsConfig>,
    /// Allow listening on a non-loopback address without `[access]` and TLS (`serve
    /// --insecure`): anyone on that network could then post on any robot's uplink, act as a
    /// worker (receiving every robot's images) or as a server.
    pub insecure: bool,
    /// Shortest time between two new jobs of one robot (ms); a hello sooner is answered "busy".
    pub min_job_interval_ms: u64,
    /// An unfinished job with no progress (no message of its robot, no stage change, no
    /// worker progress) for this long is cancelled (ms; 0: never).
    pub job_stall_ms: u64,
    /// Largest Zenoh message the router accepts (bytes); wire messages are at most
    /// `protocol::messages::MAX_MESSAGE_BYTES`.
    pub max_message_bytes: usize,
    /// What is kept of finished jobs, and for how long.
    pub retention: RetentionConfig,
}

/// What is kept of finished (done, failed, cancelled, handed-over) jobs.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RetentionConfig {
    /// How long a finished job stays in memory and keeps its inputs and captures in the store
    /// (ms): monitoring lists it, a resume is answered from memory. Then its inputs and
    /// captures are deleted (a done job's dataset is in the archive) and it leaves memory; the
    /// counters keep it.
    pub finished_grace_ms: u64,
    /// How long a finished job's record stays in the store (ms): a robot resuming it is still
    /// answered. Then the record is deleted too.
    pub records_ms: u64,
    /// Compact the store after this many jobs were deleted from it.
    pub compact_after_jobs: usize,
}

impl Default for RetentionConfig {
    fn default() -> Self {
        Self {
            finished_grace_ms: 10 * 60_000,
            records_ms: 7 * 24 * 3_600_000,
            compact_after_jobs: 256,
        }
    }
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            server_id: None,
            listen: vec!["tcp/127.0.0.1:7447".into()],
            connect: Vec::new(),
            state_dir: PathBuf::from("osvp-state"),
            gpu_slots: 1,
            planning_threads: 0,
            max_active_jobs: 64,
            worker_timeout_ms: 31 * 60_000,
            worker_stall_timeout_ms: 60_000,
            proxy_limits: ReplyLimits::default(),
            worker_attempts: 2,
            resume_grace_ms: 20_000,
            robot_loss_ms: 2_000,
            reference_views: 3,
            plan: PlanConfig::default(),
            // Shared with the agents' background calibration (`robot_agent calibrate-background`).
            region_center_in_base: protocol::carving::DEFAULT_REGION_CENTER_IN_BASE,
            region_half: protocol::carving::DEFAULT_REGION_HALF,
            region_height: protocol::carving::DEFAULT_REGION_HEIGHT,
            carving_distance: protocol::carving::DEFAULT_CARVING_DISTANCE,
            carving_views: protocol::carving::DEFAULT_CARVING_VIEWS,
            access: None,
            tls: None,
            insecure: false,
            min_job_interval_ms: 1_000,
            job_stall_ms: 30 * 60_000,
            max_message_bytes: protocol::messages::MAX_MESSAGE_BYTES + (1 << 20),
            retention: RetentionConfig::default(),
        }
    }
}

/// Why the server could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// Zenoh failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// Bad configuration.
    #[error("invalid server configuration: {0}")]
    Config(String),
    /// The store failed.
    #[error(transparent)]
    Store(#[from] store::StoreError),
}

pub(crate) fn zerr(e: impl std::fmt::Display) -> ServerError {
    ServerError::Zenoh(e.to_string())
}

/// Zenoh configuration of the server's router: listening on `listen`, joining `connect`,
/// multicast scouting and gossip off, and with `access` set, user/password authentication
/// against its dictionary and the access-control rules of [`access::access_control`].
pub fn router_config(config: &ServerConfig) -> Result<zenoh::Config, ServerError> {
    let mut zc = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: &str| c.insert_json5(k, v).map_err(zerr);
    set(&mut zc, "mode", "\"router\"")?;
    set(&mut zc, "listen/endpoints", &json_text(&config.listen)?)?;
    set(&mut zc, "connect/endpoints", &json_text(&config.connect)?)?;
    set(&mut zc, "scouting/multicast/enabled", "false")?;
    set(&mut zc, "scouting/gossip/enabled", "false")?;
    // Zenoh reassembles a fragmented message up to this size; a larger one is dropped there.
    set(
        &mut zc,
        "transport/link/rx/max_message_size",
        &config.max_message_bytes.to_string(),
    )?;
    // Rejoin a restarted peer router quickly (Zenoh's default backs off to 4 s).
    set(
        &mut zc,
        "connect/retry",
        r#"{"period_init_ms": 250, "period_max_ms": 2000, "period_increase_factor": 2}"#,
    )?;
    if let Some(tls) = &config.tls {
        for (key, value) in access::tls_entries(tls).map_err(ServerError::Config)? {
            set(&mut zc, key, &value)?;
        }
    }
    if let Some(access) = &config.access {
        let file = access
            .users_file
            .to_str()
            .ok_or_else(|| ServerError::Config("the users file path is not UTF-8".into()))?;
        if !access.users_file.is_file() {
            return Err(ServerError::Config(format!(
                "users file {} does not exist",
                access.users_file.display()
            )));
        }
        set(
            &mut zc,
            "transport/auth/usrpwd/dictionary_file",
            &json_text(file)?,
        )?;
        if let Some((user, password)) = &access.credentials {
            set(&mut zc, "transport/auth/usrpwd/user", &json_text(user)?)?;
            set(
                &mut zc,
                "transport/auth/usrpwd/password",
                &json_text(password)?,
            )?;
        }
        let acl = access::access_control(access).map_err(ServerError::Config)?;
        set(&mut zc, "access_control", &acl.to_string())?;
    }
    Ok(zc)
}

/// JSON text of a configuration value.
pub(crate) fn json_text<T: Serialize + ?Sized>(value: &T) -> Result<String, ServerError> {
    serde_json::to_string(value).map_err(|e| ServerError::Config(e.to_string()))
}

/// Example passwords shipped in `config/users.example.txt`: a users file holding one of them
/// was copied without being edited.
const EXAMPLE_PASSWORDS: &[&str] = &[
    "change-me-0",
    "change-me-1",
    "change-me-2",
    "change-me-w",
    "change-me-ops",
];

/// Whether an endpoint (`tcp/127.0.0.1:7447`, `tls/[::1]:7447`, `unixsock-stream/...`) only
/// listens on this machine.
pub fn is_loopback_endpoint(endpoint: &str) -> bool {
    let Some((proto, rest)) = endpoint.split_once('/') else {
        return false;
    };
    if proto.starts_with("unixsock") {
        return true;
    }
    let addr = rest.split('#').next().unwrap_or(rest);
    let host = match addr.rsplit_once(':') {
        Some((host, _port)) => host.trim_start_matches('[').trim_end_matches(']'),
        None => addr,
    };
    host == "localhost"
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

impl ServerConfig {
    /// Checks what can be checked before anything starts: limits, the server id, and that a
    /// server reachable from other machines authenticates its parties and encrypts.
    pub fn validate(&self) -> Result<(), ServerError> {
        if self.gpu_slots == 0 || self.carving_views == 0 || self.max_active_jobs == 0 {
            return Err(ServerError::Config(
                "gpu_slots, carving_views and max_active_jobs must be ≥ 1".into(),
            ));
        }
        if let Some(id) = &self.server_id {
            if !protocol::keys::valid_id(id) || id.len() > 48 {
                return Err(ServerError::Config(format!(
                    "server id '{id}' must be 1–48 characters from A-Z a-z 0-9 _ . -"
                )));
            }
        }
        if let Some(access) = &self.access {
            if let Ok(text) = std::fs::read_to_string(&access.users_file) {
                for (n, line) in text.lines().enumerate() {
                    let password = line.split_once(':').map_or("", |(_, p)| p.trim());
                    if EXAMPLE_PASSWORDS.contains(&password) {
                        return Err(ServerError::Config(format!(
                            "{} line {}: an example password from users.example.txt; \
                             choose real passwords",
                            access.users_file.display(),
                            n + 1
                        )));
                    }
                }
            }
        }
        let exposed: Vec<&String> = self
            .listen
            .iter()
            .filter(|e| !is_loopback_endpoint(e))
            .collect();
        if !exposed.is_empty() && !self.insecure {
            let plain: Vec<&&String> = exposed.iter().filter(|e| !e.starts_with("tls/")).collect();
            if self.access.is_none() || self.tls.is_none() || !plain.is_empty() {
                return Err(ServerError::Config(format!(
                    "listening on {} (not loopback) needs [access] and [tls] with tls/ \
                     endpoints only; pass --insecure (insecure = true) to serve an open network",
                    exposed
                        .iter()
                        .map(|e| e.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loopback_endpoints_are_recognised() {
        for e in [
            "tcp/127.0.0.1:7447",
            "tcp/localhost:7447",
            "tls/[::1]:7447",
            "tcp/127.0.0.2:1#iface=lo",
            "unixsock-stream/tmp/osvp.sock",
        ] {
            assert!(is_loopback_endpoint(e), "{e}");
        }
        for e in [
            "tcp/0.0.0.0:7447",
            "tcp/[::]:7447",
            "tls/10.0.0.5:7447",
            "tcp/host:1",
        ] {
            assert!(!is_loopback_endpoint(e), "{e}");
        }
    }

    #[test]
    fn an_exposed_server_needs_access_and_tls_unless_insecure() {
        let dir = tempfile::tempdir().expect("tempdir");
        let users = dir.path().join("users.txt");
        std::fs::write(&users, "robot0:a-real-secret\n").expect("write");
        let access = access::AccessConfig {
            users_file: users.clone(),
            robots: vec!["robot0".into()],
            workers: Vec::new(),
            monitors: Vec::new(),
            servers: Vec::new(),
            credentials: None,
        };
        let tls = access::TlsConfig {
            certificate: dir.path().join("c.pem"),
            private_key: dir.path().join("k.pem"),
            root_ca: None,
        };
        let open = ServerConfig {
            listen: vec!["tcp/0.0.0.0:7447".into()],
            ..ServerConfig::default()
        };
        let e = open.validate().expect_err("open network refused");
        assert!(e.to_string().contains("--insecure"), "{e}");
        let insecure = ServerConfig {
            insecure: true,
            ..open.clone()
        };
        assert!(insecure.validate().is_ok());
        let acl_only = ServerConfig {
            access: Some(access.clone()),
            ..open.clone()
        };
        assert!(acl_only.validate().is_err(), "access without TLS");
        let plain_with_tls = ServerConfig {
            access: Some(access.clone()),
            tls: Some(tls.clone()),
            ..open.clone()
        };
        assert!(
            plain_with_tls.validate().is_err(),
            "a tcp/ endpoint beside TLS"
        );
        let secured = ServerConfig {
            listen: vec!["tls/0.0.0.0:7447".into()],
            ..plain_with_tls
        };
        assert!(secured.validate().is_ok());
        assert!(
            ServerConfig::default().validate().is_ok(),
            "loopback stays open"
        );
    }

    #[test]
    fn the_example_passwords_are_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let users = dir.path().join("users.txt");
        std::fs::write(&users, "robot0:fine\nrobot1:change-me-1\n").expect("write");
        let config = ServerConfig {
            access: Some(access::AccessConfig {
                users_file: users,
                robots: vec!["robot0".into(), "robot1".into()],
                workers: Vec::new(),
                monitors: Vec::new(),
                servers: Vec::new(),
                credentials: None,
            }),
            ..ServerConfig::default()
        };
        let e = config.validate().expect_err("example password");
        assert!(e.to_string().contains("line 2"), "{e}");
    }
}
