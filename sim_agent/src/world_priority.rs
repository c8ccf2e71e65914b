//! The simulated world's share of the CPU.
//!
//! A real fleet's arms, cameras and their drivers run on other machines than the planning
//! server; the simulation runs them (rendering every capture) on the server's own cores. Left at
//! the same scheduling priority, sixteen rendering arms take most of a small machine and the
//! server's plans wait for CPU time that in a real deployment they would have. The simulated
//! world therefore runs at a higher nice value (a lower priority): the server gets the cores
//! when it needs them and the arms use the rest, so the server's latencies measure the server.
//!
//! Only Linux sets a nice value per thread; elsewhere [`lower_this_thread`] reports that it
//! cannot and the world runs at the server's priority.

/// Why the priority stays as it is.
#[derive(Debug, thiserror::Error)]
pub enum PriorityError {
    /// The system call failed.
    #[error("setting the thread's nice value: {0}")]
    Os(#[from] std::io::Error),
    /// This system has no per-thread nice value.
    #[error("per-thread nice values are Linux-only")]
    Unsupported,
    /// The global thread pool exists already (its threads keep their priority).
    #[error("the global thread pool: {0}")]
    Pool(#[from] rayon::ThreadPoolBuildError),
}

/// Raises the calling thread's nice value to `nice` (never lowers it: a lower value needs
/// privileges, and a thread that already yields more keeps doing so). Threads the caller
/// starts afterwards inherit it.
pub fn lower_this_thread(nice: i32) -> Result<(), PriorityError> {
    #[cfg(target_os = "linux")]
    {
        let tid = Some(rustix::thread::gettid());
        let now = rustix::process::getpriority_process(tid).map_err(std::io::Error::from)?;
        if nice > now {
            rustix::process::setpriority_process(tid, nice).map_err(std::io::Error::from)?;
        }
        Ok(())
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = nice;
        Err(PriorityError::Unsupported)
    }
}

/// The calling thread's nice value (Linux), for checks and logs.
pub fn this_thread_nice() -> Result<i32, PriorityError> {
    #[cfg(target_os = "linux")]
    {
        Ok(
            rustix::process::getpriority_process(Some(rustix::thread::gettid()))
                .map_err(std::io::Error::from)?,
        )
    }
    #[cfg(not(target_os = "linux"))]
    {
        Err(PriorityError::Unsupported)
    }
}

/// Builds the process's global rayon pool with every thread at `nice`: the simulated arms'
/// parallel work (held-out view rendering, reachability) runs there. Call it before anything
/// uses the global pool; the planning server keeps pools of its own at the normal priority.
pub fn lower_global_pool(nice: i32) -> Result<(), PriorityError> {
    rayon::ThreadPoolBuilder::new()
        .thread_name(|i| format!("osvp-world-{i}"))
        .start_handler(move |_| {
            if let Err(e) = lower_this_thread(nice) {
                tracing::warn!("the simulated world's pool keeps its priority: {e}");
            }
        })
        .build_global()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(target_os = "linux")]
    #[test]
    fn a_lowered_thread_and_the_threads_it_starts_run_at_the_nice_value() {
        let (own, child) = std::thread::spawn(|| {
            let before = this_thread_nice().expect("readable");
            lower_this_thread(before + 3).expect("raising the nice value needs no privilege");
            let own = this_thread_nice().expect("readable");
            // A lower request leaves it as it is.
            lower_this_thread(before).expect("no change");
            let child = std::thread::spawn(|| this_thread_nice().expect("readable"))
                .join()
                .expect("joined");
            (own - before, child - before)
        })
        .join()
        .expect("joined");
        assert_eq!(own, 3);
        assert_eq!(child, 3);
        // The spawning thread (this one) is untouched: the value is per thread.
        let main = this_thread_nice().expect("readable");
        let other = std::thread::spawn(|| this_thread_nice().expect("readable"))
            .join()
            .expect("joined");
        assert_eq!(main, other);
    }
}
