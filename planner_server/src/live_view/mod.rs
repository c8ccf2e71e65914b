//! The live view: what planning and the fleet do, logged to the [rerun](https://rerun.io) viewer
//! as it happens (`--rerun FILE.rrd` writes a recording, `--rerun-connect ADDR` streams to a
//! running viewer). One home for every command that shows it (`planner_server plan` and `serve`,
//! `sim_agent fleet` and `demo`); built with the `rerun` cargo feature.
//!
//! Entity tree, one subtree per robot (`plan` names its robot after the mesh), world frame in
//! metres, z up:
//!
//! | entity | what |
//! |---|---|
//! | `robots/{robot}/view_space` | the candidate camera centres (points) |
//! | `robots/{robot}/views/{i}` | selected / captured view `i`: a pinhole camera at its pose |
//! | `robots/{robot}/views/{i}/image` | the image captured there, once taken |
//! | `robots/{robot}/path` | the visiting order through the views' centres (a line strip) |
//! | `robots/{robot}/carved` | the carved volume: seed points carved from the masks |
//! | `robots/{robot}/proxy` | the mesh the plan was made on (proxy / prior), or the object |
//! | `robots/{robot}/stage` | the job's stage over time (text log) |
//! | `robots/{robot}/stage_index` | the stage as a number over time (0 localize … 6 done) |
//! | `robots/{robot}/captured` | views captured so far, over time |
//!
//! Time is the `time` timeline: seconds since the view was opened.

use std::path::PathBuf;

use protocol::messages::JobStage;

#[cfg(feature = "rerun")]
mod on;
#[cfg(feature = "rerun")]
pub use on::{read_recording, EntityRecord, JobObserver, LiveView};

#[cfg(not(feature = "rerun"))]
mod off;
#[cfg(not(feature = "rerun"))]
pub use off::{JobObserver, LiveView};

/// The live-view flags every command that shows one takes.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct LiveViewArgs {
    /// Write a live view of the run to this rerun recording (`.rrd`; open it with
    /// `rerun FILE.rrd`). Needs a build with the `rerun` feature.
    #[arg(long, value_name = "FILE.rrd", conflicts_with = "rerun_connect")]
    pub rerun: Option<PathBuf>,
    /// Stream the live view to a running rerun viewer (`HOST:PORT`, e.g. 127.0.0.1:9876, or a
    /// `rerun+http://…/proxy` URL). Needs a build with the `rerun` feature.
    #[arg(long, value_name = "ADDR")]
    pub rerun_connect: Option<String>,
}

impl LiveViewArgs {
    /// Where the view goes, if anywhere.
    pub fn target(&self) -> Option<LiveTarget> {
        LiveTarget::from_flags(self.rerun.clone(), self.rerun_connect.clone())
    }

    /// Opens the view the flags ask for (none without flags); `application` names the
    /// recording.
    pub fn open(&self, application: &'static str) -> Result<Option<LiveView>, LiveViewError> {
        self.target()
            .map(|t| LiveView::open(&t, application))
            .transpose()
    }
}

/// Where the live view goes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LiveTarget {
    /// A recording file (`.rrd`), opened later with `rerun FILE.rrd`.
    File(PathBuf),
    /// A running viewer's gRPC address: `HOST:PORT` or a full
    /// `rerun+http://HOST:PORT/proxy` URL (`rerun` listens on 127.0.0.1:9876 by default).
    Connect(String),
}

impl LiveTarget {
    /// The target of the `--rerun FILE` / `--rerun-connect ADDR` pair (at most one is given;
    /// the file wins when both are).
    pub fn from_flags(file: Option<PathBuf>, connect: Option<String>) -> Option<Self> {
        file.map(Self::File).or(connect.map(Self::Connect))
    }

    /// The gRPC URL of a `Connect` address.
    pub fn url(addr: &str) -> String {
        if addr.contains("://") {
            addr.to_string()
        } else {
            format!("rerun+http://{addr}/proxy")
        }
    }
}

/// Why the live view failed.
#[derive(Debug, thiserror::Error)]
pub enum LiveViewError {
    /// This build has no live view.
    #[error("this build has no live view: rebuild with `cargo build --profile checked --workspace --features rerun`, as scripts/demo.sh does")]
    NotBuilt,
    /// The recording stream could not be opened.
    #[cfg(feature = "rerun")]
    #[error("rerun: {0}")]
    Stream(#[from] re_sdk::RecordingStreamError),
    /// A dataset could not be read.
    #[error(transparent)]
    Dataset(#[from] protocol::dataset::DatasetError),
    /// A file could not be read.
    #[error("{path}: {reason}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: std::io::Error,
    },
    /// An `.rrd` could not be decoded.
    #[error("{path}: not a readable rerun recording: {reason}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// A stage's place in the job's order (failed, cancelled and handed-over jobs end past done).
pub fn stage_index(stage: JobStage) -> u8 {
    match stage {
        JobStage::Localize => 0,
        JobStage::Reference => 1,
        JobStage::Proxy => 2,
        JobStage::Covering => 3,
        JobStage::Path => 4,
        JobStage::Executing => 5,
        JobStage::Done => 6,
        JobStage::Failed | JobStage::Cancelled | JobStage::HandedOver => 7,
    }
}
