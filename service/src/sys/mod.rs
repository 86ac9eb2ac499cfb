//! What the planner asks of the operating system: scheduling of its threads and the
//! CPU latency request. The lowest layer of the crate (it knows no planner type), so
//! both the cycle (the fit thread's priority) and the daemon (the cycle thread's) use it.

pub mod cpu_latency;
mod yield_gate;

pub use yield_gate::{GateClosed, YieldGate, YieldTo};

use tracing::info;

use crate::{Error, Result};

/// Puts the calling thread under `SCHED_FIFO` at `priority` (0: leaves it alone);
/// the error names `cycle.realtime_priority` and what is missing.
pub fn set_realtime(priority: u8) -> Result<()> {
    if priority == 0 {
        return Ok(());
    }
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: `param` is a valid sched_param; pid 0 is the calling thread.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc != 0 {
        return Err(Error::InvalidSetting {
            name: "cycle.realtime_priority",
            reason: format!(
                "SCHED_FIFO at {priority}: {} (needs CAP_SYS_NICE or `ulimit -r {priority}`; \
                 0 = normal scheduling)",
                std::io::Error::last_os_error()
            ),
        });
    }
    info!(priority, "cycle thread runs SCHED_FIFO");
    Ok(())
}

/// How a background thread yields to the cycle thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ThreadPriority {
    /// The process's own.
    Normal,
    /// `SCHED_BATCH` at this nice value (lowering a priority needs no privilege): the
    /// nice value's share of a core, but the thread never preempts another on waking
    /// up (the kernel switches to a batch thread only at a tick or on a free CPU).
    Batch(i32),
    /// `SCHED_IDLE`: runs only when nothing else wants the CPU.
    Idle,
}

/// Applies `priority` to the calling thread; the OS error if it refused.
pub fn set_thread_priority(priority: ThreadPriority) -> std::io::Result<()> {
    // SAFETY: gettid has no preconditions; setpriority and sched_setscheduler only
    // change the scheduling of the given thread (Linux: per thread for a thread id).
    let rc = unsafe {
        let tid = libc::gettid();
        match priority {
            ThreadPriority::Normal => 0,
            ThreadPriority::Batch(nice) => {
                let param = libc::sched_param { sched_priority: 0 };
                match libc::sched_setscheduler(tid, libc::SCHED_BATCH, &param) {
                    0 => libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, nice),
                    rc => rc,
                }
            }
            ThreadPriority::Idle => {
                let param = libc::sched_param { sched_priority: 0 };
                libc::sched_setscheduler(tid, libc::SCHED_IDLE, &param)
            }
        }
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}
