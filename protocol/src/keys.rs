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

/// `osvp/server/status` — queryable on the server; reply: JSON server status
/// (version, uptime, robots, queues, workers, throughput and latency per stage, recent errors).
pub fn server_status() -> String {
    format!("{PREFIX}/server/status")
}

/// `osvp/server/jobs/{job}` — queryable on the server; reply: JSON job record. Query
/// `osvp/server/jobs/*` for all jobs.
pub fn server_job(job: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/server/jobs/{}", checked(job)?))
}

/// `osvp/server/jobs/*` — what the server's job queryable is declared on.
pub fn all_server_jobs() -> String {
    format!("{PREFIX}/server/jobs/*")
}

/// `osvp/robot/{robot}/status` — queryable on the agent; reply: JSON agent state, progress and
/// current job.
pub fn robot_status(robot: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/robot/{}/status", checked(robot)?))
}

/// `osvp/robot/{robot}/up` — put by the agent, subscribed by the server; payload: an encoded
/// [`crate::messages::Message`] (hello, captures, reachability, progress, uploads, errors).
pub fn robot_uplink(robot: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/robot/{}/up", checked(robot)?))
}

/// `osvp/robot/*/up` — what the server subscribes to.
pub fn all_robot_uplinks() -> String {
    format!("{PREFIX}/robot/*/up")
}

/// `osvp/robot/{robot}/down` — put by the server, subscribed by that robot's agent; payload: an
/// encoded [`crate::messages::Message`] (hello ack, view space, plan, cancel, errors, busy).
pub fn robot_downlink(robot: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/robot/{}/down", checked(robot)?))
}

/// `osvp/alive/agent/{robot}` — liveliness token of an agent (watched by the server).
pub fn agent_liveliness(robot: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/alive/agent/{}", checked(robot)?))
}

/// `osvp/alive/agent/*` — what the server watches.
pub fn all_agents_liveliness() -> String {
    format!("{PREFIX}/alive/agent/*")
}

/// `osvp/alive/server` — liveliness token of the planning server (watched by agents and
/// workers).
pub fn server_liveliness() -> String {
    format!("{PREFIX}/alive/server")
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
/// [`crate::messages::Message::ProxyRequest`]; reply: encoded `ProxyReply` or `Error`.
pub fn worker_proxy(worker: &str) -> Result<String, InvalidId> {
    Ok(format!("{PREFIX}/worker/{}/proxy", checked(worker)?))
}

/// The id in the chunk after `family` in `key` (e.g. the robot of `osvp/robot/r1/up` for
/// `robot`), if the key has that shape and the id is valid.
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
        assert_eq!(robot_uplink("ur5-a").as_deref(), Ok("osvp/robot/ur5-a/up"));
        assert_eq!(id_after("osvp/robot/ur5-a/up", "robot"), Some("ur5-a"));
        assert_eq!(id_after("osvp/alive/agent/r2", "agent"), Some("r2"));
        assert_eq!(id_after("other/robot/r/up", "robot"), None);
        for bad in ["", "a/b", "a*", "x$", "has space", &"x".repeat(65)] {
            assert!(robot_uplink(bad).is_err(), "{bad}");
            assert!(!valid_id(bad));
        }
        assert!(server_job("job-000012").is_ok());
    }
}
