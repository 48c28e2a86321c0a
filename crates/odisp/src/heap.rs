//! Keep freed memory in the process during training.
//!
//! A training step allocates and frees activations and gradients of up to hundreds of megabytes
//! each. glibc serves every allocation over 32 MB with a fresh `mmap` and returns it with `munmap`
//! on free, so the next step's buffers are page-faulted in again, page by page; at od640 that was
//! most of a step (`odisp bench --train --preset od640`, batch 16, 2 threads: 28.2 s per step with
//! glibc's defaults, 12.4 s with `MALLOC_MMAP_MAX_=0`; docs/TRAINING-SPEED.md). Serving large
//! allocations from the heap and never trimming it keeps those pages mapped from one step to the
//! next. The cost is that the process keeps its peak memory until it exits, which suits a training
//! run or a benchmark, not a long-lived server (so `odisp label` does not call this).

/// Serve every allocation from glibc's heap and never give freed memory back to the system.
/// Does nothing where the C library is not glibc.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator parameters; called before the training allocates.
    unsafe {
        libc::mallopt(libc::M_MMAP_MAX, 0);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
}
