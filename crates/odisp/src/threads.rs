//! The worker-thread count for burn's CPU backend and our own parallel loops (one rayon pool).

use anyhow::{anyhow, Result};

pub fn init(threads: Option<usize>) -> Result<()> {
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(n) = threads {
        if n == 0 {
            return Err(anyhow!("--threads must be at least 1"));
        }
        b = b.num_threads(n);
    }
    // Fails only if the pool was already built (e.g. twice in one process): keep the first.
    let _ = b.build_global();
    Ok(())
}
