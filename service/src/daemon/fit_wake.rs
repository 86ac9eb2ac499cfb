//! The fit thread's wake-up of the daemon: an `eventfd` in the daemon's `WaitSet`, so a
//! finished fit's map is installed at once (no polling while a fit runs).

use std::sync::Arc;

use iceoryx2::prelude::{FileDescriptor, FileDescriptorBased, SynchronousMultiplexing};

use crate::{Error, Result};

/// A counter the fit thread increments ([`FitWake::notify`]) and the daemon's thread
/// waits on (attached to its `WaitSet`) and resets ([`FitWake::drain`]).
#[derive(Debug)]
pub struct FitWake {
    fd: FileDescriptor,
}

impl FitWake {
    /// A new, non-blocking `eventfd` (shared with the fit thread's callback).
    pub fn new() -> Result<Arc<Self>> {
        // SAFETY: eventfd has no memory preconditions; the fd is owned by `fd` below.
        let raw = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
        if raw < 0 {
            return Err(Error::FitThread(format!(
                "cannot create its wake-up eventfd: {}",
                std::io::Error::last_os_error()
            )));
        }
        let fd = FileDescriptor::new(raw).ok_or_else(|| {
            Error::FitThread(format!("eventfd {raw} is not a valid file descriptor"))
        })?;
        Ok(Arc::new(Self { fd }))
    }

    /// Wakes the daemon (called by the fit thread after each outcome).
    pub fn notify(&self) {
        let one = 1u64;
        // SAFETY: writes 8 bytes from a live u64 to an fd this struct owns. It cannot
        // block (EFD_NONBLOCK) and fails only if the counter would overflow, which
        // leaves the daemon woken anyway.
        let _ = unsafe {
            libc::write(
                self.raw(),
                (&one as *const u64).cast(),
                std::mem::size_of::<u64>(),
            )
        };
    }

    /// Resets the counter (the daemon's thread, after the WaitSet reported it).
    pub fn drain(&self) {
        let mut count = 0u64;
        // SAFETY: reads at most 8 bytes into a live u64 from an fd this struct owns;
        // EAGAIN (already drained) is fine.
        let _ = unsafe {
            libc::read(
                self.raw(),
                (&mut count as *mut u64).cast(),
                std::mem::size_of::<u64>(),
            )
        };
    }

    fn raw(&self) -> i32 {
        // SAFETY: the value is used at once, while `self` (its owner) is alive.
        unsafe { self.fd.native_handle() }
    }
}

impl FileDescriptorBased for FitWake {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.fd
    }
}

impl SynchronousMultiplexing for FitWake {}

#[cfg(test)]
mod tests {
    use super::*;
    use iceoryx2::prelude::WaitSetBuilder;
    use riskplan_types::services::Ipc;
    use std::time::{Duration, Instant};

    #[test]
    fn a_notify_from_another_thread_wakes_the_waitset_and_a_drain_resets_it() {
        let wake = FitWake::new().expect("eventfd");
        let waitset = WaitSetBuilder::new().create::<Ipc>().expect("waitset");
        let guard = waitset.attach_notification(&*wake).expect("attach");
        let remote = Arc::clone(&wake);
        let t = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            remote.notify();
            remote.notify();
        });
        let mut woken = 0;
        let start = Instant::now();
        while woken == 0 && start.elapsed() < Duration::from_secs(5) {
            waitset
                .wait_and_process_once_with_timeout(
                    |id| {
                        if id.has_event_from(&guard) {
                            wake.drain();
                            woken += 1;
                        }
                        iceoryx2::prelude::CallbackProgression::Continue
                    },
                    Duration::from_secs(5),
                )
                .expect("wait");
        }
        assert!(
            woken >= 1,
            "the WaitSet was not woken by the other thread's notify"
        );
        t.join().expect("notifier thread");
        // Both notifies are in: one drain resets them, and a further wait times out
        // without reporting the fd.
        wake.drain();
        let mut again = false;
        waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    again |= id.has_event_from(&guard);
                    iceoryx2::prelude::CallbackProgression::Continue
                },
                Duration::from_millis(30),
            )
            .expect("wait");
        assert!(!again, "a drained eventfd must not wake the WaitSet");
    }
}
