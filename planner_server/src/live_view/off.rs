//! A build without the `rerun` feature: the live view cannot be opened (its flags answer
//! [`LiveViewError::NotBuilt`]), so these types have no values and their methods never run.

use std::path::Path;

use super::{LiveTarget, LiveViewError};
use crate::plan::Plan;
use crate::server::JobRecord;

/// A live view (none can exist in this build).
#[derive(Clone)]
pub enum LiveView {}

impl LiveView {
    /// Always [`LiveViewError::NotBuilt`].
    pub fn open(_target: &LiveTarget, _application: &'static str) -> Result<Self, LiveViewError> {
        Err(LiveViewError::NotBuilt)
    }

    /// See the `rerun` build.
    pub fn log_plan(&self, _robot: &str, _plan: &Plan, _mesh: Option<&protocol::Mesh>) {
        match *self {}
    }

    /// See the `rerun` build.
    pub fn log_stage(
        &self,
        _robot: &str,
        _job: &str,
        _stage: &str,
        _stage_index: Option<u8>,
        _captured: Option<(usize, usize)>,
    ) {
        match *self {}
    }

    /// See the `rerun` build.
    pub fn log_dataset(
        &self,
        _robot: &str,
        _dir: &Path,
        _view_space: Option<(usize, f64)>,
    ) -> Result<usize, LiveViewError> {
        match *self {}
    }

    /// See the `rerun` build.
    pub fn flush(&self) {
        match *self {}
    }
}

/// Watches a server's jobs (none can exist in this build).
pub struct JobObserver(LiveView);

impl JobObserver {
    /// See the `rerun` build.
    pub fn new(view: LiveView, _view_space: Option<(usize, f64)>, _datasets: bool) -> Self {
        match view {}
    }

    /// See the `rerun` build.
    pub fn observe(&mut self, _jobs: &[JobRecord]) {
        match self.0 {}
    }
}

#[cfg(test)]
mod tests {
    use super::super::LiveViewArgs;
    use super::*;

    #[test]
    fn the_flags_say_this_build_has_no_live_view() {
        for args in [
            LiveViewArgs {
                rerun: Some("view.rrd".into()),
                rerun_connect: None,
            },
            LiveViewArgs {
                rerun: None,
                rerun_connect: Some("127.0.0.1:9876".into()),
            },
        ] {
            match args.open("osvp-test") {
                Err(e @ LiveViewError::NotBuilt) => {
                    assert!(e.to_string().starts_with("this build has no live view"))
                }
                Err(e) => panic!("{e}"),
                Ok(_) => panic!("a live view opened without the feature"),
            }
        }
        assert!(matches!(
            LiveViewArgs::default().open("osvp-test"),
            Ok(None)
        ));
    }
}
