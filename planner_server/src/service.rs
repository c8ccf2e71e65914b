//! A service on its own tokio runtime, running until stopped: the planning server's edge and the
//! generative worker. Stopping (or dropping) signals the serving task, waits for it to finish
//! its shutdown (tokens undeclared, session closed) and shuts the runtime down.

use std::future::Future;
use std::time::Duration;

use tokio::sync::watch;

/// A running service.
pub struct Service {
    stop: watch::Sender<bool>,
    runtime: Option<tokio::runtime::Runtime>,
    done: Option<tokio::task::JoinHandle<()>>,
}

impl Service {
    /// A multi-threaded runtime with two worker threads named `name`.
    pub fn runtime(name: &str) -> std::io::Result<tokio::runtime::Runtime> {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name(name)
            .enable_all()
            .build()
    }

    /// Runs `serving` on `runtime`; it should return soon after `stop` says `true`.
    pub fn spawn(
        runtime: tokio::runtime::Runtime,
        stop: watch::Sender<bool>,
        serving: impl Future<Output = ()> + Send + 'static,
    ) -> Self {
        let done = runtime.spawn(serving);
        Self {
            stop,
            runtime: Some(runtime),
            done: Some(done),
        }
    }

    /// Signals the service to stop and waits for it.
    pub fn stop(&mut self) {
        let _ = self.stop.send(true);
        if let (Some(runtime), Some(done)) = (self.runtime.take(), self.done.take()) {
            let _ = runtime.block_on(done);
            runtime.shutdown_timeout(Duration::from_secs(2));
        }
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        self.stop();
    }
}
