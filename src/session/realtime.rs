//! Scheduling for the real-time control thread: ask the kernel for a real-time (FIFO) priority so a
//! busy machine cannot delay a tick by a whole scheduler slice. Without the privilege it falls back
//! to a raised nice level, and says so once.

/// What priority the calling thread ended up with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ThreadPriority {
    RealtimeFifo,
    Niced,
    Default,
}

/// FIFO priority for the control thread: above ordinary work, below kernel threads that must run.
const FIFO_PRIORITY: i32 = 40;

/// Raise the calling thread's priority as far as allowed.
pub fn raise_current_thread() -> ThreadPriority {
    let param = libc::sched_param { sched_priority: FIFO_PRIORITY };
    // SAFETY: plain syscall wrappers on the calling thread with a valid parameter struct.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
        return ThreadPriority::RealtimeFifo;
    }
    // SAFETY: as above; `who = 0` is the calling thread.
    if unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, -10) } == 0 {
        tracing::warn!("control thread: no real-time scheduling allowed; running at nice -10");
        return ThreadPriority::Niced;
    }
    tracing::warn!("control thread: could not raise priority; timing jitter may be larger under load");
    ThreadPriority::Default
}
