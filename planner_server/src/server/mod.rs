//! The planning server over Zenoh (README, "The fleet"): a router session that accepts robot agents,
//! runs one job per robot through localize → reference → proxy → covering → path → executing →
//! done, keeps every job in an embedded store, and answers monitoring queries in JSON.
//!
//! Split along the transport line: [`core`] is the job state machine as plain code (events in,
//! effects out, unit-tested without Zenoh); [`edge`] is the tokio task that feeds it Zenoh's
//! samples and liveliness changes and carries out its effects; [`work`] runs the computation
//! and file writing the core asks for on the rayon pools. Localization and planning run off the
//! loop and report back through its event channel, so a slow plan never blocks other robots'
//! messages; messages to each robot go through that robot's own queue.
//!
//! The proxy stage ([`core::proxy_queue`]) is first come first served across robots (one job per
//! robot, so no robot's burst starves another); a build goes to the least-loaded live generative
//! worker with a free slot, is retried on another one after a failure, a stall, a timeout or the
//! worker's loss, and falls back to the `hull` backend (at most `gpu_slots` local builds) when
//! none is left. A robot whose liveliness token disappears has its job cancelled. Malformed,
//! wrong-version or oversized messages get an `Error` reply on the robot's downlink (when the key
//! names a robot) and a log line; nothing else changes.
//!
//! Persistence ([`store`]): a message is acted on only after it is committed, so whatever the
//! server acknowledged survives a kill; "done" is acknowledged only after the dataset archive is
//! synced and Done committed. On start the store is loaded: unfinished jobs are localized again
//! from their stored carving captures (deterministic), jobs that were building a proxy or a plan
//! go back into the proxy queue, executing jobs keep their plan and captures. Agents notice the
//! restart by the server's liveliness token and resume with a hello naming their job; recovered
//! jobs whose robot does not come back within `resume_grace` are cancelled. Finished jobs leave
//! memory and the store after their retention ([`config::RetentionConfig`]).

pub mod access;
pub mod config;
pub mod core;
pub mod edge;
pub mod stats;
pub mod store;
pub mod work;
pub mod workers;

pub use config::{router_config, RetentionConfig, ServerConfig, ServerError};
pub use edge::{start, ServerHandle};
pub use protocol::monitoring::{JobRecord, RobotEntry, ServerStatus, StageLoad, StageTimes};
