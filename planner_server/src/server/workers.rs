//! Remote generative workers: who is alive, who is least loaded, and one proxy request over a
//! Zenoh query with a timeout.

use std::collections::BTreeMap;
use std::time::Duration;

use protocol::messages::{self, Message};
use protocol::Mesh;
use serde::Serialize;
use zenoh::Wait;

/// A live worker as monitoring sees it.
#[derive(Clone, Debug, Serialize)]
pub struct WorkerEntry {
    /// Worker id.
    pub worker: String,
    /// Requests in flight.
    pub in_flight: usize,
    /// Requests answered with a mesh.
    pub succeeded: usize,
    /// Requests that failed or timed out.
    pub failed: usize,
}

/// The live workers (by liveliness token) and their load.
#[derive(Debug, Default)]
pub struct Workers {
    live: BTreeMap<String, WorkerEntry>,
}

impl Workers {
    /// A worker's token appeared.
    pub fn joined(&mut self, worker: &str) {
        self.live
            .entry(worker.to_string())
            .or_insert_with(|| WorkerEntry {
                worker: worker.to_string(),
                in_flight: 0,
                succeeded: 0,
                failed: 0,
            });
    }

    /// A worker's token disappeared.
    pub fn left(&mut self, worker: &str) {
        self.live.remove(worker);
    }

    /// The least-loaded live worker not in `exclude` (ties: by id), marked busy.
    pub fn take(&mut self, exclude: &[String]) -> Option<String> {
        let id = self
            .live
            .values()
            .filter(|w| !exclude.contains(&w.worker))
            .min_by_key(|w| w.in_flight)?
            .worker
            .clone();
        if let Some(w) = self.live.get_mut(&id) {
            w.in_flight += 1;
        }
        Some(id)
    }

    /// A request to `worker` ended.
    pub fn done(&mut self, worker: &str, ok: bool) {
        if let Some(w) = self.live.get_mut(worker) {
            w.in_flight = w.in_flight.saturating_sub(1);
            if ok {
                w.succeeded += 1;
            } else {
                w.failed += 1;
            }
        }
    }

    /// Snapshot for monitoring.
    pub fn entries(&self) -> Vec<WorkerEntry> {
        self.live.values().cloned().collect()
    }
}

/// Sends an encoded `ProxyRequest` to the worker's queryable and waits for its `ProxyReply`
/// (or its error, or `timeout`). Blocking: run it off the event loop.
pub fn request_proxy(
    session: &zenoh::Session,
    worker: &str,
    request: Vec<u8>,
    timeout: Duration,
) -> Result<Mesh, String> {
    let key = protocol::keys::worker_proxy(worker).map_err(|e| e.to_string())?;
    let replies = session
        .get(key)
        .payload(request)
        .timeout(timeout)
        .wait()
        .map_err(|e| format!("query to {worker}: {e}"))?;
    // The channel closes when the query is finalised: after the reply, when the worker's
    // queryable disappears, or at the timeout.
    let reply = replies
        .recv()
        .map_err(|_| format!("no reply from {worker} within {timeout:?}"))?;
    let sample = reply.result().map_err(|e| {
        format!(
            "{worker} replied with an error: {}",
            String::from_utf8_lossy(&e.payload().to_bytes())
        )
    })?;
    match messages::decode(&sample.payload().to_bytes()) {
        Ok(Message::ProxyReply {
            positions,
            triangles,
            colors,
            ..
        }) => {
            let mesh = messages::proxy_mesh(&positions, &triangles, &colors);
            mesh.validate()
                .map_err(|e| format!("{worker}'s mesh: {e}"))?;
            Ok(mesh)
        }
        Ok(Message::Error { message, .. }) => Err(format!("{worker}: {message}")),
        Ok(_) => Err(format!("{worker} replied with an unexpected message")),
        Err(e) => Err(format!("{worker}'s reply: {e}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn least_loaded_worker_not_excluded() {
        let mut w = Workers::default();
        assert_eq!(w.take(&[]), None);
        w.joined("b");
        w.joined("a");
        assert_eq!(w.take(&[]).as_deref(), Some("a"));
        assert_eq!(w.take(&[]).as_deref(), Some("b"));
        assert_eq!(w.take(&["a".into()]).as_deref(), Some("b"));
        w.done("a", true);
        assert_eq!(w.take(&[]).as_deref(), Some("a"));
        w.left("a");
        assert_eq!(w.take(&["b".into()]), None);
        assert_eq!(w.entries().len(), 1);
    }
}
