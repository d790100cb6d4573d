//! Real-time scheduling for the threads a flight depends on: the loop (SCHED_FIFO
//! [`LOOP_PRIORITY`]), then the estimator that feeds it its state and the motion-capture
//! receiver that feeds the estimator. Without it, a loaded machine starves the estimator and
//! the state-stale failsafe fires (seen twice under load at normal priority).

/// The loop's priority.
pub const LOOP_PRIORITY: i32 = 50;
/// The estimator's thread: just below the loop, above everything else.
pub const ESTIMATOR_PRIORITY: i32 = 49;
/// The NatNet receiver's thread.
pub const RECEIVER_PRIORITY: i32 = 48;
/// The VTOL link's I/O thread: it carries the IMU to the estimator, and the slots it shares
/// with it must never be held by a thread a loaded machine has descheduled.
pub const VTOL_IO_PRIORITY: i32 = 47;
/// The arm bus's I/O thread: its replies carry the joint angles the loop closes on.
pub const ARM_IO_PRIORITY: i32 = 46;
/// The hardware-in-the-loop simulator's thread (`pam-station hil`): below every thread of the
/// station, above everything else, so that the simulated vehicle keeps real time on a loaded
/// machine, as a real vehicle does.
pub const HIL_PRIORITY: i32 = 45;

/// Puts the thread behind `handle` on SCHED_FIFO at `priority`; says why not if refused.
pub fn make_realtime<T>(handle: &std::thread::JoinHandle<T>, priority: i32) -> Result<(), String> {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::thread::JoinHandleExt;
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: the pthread handle is valid while `handle` is (the thread is not joined or
        // detached before this returns) and `param` is a valid sched_param.
        let r =
            unsafe { libc::pthread_setschedparam(handle.as_pthread_t(), libc::SCHED_FIFO, &param) };
        if r == 0 {
            Ok(())
        } else {
            Err(format!(
                "SCHED_FIFO {priority} refused ({})",
                std::io::Error::from_raw_os_error(r)
            ))
        }
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = (handle, priority);
        Err("no real-time scheduling on this platform".into())
    }
}

/// Puts the calling thread on SCHED_FIFO at `priority`.
pub fn make_current_realtime(priority: i32) -> Result<(), String> {
    #[cfg(target_os = "linux")]
    {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: a plain syscall on the calling thread with a valid sched_param.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
            Ok(())
        } else {
            Err(format!(
                "SCHED_FIFO {priority} refused ({})",
                std::io::Error::last_os_error()
            ))
        }
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = priority;
        Err("no real-time scheduling on this platform".into())
    }
}

/// The scheduling policy and priority of the thread behind `handle` (for tests and reports).
pub fn policy<T>(handle: &std::thread::JoinHandle<T>) -> Option<(i32, i32)> {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::thread::JoinHandleExt;
        let mut policy = 0;
        let mut param = libc::sched_param { sched_priority: 0 };
        // SAFETY: as in make_realtime; both out-pointers are valid.
        let r =
            unsafe { libc::pthread_getschedparam(handle.as_pthread_t(), &mut policy, &mut param) };
        (r == 0).then_some((policy, param.sched_priority))
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = handle;
        None
    }
}
