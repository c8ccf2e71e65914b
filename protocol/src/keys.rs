//! Every Zenoh key expression of the fleet, one function per key family. All keys start with
//! [`PREFIX`]; robot, job and worker ids are single chunks (see [`valid_id`]), so a robot's
//! permissions can be granted as `osvp/robot/{robot}/**` in Zenoh access control.

/// The common prefix.
pub const PREFIX: &str = "osvp";

/// Whether `id` can be used as one key chunk: 1–64 characters from `[A-Za-z0-9_.-]`.
pub fn valid_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= 64
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'.')
}

/// Why a key could not be built.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("'{0}' is not a valid id (1–64 characters from A-Z a-z 0-9 _ . -)")]
pub struct InvalidId(pub String);

fn checked(id: &str) -> Result<&str, InvalidId> {
    if valid_id(id) {
        Ok(id)
    } else {
        Err(InvalidId(id.to_string()))
    }
}

/// `osvp/server/{server}/status` — queryable on each planning server; reply: JSON server
/// status (version, uptime, robots, queues, workers, throughput and latency per stage, recent
/// errors). Each server answers under its own key so a query of [`all_server_status`] keeps
/// every server's reply (Zenoh consolidates replies by key).
pub fn server_status(server: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/server/{}/status", checked(server)?))
}

/// `osvp/server/*/status` — every server's status (one reply each).
pub fn all_server_status() -> String {
    format!("{PREFIX}/server/*/status")
}

/// `osvp/server/{server}/jobs/{robot}/{job}` — queryable; reply: JSON job record. The robot is
/// in the key so that access control can let a robot read its own jobs only.
pub fn server_job(server: &str, robot: &str, job: &str) -> Result<String, InvalidId> {
    Ok(format!(
        "{PREFIX}/server/{}/jobs/{}/{}",
        checked(server)?,
        checked(robot)?,
        checked(job)?
    ))
}

/// `osvp/server/{server}/jobs/*/*` — every job of one server (the queryable's key).
pub fn server_jobs(server: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/server/{}/jobs/*/*", checked(server)?))
}

/// `osvp/server/*/jobs/*/{job}` — a job on whichever server holds it (after a handover, the
/// server it left answers too, with stage `HandedOver`).
pub fn job_on_any_server(job: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/server/*/jobs/*/{}", checked(job)?))
}

/// `osvp/server/*/jobs/{robot}/*` — a robot's jobs on every server (what access control lets
/// that robot query).
pub fn robot_jobs_on_any_server(robot: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/server/*/jobs/{}/*", checked(robot)?))
}

/// `osvp/server/*/jobs/*/*` — every job of every server.
pub fn all_server_jobs() -> String {
    format!("{PREFIX}/server/*/jobs/*/*")
}

/// `osvp/robot/{robot}/status` — queryable on the agent; reply: JSON agent state, progress and
/// current job.
pub fn robot_status(robot: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/robot/{}/status", checked(robot)?))
}

/// `osvp/robot/{robot}/up/{server}` — put by the agent, subscribed by that server; payload: an
/// encoded [`crate::messages::Message`] (hello, captures, reachability, progress, uploads,
/// errors). The agent addresses one server (see [`crate::placement`]), so with several servers
/// exactly one acts on a message.
pub fn robot_uplink(robot: &str, server: &str) -> Result<String, InvalidId> {
    Ok(format!(
        "{PREFIX}/robot/{}/up/{}",
        checked(robot)?,
        checked(server)?
    ))
}

/// `osvp/robot/{robot}/up/*` — a robot's uplinks to every server (what access control grants).
pub fn robot_uplinks(robot: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/robot/{}/up/*", checked(robot)?))
}

/// `osvp/robot/*/up/{server}` — what a server subscribes to.
pub fn uplinks_to(server: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/robot/*/up/{}", checked(server)?))
}

/// `osvp/robot/{robot}/down/{server}` — put by that server, subscribed by the robot's agent;
/// payload: an encoded [`crate::messages::Message`] (hello ack, view space, plan, cancel,
/// errors, busy). The last chunk says which server speaks, so an agent hears only the server
/// that holds its job.
pub fn robot_downlink(robot: &str, server: &str) -> Result<String, InvalidId> {
    Ok(format!(
        "{PREFIX}/robot/{}/down/{}",
        checked(robot)?,
        checked(server)?
    ))
}

/// `osvp/robot/{robot}/down/*` — what the agent subscribes to (every server's downlink).
pub fn robot_downlinks(robot: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/robot/{}/down/*", checked(robot)?))
}

/// `osvp/alive/agent/{robot}` — liveliness token of an agent (watched by the server).
pub fn agent_liveliness(robot: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/alive/agent/{}", checked(robot)?))
}

/// `osvp/alive/agent/*` — what the server watches.
pub fn all_agents_liveliness() -> String {
    format!("{PREFIX}/alive/agent/*")
}

/// `osvp/alive/server/{server}` — liveliness token of a planning server (watched by agents,
/// which choose among the live servers).
pub fn server_liveliness(server: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/alive/server/{}", checked(server)?))
}

/// `osvp/alive/server/*` — what agents watch.
pub fn all_servers_liveliness() -> String {
    format!("{PREFIX}/alive/server/*")
}

/// `osvp/alive/worker/{worker}` — liveliness token of a generative worker.
pub fn worker_liveliness(worker: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/alive/worker/{}", checked(worker)?))
}

/// `osvp/alive/worker/*` — what the server watches.
pub fn all_workers_liveliness() -> String {
    format!("{PREFIX}/alive/worker/*")
}

/// `osvp/worker/{worker}/proxy` — queryable on a generative worker; query payload: encoded
/// [`crate::messages::Message::ProxyRequest`]; replies: any number of encoded `ProxyProgress`,
/// then one `ProxyReply` or `Error` (the server queries without consolidation).
pub fn worker_proxy(worker: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/worker/{}/proxy", checked(worker)?))
}

/// `osvp/worker/{worker}/cancel` — queryable on a generative worker; query payload: encoded
/// [`crate::messages::Message::ProxyCancel`] from the server; reply: the same message echoed
/// once the job's command is killed (or was not running).
pub fn worker_cancel(worker: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/worker/{}/cancel", checked(worker)?))
}

/// `osvp/worker/{worker}/info` — queryable on a generative worker; reply: encoded
/// [`crate::messages::Message::WorkerInfo`] (its slots), asked by a server when the worker's
/// liveliness token appears.
pub fn worker_info(worker: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/worker/{}/info", checked(worker)?))
}

/// `osvp/worker/{worker}/*` — every queryable of one worker (what access control grants it).
pub fn worker_keys(worker: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/worker/{}/*", checked(worker)?))
}

/// The id in the chunk after `family` in `key` (e.g. the robot of `osvp/robot/r1/up/s1` for
/// `robot`, the server for `up`), if the key has that shape and the id is valid.
pub fn id_after<'k>(key: &'k str, family: &str) -> Option<&'k str> {
    let mut parts = key.split('/');
    if parts.next()? != PREFIX {
        return None;
    }
    let mut prev = "";
    for part in parts {
        if prev == family {
            return valid_id(part).then_some(part);
        }
        prev = part;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_single_chunk_and_parse_back() {
        assert_eq!(
            robot_uplink("ur5-a", "s1").as_deref(),
            Ok("osvp/robot/ur5-a/up/s1")
        );
        assert_eq!(id_after("osvp/robot/ur5-a/up/s1", "robot"), Some("ur5-a"));
        assert_eq!(id_after("osvp/robot/ur5-a/down/s1", "down"), Some("s1"));
        assert_eq!(id_after("osvp/alive/server/s2", "server"), Some("s2"));
        assert_eq!(id_after("osvp/alive/agent/r2", "agent"), Some("r2"));
        assert_eq!(id_after("other/robot/r/up", "robot"), None);
        for bad in ["", "a/b", "a*", "x$", "has space", &"x".repeat(65)] {
            assert!(robot_uplink(bad, "s1").is_err(), "{bad}");
            assert!(robot_uplink("r1", bad).is_err(), "{bad}");
            assert!(!valid_id(bad));
        }
        assert!(server_job("s1", "r1", "job-000012.s1").is_ok());
    }
}
