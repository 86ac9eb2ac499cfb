//! [`YieldGate`]: a background thread steps aside while the cycle thread plans.
//!
//! On two cores the daemon's fit (5-10 ms per cloud) ran beside the cycle's solve and
//! slowed it by about 1.3x at the median and more in the tail (shared caches and
//! memory bandwidth, and the CPU itself when anything else runs), while the map it
//! produced is used only from the next state on. So the fit waits at its checkpoints
//! while the gate is closed, for a bounded time per fit, so that it cannot starve.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// Closed while the cycle thread plans; a background thread waits at
/// [`YieldGate::wait_open`] while it is closed.
#[derive(Debug, Default)]
pub struct YieldGate {
    /// The fast path of [`Self::wait_open`]: one load while the gate is open.
    closed_hint: AtomicBool,
    closed: Mutex<bool>,
    opened: Condvar,
    /// How many calls of [`Self::wait_open`] found the gate closed.
    waits: AtomicU64,
}

impl YieldGate {
    /// An open gate.
    pub fn new() -> Self {
        Self::default()
    }

    /// Closes the gate until the returned guard is dropped.
    pub fn close(self: &Arc<Self>) -> GateClosed {
        self.set(true);
        GateClosed(Arc::clone(self))
    }

    fn set(&self, closed: bool) {
        let mut c = self.closed.lock().unwrap_or_else(PoisonError::into_inner);
        *c = closed;
        self.closed_hint.store(closed, Ordering::Release);
        if !closed {
            self.opened.notify_all();
        }
    }

    /// Whether the gate is closed now.
    pub fn is_closed(&self) -> bool {
        self.closed_hint.load(Ordering::Acquire)
    }

    /// How many calls of [`Self::wait_open`] so far found the gate closed.
    pub fn waits(&self) -> u64 {
        self.waits.load(Ordering::Relaxed)
    }

    /// Waits while the gate is closed, until `until` at the latest; returns how long it
    /// waited (zero at once when the gate is open).
    pub fn wait_open(&self, until: Instant) -> Duration {
        if !self.is_closed() {
            return Duration::ZERO;
        }
        self.waits.fetch_add(1, Ordering::Relaxed);
        let t0 = Instant::now();
        let timeout = until.saturating_duration_since(t0);
        if timeout.is_zero() {
            return Duration::ZERO;
        }
        let c = self.closed.lock().unwrap_or_else(PoisonError::into_inner);
        let _unused = self
            .opened
            .wait_timeout_while(c, timeout, |closed| *closed)
            .unwrap_or_else(PoisonError::into_inner);
        t0.elapsed()
    }
}

/// Keeps a [`YieldGate`] closed; dropping it opens the gate.
#[derive(Debug)]
pub struct GateClosed(Arc<YieldGate>);

impl Drop for GateClosed {
    fn drop(&mut self) {
        self.0.set(false);
    }
}

/// A gate and the time until which one piece of background work may wait at it (its
/// share of pauses: past it the work runs on whatever the gate says).
#[derive(Debug, Clone)]
pub struct YieldTo {
    /// The gate.
    pub gate: Arc<YieldGate>,
    /// No wait at the gate lasts past this.
    pub until: Instant,
}

impl YieldTo {
    /// [`YieldGate::wait_open`] until `self.until`.
    pub fn wait(&self) -> Duration {
        self.gate.wait_open(self.until)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_open_gate_does_not_wait() {
        let g = Arc::new(YieldGate::new());
        let far = Instant::now() + Duration::from_secs(60);
        assert_eq!(g.wait_open(far), Duration::ZERO);
        drop(g.close());
        assert!(!g.is_closed());
        assert_eq!(g.wait_open(far), Duration::ZERO);
    }

    #[test]
    fn a_waiter_resumes_when_the_gate_opens() {
        let g = Arc::new(YieldGate::new());
        let closed = g.close();
        let waiter = {
            let g = Arc::clone(&g);
            std::thread::spawn(move || {
                let waited = g.wait_open(Instant::now() + Duration::from_secs(60));
                (waited, g.is_closed())
            })
        };
        std::thread::sleep(Duration::from_millis(30));
        drop(closed);
        let (waited, closed_after) = waiter.join().unwrap();
        // it waited for the gate (not for its 60 s limit) and saw it open
        assert!(waited >= Duration::from_millis(20), "waited {waited:?}");
        assert!(waited < Duration::from_secs(30), "waited {waited:?}");
        assert!(!closed_after);
    }

    #[test]
    fn a_closed_gate_holds_a_waiter_only_until_its_limit() {
        let g = Arc::new(YieldGate::new());
        let _closed = g.close();
        let waited = g.wait_open(Instant::now() + Duration::from_millis(20));
        assert!(waited >= Duration::from_millis(15), "waited {waited:?}");
        assert!(g.is_closed());
        // a limit in the past: no wait at all
        assert_eq!(g.wait_open(Instant::now()), Duration::ZERO);
    }
}
