//! SIGINT / SIGTERM for training runs: the first signal only sets a flag that the training loops
//! read between steps (they finish the step, write a checkpoint and stop with [`Error::Interrupted`],
//! exit code 128 + signal: 130 / 143); the handler is installed with `SA_RESETHAND`, so a second
//! signal ends the process at once, as usual.
use crate::error::Error;
use std::sync::atomic::{AtomicI32, Ordering};

static PENDING: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    // Only an atomic store: async-signal-safe.
    PENDING.store(sig, Ordering::SeqCst);
}

/// Install the handler for SIGINT and SIGTERM (idempotent).
pub fn install() {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: a zeroed sigaction with a handler that only stores to an atomic, an emptied mask
        // and SA_RESETHAND | SA_RESTART is a valid argument; the old action is not needed.
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
            libc::sigemptyset(&mut sa.sa_mask);
            sa.sa_flags = libc::SA_RESETHAND | libc::SA_RESTART;
            libc::sigaction(sig, &sa, std::ptr::null_mut());
        }
    }
}

/// The signal received since [`install`], if any.
pub fn pending() -> Option<i32> {
    match PENDING.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// The error a training loop returns after checkpointing at `step` because of `signal`.
pub fn interrupted(signal: i32, step: u64, run_dir: &std::path::Path) -> Error {
    let name = if signal == libc::SIGINT { "SIGINT" } else { "SIGTERM" };
    Error::Interrupted {
        signal,
        msg: format!(
            "{name} received: stopped after step {step} with a checkpoint written; continue with the same command and --resume {}",
            run_dir.display()
        ),
    }
}
