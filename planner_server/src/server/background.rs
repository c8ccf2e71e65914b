//! A named thread that runs until asked to stop: the server's event loop and the simulated
//! worker's request loop. Stopping (or dropping the handle) sets the flag and joins the thread.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// The stop flag a background loop polls.
#[derive(Clone, Debug, Default)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// Whether the loop should end.
    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// A running background thread; dropping it stops and joins it.
#[derive(Debug)]
pub struct BackgroundThread {
    stop: StopFlag,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl BackgroundThread {
    /// Spawns `body` on a thread named `name`; `body` returns once its flag is set.
    pub fn spawn(
        name: String,
        body: impl FnOnce(StopFlag) + Send + 'static,
    ) -> std::io::Result<Self> {
        let stop = StopFlag::default();
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name(name)
            .spawn(move || body(flag))?;
        Ok(Self {
            stop,
            thread: Some(thread),
        })
    }

    /// Asks the loop to end and waits for it.
    pub fn stop(&mut self) {
        self.stop.0.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for BackgroundThread {
    fn drop(&mut self) {
        self.stop();
    }
}
