//! Thread names, so that `/proc/<pid>/task/*/comm`, `top -H` and `perf` tell a process's roles
//! apart when several share it (`hwr train`, `hwr bench system --in-process`).

/// Names the calling thread until the guard is dropped, then gives it back its previous name
/// (a pooled thread, e.g. tokio's `spawn_blocking`, may run other work later). Linux keeps the
/// first 15 bytes; elsewhere, and for names with an interior NUL, nothing happens.
#[must_use = "the name is restored when the guard is dropped"]
pub struct ThreadName {
    previous: Option<[u8; 16]>,
}

impl ThreadName {
    pub fn set(name: &str) -> ThreadName {
        #[cfg(target_os = "linux")]
        {
            let mut previous = [0u8; 16];
            let mut bytes: Vec<u8> = name.bytes().take(15).collect();
            if bytes.contains(&0) {
                return ThreadName { previous: None };
            }
            bytes.push(0);
            // SAFETY: PR_GET_NAME writes at most 16 bytes (NUL included) into `previous`;
            // PR_SET_NAME reads a NUL-terminated string of at most 16 bytes, which `bytes` is.
            let ok = unsafe {
                libc::prctl(
                    libc::PR_GET_NAME,
                    previous.as_mut_ptr() as libc::c_ulong,
                    0,
                    0,
                    0,
                ) == 0
                    && libc::prctl(libc::PR_SET_NAME, bytes.as_ptr() as libc::c_ulong, 0, 0, 0) == 0
            };
            ThreadName {
                previous: ok.then_some(previous),
            }
        }
        #[cfg(not(target_os = "linux"))]
        {
            let _ = name;
            ThreadName { previous: None }
        }
    }
}

impl Drop for ThreadName {
    fn drop(&mut self) {
        #[cfg(target_os = "linux")]
        if let Some(previous) = &self.previous {
            // SAFETY: `previous` is the NUL-terminated 16-byte buffer PR_GET_NAME filled.
            unsafe {
                libc::prctl(
                    libc::PR_SET_NAME,
                    previous.as_ptr() as libc::c_ulong,
                    0,
                    0,
                    0,
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::ThreadName;

    #[test]
    fn the_thread_gets_its_name_and_then_its_old_one_back() {
        std::thread::Builder::new()
            .name("before".into())
            .spawn(|| {
                let comm = || std::fs::read_to_string("/proc/thread-self/comm").unwrap();
                {
                    let _n = ThreadName::set("hwr-test-name-long-beyond");
                    #[cfg(target_os = "linux")]
                    assert_eq!(comm().trim_end(), "hwr-test-name-l");
                }
                #[cfg(target_os = "linux")]
                assert_eq!(comm().trim_end(), "before");
            })
            .unwrap()
            .join()
            .unwrap();
    }
}
