//! Allocator settings for processes that run DDPG updates.
//!
//! libtorch allocates every intermediate tensor fresh and frees it a few microseconds later.
//! With glibc's default (dynamic) thresholds, blocks of a few hundred kilobytes — the
//! `[256, 400]` activations — keep going through `mmap`/`munmap` or trimming of the heap top, so
//! each update pays for page faults and zeroed pages: ~20% of the update in a `perf` profile of
//! `hwr bench learner` (kernel `exc_page_fault`, `clear_page_erms`), and 180 → 295 updates/s in
//! bf16 once fixed. Fixed thresholds keep those blocks on the heap for reuse.

/// Blocks up to this size come from the heap, not `mmap`.
const MMAP_THRESHOLD: i32 = 32 << 20;
/// Free memory at the top of the heap is returned to the kernel only beyond this.
const TRIM_THRESHOLD: i32 = 128 << 20;

/// Applies the settings above to this process (glibc; elsewhere a no-op). Idempotent. The cost
/// is up to ~128 MiB of freed memory kept by the process rather than returned.
pub fn tune_allocator_for_updates() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator parameters; it is safe to call at any time.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD);
        libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD);
    }
}
