//! The background fit: a thread that fits the risk map of one cloud at a time while the
//! daemon's thread keeps planning on the map in use, so a state never waits behind a
//! fit (issue #6: the fit takes 5-20 ms, the OCP ~2 ms).
//!
//! The cloud is not copied: the daemon hands over the iceoryx2 sample itself, which
//! this module keeps alive (on the daemon's thread) until the outcome has been taken;
//! the worker reads the points in place, validates them ([`super::validate_cloud`],
//! against the map in use when the cloud was submitted: only an outcome changes the
//! map, and one cloud is in flight at a time) and fits them. The daemon holds the
//! newest cloud that arrives meanwhile and submits it next.

use std::ops::Deref;
use std::sync::Arc;
#[cfg(test)]
use std::sync::atomic::{AtomicI32, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::thread::JoinHandle;
use std::time::Duration;

use std::time::Instant;

use riskplan_types::wire::{CloudHeader, LabeledPoint, PlanStatus};

use super::config::{FitPriority, PlannerConfig};
use super::map_fit::{FitOutcome, MapFitter};
use super::validate_cloud;
use crate::risk_map::RiskMap;
use crate::sys::{self, GateClosed, ThreadPriority, YieldGate};

/// Name of the fit thread (as in `/proc/<pid>/task/<tid>/comm`).
pub const FIT_THREAD_NAME: &str = "riskplan-fit";

/// Nice value of the fit thread under [`FitPriority::Low`].
pub const FIT_THREAD_NICE: i32 = 10;

/// Applies `priority` to the calling thread (lowering a priority needs no privilege)
/// and logs it with the thread id (for `chrt -p`); a failure is logged and the fit runs
/// at the process's priority. Returns the thread id.
fn set_fit_priority(priority: FitPriority) -> i32 {
    let os = match priority {
        FitPriority::Normal => ThreadPriority::Normal,
        FitPriority::Low => ThreadPriority::Batch(FIT_THREAD_NICE),
        FitPriority::Idle => ThreadPriority::Idle,
    };
    // SAFETY: gettid has no preconditions.
    let tid = unsafe { libc::gettid() };
    match sys::set_thread_priority(os) {
        Ok(()) => tracing::info!(?priority, tid, "fit thread scheduling applied"),
        Err(error) => {
            tracing::warn!(%error, ?priority, tid, "could not set the fit thread's priority")
        }
    }
    tid
}

impl CloudOutcome {
    /// Wall time of the fit (ns; 0 for a cloud rejected before one).
    pub fn fit_ns(&self) -> u64 {
        self.fit.as_ref().map_or(0, |f| f.fit_ns)
    }
}

/// Validates and fits one cloud: what the fit thread does with a job, and what the
/// inline fit ([`super::Planner::take_cloud`]) does on the caller's thread.
pub(super) fn process_cloud(
    config: &PlannerConfig,
    fitter: &mut MapFitter,
    header: CloudHeader,
    map_timestamp_ns: Option<u64>,
    points: &[LabeledPoint],
    spare: Option<Box<RiskMap>>,
    counters: fn() -> (u64, u64),
) -> CloudOutcome {
    let (a0, b0) = counters();
    let start = Instant::now();
    let valid = validate_cloud(config, map_timestamp_ns, &header, points);
    let validate_ns = start.elapsed().as_nanos() as u64;
    let (a1, b1) = counters();
    let (fit, spare) = match valid {
        Ok(area) => (Ok(fitter.fit(area, points, spare)), None),
        Err(status) => (Err(status), spare),
    };
    CloudOutcome {
        header,
        fit,
        spare,
        validate_ns,
        validate_allocations: (a1 - a0, b1 - b0),
    }
}
use crate::{Error, Result};

/// A view of points that another owner keeps alive (see [`BackgroundFitter::submit`]).
struct SharedPoints {
    ptr: *const LabeledPoint,
    len: usize,
}

// SAFETY: the points are only read, and `BackgroundFitter` keeps their owner alive and
// unmoved-in-memory until the worker has finished with them (see `submit`).
unsafe impl Send for SharedPoints {}

struct Job {
    header: CloudHeader,
    map_timestamp_ns: Option<u64>,
    points: SharedPoints,
    spare: Option<Box<RiskMap>>,
}

/// What the fit thread made of one cloud.
#[derive(Debug)]
pub struct CloudOutcome {
    /// The cloud's header.
    pub header: CloudHeader,
    /// The fit, or why the cloud was rejected before one (the spare map comes back
    /// in [`CloudOutcome::spare`] then).
    pub fit: std::result::Result<FitOutcome, PlanStatus>,
    /// The spare map, when no fit took it.
    pub spare: Option<Box<RiskMap>>,
    /// Validation time (ns): the scan of the points.
    pub validate_ns: u64,
    /// Heap allocations and bytes made while validating (the zero-copy check).
    pub validate_allocations: (u64, u64),
}

/// Calls its function when dropped: the fit thread's last wake-up, also when a panic
/// unwinds it (its outcome channel is then closed, which the owner finds on waking).
struct WakeOnDrop<F: Fn()>(F);

impl<F: Fn()> Drop for WakeOnDrop<F> {
    fn drop(&mut self) {
        (self.0)();
    }
}

/// The fit thread and the cloud it is fitting. `K` owns the points (an iceoryx2 sample
/// in the daemon, a `Vec` in tests).
pub struct BackgroundFitter<K> {
    jobs: Option<Sender<Job>>,
    done: Receiver<CloudOutcome>,
    worker: Option<JoinHandle<()>>,
    /// The fit thread's kernel thread id, once it has applied its priority (0 before).
    #[cfg(test)]
    thread_id: Arc<AtomicI32>,
    /// The owner of the points being fitted; dropped once the outcome is taken.
    held: Option<K>,
    /// The gate the fit steps aside at while the cycle plans (`None`: it never does,
    /// `cycle.fit_yield_ms = 0`).
    gate: Option<Arc<YieldGate>>,
}

impl<K> std::fmt::Debug for BackgroundFitter<K> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BackgroundFitter")
            .field("busy", &self.held.is_some())
            .finish_non_exhaustive()
    }
}

impl<K: Deref<Target = [LabeledPoint]>> BackgroundFitter<K> {
    /// Starts the fit thread (`riskplan-fit`) with the configuration's validation rules
    /// and fit settings. `counters` reads the calling thread's allocation counters
    /// (`(allocations, bytes)`, for the zero-copy check; `|| (0, 0)` if none).
    #[cfg(test)]
    pub fn spawn(config: &PlannerConfig, counters: fn() -> (u64, u64)) -> Result<Self> {
        Self::spawn_with_wake(config, counters, || {})
    }

    /// As [`Self::spawn`]; the fit thread calls `wake` after each outcome it sends, and
    /// once more when it ends (also by a panic), so the owner can sleep until then
    /// instead of polling (the daemon: an eventfd in its WaitSet).
    pub fn spawn_with_wake(
        config: &PlannerConfig,
        counters: fn() -> (u64, u64),
        wake: impl Fn() + Send + 'static,
    ) -> Result<Self> {
        let (jobs, job_rx) = mpsc::channel::<Job>();
        let (done_tx, done) = mpsc::channel();
        let mut fitter = MapFitter::new(config);
        let gate = (config.cycle.fit_yield_ms > 0.0).then(|| {
            let gate = Arc::new(YieldGate::new());
            let max = Duration::from_secs_f64(config.cycle.fit_yield_ms * 1e-3);
            fitter.set_yield_gate(Arc::clone(&gate), max);
            gate
        });
        let config = config.clone();
        let priority = config.cycle.fit_priority;
        #[cfg(test)]
        let thread_id = Arc::new(AtomicI32::new(0));
        #[cfg(test)]
        let tid = Arc::clone(&thread_id);
        let worker = std::thread::Builder::new()
            .name(FIT_THREAD_NAME.into())
            .spawn(move || {
                let wake = WakeOnDrop(wake);
                let _applied_by = set_fit_priority(priority);
                #[cfg(test)]
                tid.store(_applied_by, Ordering::Release);
                for job in job_rx {
                    // SAFETY: `submit`'s contract: the owner keeps the points alive and
                    // in place until this outcome has been received.
                    let points =
                        unsafe { std::slice::from_raw_parts(job.points.ptr, job.points.len) };
                    let outcome = process_cloud(
                        &config,
                        &mut fitter,
                        job.header,
                        job.map_timestamp_ns,
                        points,
                        job.spare,
                        counters,
                    );
                    if done_tx.send(outcome).is_err() {
                        break;
                    }
                    (wake.0)();
                }
            })
            .map_err(|e| Error::FitThread(format!("cannot start it: {e}")))?;
        Ok(Self {
            jobs: Some(jobs),
            done,
            worker: Some(worker),
            #[cfg(test)]
            thread_id,
            held: None,
            gate,
        })
    }

    /// Closes the fit's yield gate until the guard is dropped: call it around a plan.
    /// The fit in flight waits at its next checkpoint meanwhile, for at most
    /// `cycle.fit_yield_ms` per cloud ([`MapFitter::set_yield_gate`]). With no fit in
    /// flight there is nothing to hold back (a fit is submitted only between plans):
    /// `None`, and the gate is not touched.
    pub fn yield_to_cycle(&self) -> Option<GateClosed> {
        self.gate
            .as_ref()
            .filter(|_| self.is_busy())
            .map(YieldGate::close)
    }

    /// The fit thread's kernel thread id once it has applied its `fit_priority` (it
    /// does so before its first fit), for checking its scheduling.
    #[cfg(test)]
    pub fn thread_id(&self) -> Option<i32> {
        Some(self.thread_id.load(Ordering::Acquire)).filter(|&t| t != 0)
    }

    /// True while a fit runs (its outcome not yet taken).
    pub fn is_busy(&self) -> bool {
        self.held.is_some()
    }

    /// Starts validating and fitting the cloud `header` whose points `owner` holds,
    /// for a planner whose map in use came from a cloud stamped `map_timestamp_ns`;
    /// `spare` is the map to write a refit into ([`super::Planner::take_spare`]). Returns `owner` back if a fit is
    /// still running or the fit thread is gone.
    ///
    /// # Safety
    /// The slice `owner` derefs to must stay at the same address and unchanged while
    /// `owner` is moved into and held by `self` (true for an iceoryx2 sample, whose
    /// payload lives in shared memory that the publisher does not write while it is
    /// loaned to a subscriber, and for a `Vec` or `Box` that is not mutated).
    pub unsafe fn submit(
        &mut self,
        header: CloudHeader,
        map_timestamp_ns: Option<u64>,
        owner: K,
        spare: Option<Box<RiskMap>>,
    ) -> std::result::Result<(), K> {
        let Some(jobs) = self.jobs.as_ref().filter(|_| self.held.is_none()) else {
            return Err(owner);
        };
        let points = SharedPoints {
            ptr: owner.as_ptr(),
            len: owner.len(),
        };
        // Held before the job is sent: the worker may finish at once.
        self.held = Some(owner);
        if jobs
            .send(Job {
                header,
                map_timestamp_ns,
                points,
                spare,
            })
            .is_err()
        {
            return Err(self.held.take().expect("just set"));
        }
        Ok(())
    }

    /// The finished fit's outcome, with the owner of its points, if the fit has ended.
    /// Errors when the fit thread died (a panic in the numerics).
    pub fn try_take(&mut self) -> Result<Option<(CloudOutcome, K)>> {
        if self.held.is_none() {
            return Ok(None);
        }
        match self.done.try_recv() {
            Ok(outcome) => Ok(self.release(outcome)),
            Err(TryRecvError::Empty) => Ok(None),
            Err(TryRecvError::Disconnected) => Err(self.died()),
        }
    }

    /// As [`Self::try_take`], waiting up to `timeout` for the fit to end.
    pub fn take_timeout(&mut self, timeout: Duration) -> Result<Option<(CloudOutcome, K)>> {
        if self.held.is_none() {
            return Ok(None);
        }
        match self.done.recv_timeout(timeout) {
            Ok(outcome) => Ok(self.release(outcome)),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(self.died()),
        }
    }

    fn release(&mut self, outcome: CloudOutcome) -> Option<(CloudOutcome, K)> {
        self.held.take().map(|k| (outcome, k))
    }

    fn died(&mut self) -> Error {
        self.stop();
        Error::FitThread("it ended unexpectedly".into())
    }
}

impl<K> BackgroundFitter<K> {
    /// Ends the thread after its current fit; the held points are released after it
    /// (the worker may still read them until it has ended).
    fn stop(&mut self) {
        self.jobs = None;
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
        self.held = None;
    }
}

impl<K> Drop for BackgroundFitter<K> {
    fn drop(&mut self) {
        self.stop();
    }
}
