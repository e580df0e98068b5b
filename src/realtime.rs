//! Scheduling for the threads that must keep up on the real clock: the control loop, and the
//! recorder that must not fall behind it. They ask the kernel for a real-time (FIFO) priority so a
//! busy machine cannot delay them by whole scheduler slices. Without the privilege they fall back to
//! a raised nice level, and say so.

/// What priority the calling thread ended up with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum ThreadPriority {
    RealtimeFifo,
    Niced,
    Default,
}

/// FIFO priority of the control thread: above ordinary work, below kernel threads that must run.
pub(crate) const CONTROL_PRIORITY: i32 = 40;
/// FIFO priority of the recorder: below control, above everything ordinary, so data reaches the disk
/// within its flush interval even on a loaded machine.
pub(crate) const RECORDER_PRIORITY: i32 = 20;

/// Raise the calling thread to FIFO `priority` (1..99), or as far as allowed.
pub(crate) fn raise_current_thread(priority: i32) -> ThreadPriority {
    let param = libc::sched_param { sched_priority: priority };
    // SAFETY: plain syscall wrappers on the calling thread with a valid parameter struct.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
        return ThreadPriority::RealtimeFifo;
    }
    // SAFETY: as above; `who = 0` is the calling thread.
    if unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, -10) } == 0 {
        tracing::warn!("no real-time scheduling allowed; running at nice -10");
        return ThreadPriority::Niced;
    }
    tracing::warn!("could not raise thread priority; timing may suffer under load");
    ThreadPriority::Default
}
