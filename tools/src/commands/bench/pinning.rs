//! CPU pinning for `--pin`: this process on CPU 0, the service's cycle thread (and the
//! echo peer) on CPU 1, the service's fit thread where `--fit-cpu` says.

use anyhow::{Result, bail};
use riskplan_service::cycle::FIT_THREAD_NAME;

use super::args::FitCpu;

/// Thread ids of process `pid` (0: the calling thread, as tid 0).
fn threads(pid: u32) -> Vec<i32> {
    if pid == 0 {
        return vec![0];
    }
    let mut t: Vec<i32> = std::fs::read_dir(format!("/proc/{pid}/task"))
        .map(|d| {
            d.flatten()
                .filter_map(|e| e.file_name().to_str()?.parse().ok())
                .collect()
        })
        .unwrap_or_default();
    if t.is_empty() {
        t.push(pid as i32);
    }
    t
}

/// Pins every thread of process `pid` (0: the calling thread) to `cpu`.
pub(super) fn pin(pid: u32, cpu: usize) -> Result<()> {
    threads(pid)
        .into_iter()
        .try_for_each(|tid| pin_thread(tid, cpu))
}

/// Pins the service: its cycle thread (and everything else) to CPU 1, its background
/// fit thread to CPU 0 beside this (mostly waiting) process, as a deployment on two
/// cores would, or with [`FitCpu::Cycle`] to CPU 1 as well.
pub(super) fn pin_service(pid: u32, fit_cpu: FitCpu) -> Result<()> {
    for tid in threads(pid) {
        let comm =
            std::fs::read_to_string(format!("/proc/{pid}/task/{tid}/comm")).unwrap_or_default();
        let cpu = if comm.trim() == FIT_THREAD_NAME && fit_cpu == FitCpu::Client {
            0
        } else {
            1
        };
        pin_thread(tid, cpu)?;
    }
    Ok(())
}

fn pin_thread(tid: i32, cpu: usize) -> Result<()> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET and sched_setaffinity
    // only read/write that set, whose size is passed.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(tid, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc != 0 {
        bail!(
            "sched_setaffinity(tid {tid}, cpu {cpu}): {}",
            std::io::Error::last_os_error()
        );
    }
    Ok(())
}
