//! How a party joins the fleet's Zenoh network as a client — agents, workers and monitors
//! alike: the configuration entries, as `(key, JSON5 value)` pairs for
//! `zenoh::Config::insert_json5`, so every party configures its session the same way without
//! this crate opening one.

use std::path::{Path, PathBuf};

#[cfg(feature = "cli")]
pub mod args;

/// Why the client entries could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ClientConfigError {
    /// The TLS root CA file is not there.
    #[error("TLS root CA {0} does not exist")]
    MissingRootCa(PathBuf),
    /// Zenoh takes the CA's path as a string.
    #[error("TLS root CA path {0} is not UTF-8")]
    NonUtf8RootCa(PathBuf),
    /// A password file could not be read.
    #[error("reading the password file {path}: {reason}")]
    PasswordFile {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: std::io::Error,
    },
    /// A password file holds no password.
    #[error("the password file {0} is empty")]
    EmptyPassword(PathBuf),
    /// A value does not serialise to JSON.
    #[error("configuration value: {0}")]
    Json(#[from] serde_json::Error),
}

/// Client mode on `connect`, multicast scouting off, quick reconnects, and the user/password
/// when given (a server with access control grants the user's keys only).
pub fn client_entries(
    connect: &[String],
    credentials: Option<(&str, &str)>,
) -> Result<Vec<(&'static str, String)>, ClientConfigError> {
    let mut entries = vec![
        ("mode", "\"client\"".to_string()),
        ("connect/endpoints", serde_json::to_string(connect)?),
        ("scouting/multicast/enabled", "false".to_string()),
        // Reconnect quickly to a restarted router or the next of `connect` (Zenoh's default
        // backs off to seconds, longer than a server waits before cancelling a lost robot).
        (
            "connect/retry",
            r#"{"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}"#
                .to_string(),
        ),
    ];
    if let Some((user, password)) = credentials {
        entries.push(("transport/auth/usrpwd/user", serde_json::to_string(user)?));
        entries.push((
            "transport/auth/usrpwd/password",
            serde_json::to_string(password)?,
        ));
    }
    Ok(entries)
}

/// The root CA (PEM) that a server's TLS certificate is checked against, for `tls/` endpoints
/// (the certificate must name the endpoint's host).
pub fn tls_root_ca_entry(root_ca: &Path) -> Result<(&'static str, String), ClientConfigError> {
    if !root_ca.is_file() {
        return Err(ClientConfigError::MissingRootCa(root_ca.to_path_buf()));
    }
    let path = root_ca
        .to_str()
        .ok_or_else(|| ClientConfigError::NonUtf8RootCa(root_ca.to_path_buf()))?;
    Ok((
        "transport/link/tls/root_ca_certificate",
        serde_json::to_string(path)?,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entries_quote_values_and_add_credentials_only_when_given() {
        let connect = vec!["tcp/127.0.0.1:7447".to_string()];
        let plain = client_entries(&connect, None).expect("entries");
        assert!(plain.contains(&("connect/endpoints", r#"["tcp/127.0.0.1:7447"]"#.into())));
        assert!(plain.iter().all(|(k, _)| !k.starts_with("transport/auth")));
        let with = client_entries(&connect, Some(("r1", "pa\"ss"))).expect("entries");
        assert!(with.contains(&("transport/auth/usrpwd/password", r#""pa\"ss""#.into())));
    }

    #[test]
    fn a_missing_root_ca_is_an_error() {
        let dir = tempfile::tempdir().expect("temp dir");
        let missing = dir.path().join("ca.pem");
        assert!(matches!(
            tls_root_ca_entry(&missing),
            Err(ClientConfigError::MissingRootCa(_))
        ));
        std::fs::write(&missing, "pem").expect("write");
        let (key, value) = tls_root_ca_entry(&missing).expect("entry");
        assert_eq!(key, "transport/link/tls/root_ca_certificate");
        assert_eq!(value, serde_json::to_string(&missing).expect("json"));
    }
}
