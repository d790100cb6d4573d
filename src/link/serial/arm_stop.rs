//! Stopping a Protocol 1.0 arm when the process ends abnormally. A 1.0 servo has no bus
//! watchdog: one that stops hearing from the station keeps its last Moving Speed forever. So
//! while a 1.0 arm thread runs, SIGINT and SIGTERM, and a panic on any thread, first ask every
//! such thread to send speed 0 then torque off:
//! - a signal only sets a flag (all a handler may do); the arm thread sees it within a cycle,
//!   stops its arm, and the last one to finish re-raises the signal with its default action, so
//!   the process ends as it would have;
//! - a panic runs the previous hook (the message), then waits up to 100 ms for the arm threads.
//!
//! Under 2.0 nothing is installed: the servos' own watchdog stops them.

use crate::vehicle::ArmProtocol;
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicUsize, Ordering};
use std::sync::Once;
use std::time::{Duration, Instant};

/// 0: no request; a signal number; or [`PANIC`].
static REQUEST: AtomicI32 = AtomicI32::new(0);
const PANIC: i32 = -1;
/// 1.0 arm threads running, and how many of them have stopped their arm since the request.
static ACTIVE: AtomicUsize = AtomicUsize::new(0);
static STOPPED: AtomicUsize = AtomicUsize::new(0);
static INSTALL: Once = Once::new();

extern "C" fn on_signal(sig: libc::c_int) {
    // Async-signal-safe: atomics, signal() and raise() only.
    if ACTIVE.load(Ordering::SeqCst) == 0 {
        // No arm to stop (any more): the signal's default action, now.
        // SAFETY: both are async-signal-safe.
        unsafe {
            libc::signal(sig, libc::SIG_DFL);
            libc::raise(sig);
        }
        return;
    }
    REQUEST.store(sig, Ordering::SeqCst);
}

fn install() {
    INSTALL.call_once(|| {
        for sig in [libc::SIGINT, libc::SIGTERM] {
            // SAFETY: `on_signal` only stores to an atomic, which is async-signal-safe.
            unsafe {
                libc::signal(
                    sig,
                    on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t,
                );
            }
        }
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            previous(info);
            if ACTIVE.load(Ordering::SeqCst) == 0 {
                return;
            }
            let _ = REQUEST.compare_exchange(0, PANIC, Ordering::SeqCst, Ordering::SeqCst);
            let deadline = Instant::now() + Duration::from_millis(100);
            while STOPPED.load(Ordering::SeqCst) < ACTIVE.load(Ordering::SeqCst)
                && Instant::now() < deadline
            {
                std::thread::sleep(Duration::from_millis(1));
            }
            // The arms are stopped; a process that goes on (a caught panic) may connect again.
            if REQUEST
                .compare_exchange(PANIC, 0, Ordering::SeqCst, Ordering::SeqCst)
                .is_ok()
            {
                STOPPED.store(0, Ordering::SeqCst);
            }
        }));
    });
}

/// The end of the process, re-raised once no 1.0 arm is left to stop.
fn reraise_if_last() {
    let sig = REQUEST.load(Ordering::SeqCst);
    if sig > 0 && STOPPED.load(Ordering::SeqCst) >= ACTIVE.load(Ordering::SeqCst) {
        // SAFETY: restoring the default action and raising the signal the process was sent.
        unsafe {
            libc::signal(sig, libc::SIG_DFL);
            libc::raise(sig);
        }
    }
}

/// One arm thread's registration: under 1.0 it counts as an arm to stop.
pub(super) struct StopGuard {
    active: bool,
    done: AtomicBool,
}

/// Registers an arm thread of `protocol` (installing the handlers once, under 1.0).
pub(super) fn register(protocol: ArmProtocol) -> StopGuard {
    let active = protocol == ArmProtocol::V1;
    if active {
        install();
        ACTIVE.fetch_add(1, Ordering::SeqCst);
    }
    StopGuard {
        active,
        done: AtomicBool::new(false),
    }
}

impl StopGuard {
    /// Whether a signal or a panic asks this arm to stop now.
    pub(super) fn requested(&self) -> bool {
        self.active && REQUEST.load(Ordering::SeqCst) != 0
    }

    /// This arm is stopped (speed 0, torque off): once per guard.
    pub(super) fn done(&self) {
        if !self.active || self.done.swap(true, Ordering::SeqCst) {
            return;
        }
        if REQUEST.load(Ordering::SeqCst) != 0 {
            STOPPED.fetch_add(1, Ordering::SeqCst);
            reraise_if_last();
        }
    }
}

impl Drop for StopGuard {
    fn drop(&mut self) {
        if !self.active {
            return;
        }
        let counted = self.done.load(Ordering::SeqCst) && REQUEST.load(Ordering::SeqCst) != 0;
        ACTIVE.fetch_sub(1, Ordering::SeqCst);
        if counted {
            STOPPED.fetch_sub(1, Ordering::SeqCst);
        }
        reraise_if_last();
    }
}
