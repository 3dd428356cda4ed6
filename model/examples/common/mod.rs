//! What the development probes share.

/// Sets libtorch's thread count from the first command-line argument (2 when absent) and returns
/// it.
pub fn threads_from_args() -> i32 {
    let threads = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(2);
    tch::set_num_threads(threads);
    threads
}
