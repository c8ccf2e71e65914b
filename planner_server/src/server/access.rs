//! Access control with Zenoh's own mechanisms: every party authenticates with user/password
//! (Zenoh's `usrpwd` transport authentication, a `user:password` dictionary file on the
//! router), and the router's access-control rules (default deny) give each username exactly
//! its keys. A robot's username is its robot id; it may
//! - publish only its uplinks `osvp/robot/{robot}/up/*`, subscribe only to its downlinks
//!   `osvp/robot/{robot}/down/*` (so it reads only its own plans), declare only its own liveliness
//!   token and status queryable;
//! - query only its own job records (`osvp/server/*/jobs/{robot}/*`; monitoring tells a robot
//!   nothing of other robots) and watch the servers' liveliness tokens.
//!
//! A worker may only serve its own queryables (proxy, cancel, info) and token; a monitor may
//! only query (every monitoring key, `osvp/server/**`). Other planning servers (peer routers) are trusted. Nobody but the server itself
//! can declare the monitoring queryables, so monitoring stays read-only. What the router sends out (egress) is
//! limited for the puts and queries that carry data; declarations and liveliness tokens flow
//! freely (they reveal only that a key exists).

use std::path::PathBuf;

use protocol::keys;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

/// TLS on the router's `tls/` endpoints (Zenoh's `transport_tls`): the certificate it presents
/// to every party, and the root CA it checks peer routers against when it connects to one.
/// Agents and workers connect to `tls/HOST:PORT` with the root CA that signed the certificate
/// (the certificate must name HOST).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TlsConfig {
    /// PEM certificate (chain) of this router.
    pub certificate: PathBuf,
    /// PEM private key of the certificate.
    pub private_key: PathBuf,
    /// PEM root CA for connecting to other routers over TLS (none: WebPKI roots).
    pub root_ca: Option<PathBuf>,
}

/// The Zenoh configuration entries (`transport/link/tls/...`, JSON values) for `tls`; files
/// that do not exist are an error here rather than a failed listener later.
pub fn tls_entries(tls: &TlsConfig) -> Result<Vec<(&'static str, String)>, String> {
    let path = |p: &PathBuf, what: &str| -> Result<String, String> {
        if !p.is_file() {
            return Err(format!("TLS {what} {} does not exist", p.display()));
        }
        let text = p
            .to_str()
            .ok_or_else(|| format!("TLS {what} path is not UTF-8"))?;
        serde_json::to_string(text).map_err(|e| e.to_string())
    };
    let mut entries = vec![
        (
            "transport/link/tls/listen_certificate",
            path(&tls.certificate, "certificate")?,
        ),
        (
            "transport/link/tls/listen_private_key",
            path(&tls.private_key, "private key")?,
        ),
    ];
    if let Some(ca) = &tls.root_ca {
        entries.push((
            "transport/link/tls/root_ca_certificate",
            path(ca, "root CA")?,
        ));
    }
    Ok(entries)
}

/// Who may connect and what each may do.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AccessConfig {
    /// The `user:password` dictionary (one pair per line) every connecting party is checked
    /// against.
    pub users_file: PathBuf,
    /// Robot ids; each is also the robot's username.
    pub robots: Vec<String>,
    /// Generative worker ids (usernames).
    pub workers: Vec<String>,
    /// Usernames that may only read monitoring keys.
    pub monitors: Vec<String>,
    /// Usernames of other planning servers (joined routers), trusted fully.
    pub servers: Vec<String>,
    /// This server's own username and password, for joining other routers.
    pub credentials: Option<(String, String)>,
}

fn rule(id: &str, flow: &str, messages: &[&str], keys: &[String]) -> Value {
    json!({
        "id": id,
        "permission": "allow",
        "flows": [flow],
        "messages": messages,
        "key_exprs": keys,
    })
}

fn invalid(id: &str) -> String {
    format!("'{id}' is not a valid id (one key chunk, no wildcards)")
}

/// The router's `access_control` section for `access`.
pub fn access_control(access: &AccessConfig) -> Result<Value, String> {
    let mut rules = Vec::new();
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    let everything = vec![format!("{}/**", keys::PREFIX)];
    let monitoring = vec![format!("{}/server/**", keys::PREFIX)];
    let declarations = [
        "declare_subscriber",
        "declare_queryable",
        "liveliness_token",
        "declare_liveliness_subscriber",
    ];
    // What every authenticated party may receive: declarations and liveliness (existence
    // only), and replies to its own queries.
    rules.push(rule(
        "out-declarations",
        "egress",
        &declarations,
        &everything,
    ));
    rules.push(rule("out-replies", "egress", &["reply"], &everything));
    rules.push(rule("in-monitoring", "ingress", &["query"], &monitoring));
    let server_alive = vec![keys::all_servers_liveliness()];
    rules.push(rule(
        "in-server-liveliness",
        "ingress",
        &["declare_liveliness_subscriber", "liveliness_query"],
        &server_alive,
    ));
    let mut common_subjects = Vec::new();
    for robot in &access.robots {
        let up = keys::robot_uplinks(robot).map_err(|_| invalid(robot))?;
        let down = keys::robot_downlinks(robot).map_err(|_| invalid(robot))?;
        let alive = keys::agent_liveliness(robot).map_err(|_| invalid(robot))?;
        let status = keys::robot_status(robot).map_err(|_| invalid(robot))?;
        let id = format!("robot-{robot}");
        rules.push(rule(&format!("{id}-put"), "ingress", &["put"], &[up]));
        rules.push(rule(
            &format!("{id}-subscribe"),
            "ingress",
            &["declare_subscriber"],
            std::slice::from_ref(&down),
        ));
        rules.push(rule(&format!("{id}-downlink"), "egress", &["put"], &[down]));
        rules.push(rule(
            &format!("{id}-token"),
            "ingress",
            &["liveliness_token"],
            &[alive],
        ));
        rules.push(rule(
            &format!("{id}-status"),
            "ingress",
            &["declare_queryable", "reply"],
            std::slice::from_ref(&status),
        ));
        rules.push(rule(
            &format!("{id}-status-query"),
            "egress",
            &["query"],
            &[status],
        ));
        // Monitoring tells a robot about its own jobs only.
        let jobs = keys::robot_jobs_on_any_server(robot).map_err(|_| invalid(robot))?;
        rules.push(rule(&format!("{id}-jobs"), "ingress", &["query"], &[jobs]));
        subjects.push(json!({ "id": id, "usernames": [robot] }));
        policies.push(json!({
            "id": format!("{id}-policy"),
            "rules": [
                format!("{id}-jobs"),
                format!("{id}-put"),
                format!("{id}-subscribe"),
                format!("{id}-downlink"),
                format!("{id}-token"),
                format!("{id}-status"),
                format!("{id}-status-query"),
            ],
            "subjects": [id],
        }));
        common_subjects.push(format!("robot-{robot}"));
    }
    for worker in &access.workers {
        // Its proxy, cancel and info queryables.
        let proxy = keys::worker_keys(worker).map_err(|_| invalid(worker))?;
        let alive = keys::worker_liveliness(worker).map_err(|_| invalid(worker))?;
        let id = format!("worker-{worker}");
        rules.push(rule(
            &format!("{id}-serve"),
            "ingress",
            &["declare_queryable", "reply"],
            std::slice::from_ref(&proxy),
        ));
        rules.push(rule(
            &format!("{id}-requests"),
            "egress",
            &["query"],
            &[proxy],
        ));
        rules.push(rule(
            &format!("{id}-token"),
            "ingress",
            &["liveliness_token"],
            &[alive],
        ));
        subjects.push(json!({ "id": id, "usernames": [worker] }));
        policies.push(json!({
            "id": format!("{id}-policy"),
            "rules": [format!("{id}-serve"), format!("{id}-requests"), format!("{id}-token")],
            "subjects": [id],
        }));
        common_subjects.push(format!("worker-{worker}"));
    }
    for monitor in &access.monitors {
        let id = format!("monitor-{monitor}");
        rules.push(rule(
            &format!("{id}-robot-status"),
            "ingress",
            &["query"],
            &[format!("{}/robot/*/status", keys::PREFIX)],
        ));
        subjects.push(json!({ "id": id, "usernames": [monitor] }));
        policies.push(json!({
            "id": format!("{id}-policy"),
            "rules": [format!("{id}-robot-status"), "in-monitoring".to_string()],
            "subjects": [id],
        }));
        common_subjects.push(id);
    }
    if !access.servers.is_empty() {
        let all_messages = [
            "put",
            "delete",
            "declare_subscriber",
            "query",
            "declare_queryable",
            "reply",
            "liveliness_token",
            "declare_liveliness_subscriber",
            "liveliness_query",
        ];
        rules.push(rule("server-in", "ingress", &all_messages, &everything));
        rules.push(rule("server-out", "egress", &all_messages, &everything));
        subjects.push(json!({ "id": "servers", "usernames": access.servers }));
        policies.push(json!({
            "id": "servers-policy",
            "rules": ["server-in", "server-out"],
            "subjects": ["servers"],
        }));
    }
    if !common_subjects.is_empty() {
        policies.push(json!({
            "id": "everyone",
            "rules": [
                "out-declarations",
                "out-replies",
                "in-server-liveliness",
            ],
            "subjects": common_subjects,
        }));
    }
    Ok(json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }))
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_example_configurations_parse_and_generate_rules() {
        for (name, text) in [
            (
                "server-acl.toml",
                include_str!("../../../config/server-acl.toml"),
            ),
            (
                "server-tls.toml",
                include_str!("../../../config/server-tls.toml"),
            ),
        ] {
            let config: crate::server::ServerConfig =
                toml::from_str(text).unwrap_or_else(|e| panic!("{name}: {e}"));
            let access = config.access.expect("an [access] section");
            assert!(access_control(&access).is_ok(), "{name}");
        }
        let tls: crate::server::ServerConfig =
            toml::from_str(include_str!("../../../config/server-tls.toml")).expect("parses");
        let tls = tls.tls.expect("a [tls] section");
        // Files that do not exist are reported before Zenoh tries to listen.
        assert!(tls_entries(&tls).is_err_and(|e| e.contains("does not exist")));
    }

    use super::*;

    #[test]
    fn each_robot_gets_only_its_own_keys() {
        let access = AccessConfig {
            robots: vec!["r1".into(), "r2".into()],
            workers: vec!["w1".into()],
            ..AccessConfig::default()
        };
        let acl = access_control(&access).expect("acl");
        let text = acl.to_string();
        assert!(text.contains("\"default_permission\":\"deny\""));
        let rules = acl["rules"].as_array().expect("rules");
        let put = rules
            .iter()
            .find(|r| r["id"] == "robot-r1-put")
            .expect("r1 put rule");
        assert_eq!(put["key_exprs"], json!(["osvp/robot/r1/up/*"]));
        let bad = AccessConfig {
            robots: vec!["r*".into()],
            ..AccessConfig::default()
        };
        assert!(access_control(&bad).is_err());
    }
}
