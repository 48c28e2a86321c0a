//! The worker-thread count for burn's CPU backend and our own parallel loops (one rayon pool).

use anyhow::{anyhow, Result};

/// More worker threads than this is a typo, not a setting (each thread reserves its stack).
const MAX_THREADS: usize = 1024;

pub fn init(threads: Option<usize>) -> Result<()> {
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(n) = threads {
        if n == 0 || n > MAX_THREADS {
            return Err(anyhow!(
                "--threads {n}: expected 1 to {MAX_THREADS} (this machine has {} cores)",
                std::thread::available_parallelism().map_or(1, |c| c.get())
            ));
        }
        b = b.num_threads(n);
    }
    // Fails only if the pool was already built (e.g. twice in one process): keep the first.
    let _ = b.build_global();
    Ok(())
}
