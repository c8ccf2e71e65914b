//! The command-line flags of every party that joins the fleet as a client (`planner_server
//! status` / `worker`, `sim_agent fleet` / `diffusion-worker`, `robot_agent`): one group for
//! the connection and TLS, one for the secret. Secrets never come from argv (other users see
//! it in `ps`): only from a file or the `OSVP_PASSWORD` environment variable.

use std::path::{Path, PathBuf};

use super::{client_entries, tls_root_ca_entry, ClientConfigError};

/// The environment variable a password is read from when no `--password-file` is given.
pub const PASSWORD_ENV: &str = "OSVP_PASSWORD";

/// Where to connect and how to check the servers' certificates.
#[derive(Clone, Debug, PartialEq, Eq, clap::Args)]
pub struct ConnectArgs {
    /// Server endpoints, every router of a multi-server site in order of preference: a
    /// comma-separated list, the flag repeated, or both.
    #[arg(
        long,
        value_name = "ENDPOINT",
        value_delimiter = ',',
        default_value = "tcp/127.0.0.1:7447"
    )]
    pub connect: Vec<String>,
    /// PEM root CA of the servers' certificates, for `tls/` endpoints.
    #[arg(long, value_name = "PEM")]
    pub tls_root_ca: Option<PathBuf>,
}

impl ConnectArgs {
    /// The Zenoh client entries ([`client_entries`]) with the TLS root CA when given.
    pub fn entries(
        &self,
        credentials: Option<(&str, &str)>,
    ) -> Result<Vec<(&'static str, String)>, ClientConfigError> {
        let mut entries = client_entries(&self.connect, credentials)?;
        if let Some(ca) = &self.tls_root_ca {
            entries.push(tls_root_ca_entry(ca)?);
        }
        Ok(entries)
    }
}

/// A party's password, for a server with access control.
#[derive(Clone, Debug, Default, PartialEq, Eq, clap::Args)]
pub struct PasswordArgs {
    /// File holding the password (its first line), for a server with access control; without
    /// it the OSVP_PASSWORD environment variable is used when set.
    #[arg(long, value_name = "FILE")]
    pub password_file: Option<PathBuf>,
}

impl PasswordArgs {
    /// The password: the file's first line, else `OSVP_PASSWORD`, else none.
    pub fn password(&self) -> Result<Option<String>, ClientConfigError> {
        match &self.password_file {
            Some(file) => read_password_file(file).map(Some),
            None => Ok(std::env::var(PASSWORD_ENV).ok().filter(|p| !p.is_empty())),
        }
    }
}

/// The first line of a password file (a trailing newline is not part of the password).
pub fn read_password_file(file: &Path) -> Result<String, ClientConfigError> {
    let text = std::fs::read_to_string(file).map_err(|reason| ClientConfigError::PasswordFile {
        path: file.to_path_buf(),
        reason,
    })?;
    let password = text.lines().next().unwrap_or_default().to_string();
    if password.is_empty() {
        return Err(ClientConfigError::EmptyPassword(file.to_path_buf()));
    }
    Ok(password)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        connect: ConnectArgs,
        #[command(flatten)]
        password: PasswordArgs,
    }

    #[test]
    fn connect_takes_comma_lists_and_repeats_together() {
        let cli =
            Cli::try_parse_from(["x", "--connect", "tcp/a:1,tcp/b:2", "--connect", "tcp/c:3"])
                .expect("parse");
        assert_eq!(cli.connect.connect, ["tcp/a:1", "tcp/b:2", "tcp/c:3"]);
        let default = Cli::try_parse_from(["x"]).expect("parse");
        assert_eq!(default.connect.connect, ["tcp/127.0.0.1:7447"]);
    }

    #[test]
    fn no_password_flag_exists() {
        assert!(Cli::try_parse_from(["x", "--password", "secret"]).is_err());
    }

    #[test]
    fn a_password_file_gives_its_first_line_and_an_empty_one_is_an_error() {
        let dir = tempfile::tempdir().expect("temp dir");
        let file = dir.path().join("pw");
        std::fs::write(&file, "s3cret\n").expect("write");
        let args = PasswordArgs {
            password_file: Some(file.clone()),
        };
        assert_eq!(args.password().expect("read").as_deref(), Some("s3cret"));
        std::fs::write(&file, "\n").expect("write");
        assert!(matches!(
            args.password(),
            Err(ClientConfigError::EmptyPassword(_))
        ));
        let missing = PasswordArgs {
            password_file: Some(dir.path().join("missing")),
        };
        assert!(matches!(
            missing.password(),
            Err(ClientConfigError::PasswordFile { .. })
        ));
    }

    #[test]
    fn the_root_ca_joins_the_entries() {
        let dir = tempfile::tempdir().expect("temp dir");
        let ca = dir.path().join("ca.pem");
        std::fs::write(&ca, "pem").expect("write");
        let args = ConnectArgs {
            connect: vec!["tls/localhost:7447".into()],
            tls_root_ca: Some(ca),
        };
        let entries = args.entries(Some(("u", "p"))).expect("entries");
        assert!(entries
            .iter()
            .any(|(k, _)| *k == "transport/link/tls/root_ca_certificate"));
        assert!(entries
            .iter()
            .any(|(k, _)| *k == "transport/auth/usrpwd/user"));
    }
}
