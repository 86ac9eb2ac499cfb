//! `riskplan soak`: runs the planning service for many cycles at the highest rate a
//! client sustains (publish a state, wait for its trajectory, next) with moving
//! objects, and checks that nothing leaks and nothing is lost.
//!
//! The service is a private `riskplan-service` child (`--spawn`, the default) or the
//! same daemon in a thread (`--in-process`), in its own instance, iceoryx2 prefix and
//! root ([`SpawnedService`], as `replay` and `bench` use), never the default namespace.
//!
//! Workload: a paper case whose objects each move back and forth along a line
//! (amplitude `--amplitude` m, object `i` along direction `i` x the golden angle, phase
//! `0.7 i`), over a motion period sampled by `--clouds` clouds; a new cloud is
//! published every `--cloud-every` cycles (the next of the ring), so the risk map is
//! refitted regularly and consecutive clouds differ. The ego is driven in closed loop
//! (the replay's [`Driver`]: each answer is followed for 1/10 s of simulated time)
//! and reset to the case's start every `--episode-frames` cycles. Sequence numbers and
//! timestamps (+100 ms per cycle) increase throughout.
//!
//! Measured: resident memory (`VmRSS`, `RssAnon`, `RssShmem` of the service process
//! and of this client) after the warm-up, every `--sample-every` cycles and at the end;
//! the least-squares growth rate (KiB per 1000 cycles) and end - start; latency
//! percentiles (constant-memory histogram); statuses; deadline misses (the service's
//! counter); cloud accounting; inputs left unanswered and why. The command fails
//! (exit 1) if memory grew by more than `--max-growth-kib`, if a state went unanswered
//! without a reason the service counted, or if an answer was unusable (unknown status,
//! non-finite numbers, no nodes).
//!
//! `--garbage` runs the garbage soak instead ([`garbage`]): random bit patterns in
//! every field of states and clouds, each followed by valid states that must be
//! planned as without it, and the service's counters checked after every input.

mod garbage;
mod memory;
mod report;
mod run;
mod workload;

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use riskplan_types::wire::MAX_INTERVALS;

/// Simulated time per cycle (s): state timestamps advance by 100 ms.
pub const CYCLE_DT: f64 = 0.1;

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Planning cycles (states published and answered), warm-up included; with
    /// `--garbage`, the number of garbage inputs.
    #[arg(long, default_value_t = 100_000)]
    pub cycles: usize,
    /// Paper case (1, 2 or 3) whose objects move.
    #[arg(long, default_value_t = 1)]
    pub case: u8,
    /// About this many points per cloud (by point spacing; default the paper's 0.25 m
    /// grid, ~42k points).
    #[arg(long)]
    pub points: Option<usize>,
    /// A new cloud (the next of the ring) every this many cycles.
    #[arg(long, default_value_t = 2)]
    pub cloud_every: usize,
    /// Clouds in the ring: one period of the objects' motion.
    #[arg(long, default_value_t = 32)]
    pub clouds: usize,
    /// Amplitude (m) of each object's back-and-forth motion.
    #[arg(long, default_value_t = 1.5)]
    pub amplitude: f64,
    /// Cycles per episode; the ego restarts from the case's start after each.
    #[arg(long, default_value_t = 16)]
    pub episode_frames: usize,
    /// Cycles before the first memory sample (default: two passes over the cloud
    /// ring or 5 % of the cycles (at most 1000), whichever is more, at most half the
    /// cycles).
    #[arg(long)]
    pub warmup: Option<usize>,
    /// Cycles between memory samples (default: about 50 samples, at most 500 cycles apart).
    #[arg(long)]
    pub sample_every: Option<usize>,
    /// Shooting intervals N (default: the case's).
    #[arg(long)]
    pub intervals: Option<usize>,
    /// SQP iterations per level of a warm solve (`[sqp] warm_max_iterations`; 1 =
    /// real-time iteration; default the service's).
    #[arg(long, value_name = "K")]
    pub warm_iterations: Option<usize>,
    /// Cycle budget (ms) of the service (default: the service's).
    #[arg(long, value_name = "MS")]
    pub budget_ms: Option<f64>,
    /// Largest memory growth (KiB) after the warm-up allowed for either process, as
    /// end - start and as the fitted slope times the measured cycles.
    #[arg(long, default_value_t = 4096.0)]
    pub max_growth_kib: f64,
    /// How long to wait for each answer (s).
    #[arg(long, default_value_t = 30.0)]
    pub timeout: f64,
    /// Stop after this many seconds even if fewer than `--cycles` are done (at least
    /// the warm-up and 2 more cycles run; the report says how many were done).
    #[arg(long, value_name = "S")]
    pub max_seconds: Option<f64>,
    /// Start a private riskplan-service child process (the default).
    #[arg(long)]
    pub spawn: bool,
    /// Run the daemon in a thread of this process instead (service and client memory
    /// are then one process).
    #[arg(long, conflicts_with_all = ["spawn", "service_bin"])]
    pub in_process: bool,
    /// The riskplan-service binary (default: next to this executable, or
    /// $RISKPLAN_SERVICE_BIN).
    #[arg(long, value_name = "PATH")]
    pub service_bin: Option<PathBuf>,
    /// Write the report (settings, figures, memory samples) as JSON here.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// No progress bar and no progress lines (the report only).
    #[arg(long)]
    pub quiet: bool,
    /// The garbage soak: `--cycles` garbage inputs (states and clouds with random bit
    /// patterns in their fields), each followed by valid states that must be planned
    /// as without it; the service's counters are checked after every input.
    #[arg(long)]
    pub garbage: bool,
    /// Seed of the garbage soak's inputs (the same seed sends the same inputs).
    #[arg(long, requires = "garbage", default_value_t = 1)]
    pub seed: u64,
}

impl Args {
    fn validate(&self) -> Result<()> {
        if self.cycles < 4 {
            bail!("--cycles must be >= 4");
        }
        if self.cloud_every == 0 || self.clouds == 0 || self.episode_frames == 0 {
            bail!("--cloud-every, --clouds and --episode-frames must be >= 1");
        }
        if self.clouds > 4096 {
            bail!("--clouds must be <= 4096 (they are kept in memory)");
        }
        if !(self.amplitude.is_finite() && self.amplitude >= 0.0) {
            bail!("--amplitude must be finite and >= 0");
        }
        if let Some(n) = self.points
            && !(10..=2_000_000).contains(&n)
        {
            bail!("--points: {n} is outside 10..=2000000");
        }
        if let Some(n) = self.intervals
            && (n == 0 || n > MAX_INTERVALS)
        {
            bail!("--intervals: {n} is outside 1..={MAX_INTERVALS}");
        }
        if let Some(b) = self.budget_ms
            && !(b.is_finite() && b > 0.0)
        {
            bail!("--budget-ms must be > 0, got {b}");
        }
        if !(self.timeout.is_finite() && self.timeout > 0.0) {
            bail!("--timeout must be > 0 s");
        }
        if !(self.max_growth_kib.is_finite() && self.max_growth_kib >= 0.0) {
            bail!("--max-growth-kib must be finite and >= 0");
        }
        if self.warmup.is_some_and(|w| w + 2 > self.cycles) {
            bail!("--warmup must leave at least 2 cycles to measure");
        }
        if let Some(s) = self.max_seconds
            && !(s.is_finite() && s > 0.0)
        {
            bail!("--max-seconds must be > 0");
        }
        if self.sample_every == Some(0) {
            bail!("--sample-every must be >= 1");
        }
        Ok(())
    }

    fn warmup_cycles(&self) -> usize {
        self.warmup.unwrap_or_else(|| {
            let ring = 2 * self.clouds * self.cloud_every;
            ring.max((self.cycles / 20).min(1000)).min(self.cycles / 2)
        })
    }

    fn sample_period(&self) -> usize {
        self.sample_every
            .unwrap_or_else(|| ((self.cycles - self.warmup_cycles()) / 50).clamp(1, 500))
    }
}

pub fn run(args: Args) -> Result<()> {
    if args.garbage {
        return garbage::run(&args);
    }
    let report = run::run_soak(&args)?;
    print!("{}", report::summary(&report));
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&report).context("encoding the report")?;
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
        println!("report: {}", path.display());
    }
    if !report.failures.is_empty() {
        bail!("soak failed: {}", report.failures.join("; "));
    }
    Ok(())
}
