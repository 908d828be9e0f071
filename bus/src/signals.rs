//! Ctrl-C and SIGTERM as a flag every process's loops poll, so that each stops cleanly (its
//! last checkpoint, its outbox drained) instead of dying mid-write.

use std::sync::atomic::{AtomicBool, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn request_stop(_signal: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

/// Installs SIGINT and SIGTERM handlers that ask the process's loops to stop cleanly (Ctrl-C
/// in `run-sim.sh` stops every process this way), and returns the flag they set.
pub fn stop_on_signals() -> &'static AtomicBool {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe {
            libc::signal(sig, request_stop as *const () as libc::sighandler_t);
        }
    }
    &STOP
}
