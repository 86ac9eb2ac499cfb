//! The bench's command line ([`Args`]) and its library form ([`BenchOptions`]).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Result, bail};
use riskplan_service::cycle::FitPriority;
use riskplan_types::wire::MAX_INTERVALS;
use serde::Serialize;

use super::DEFAULT_CYCLES;
use super::DEFAULT_PINGS_PER_CYCLE;
use super::ego::EgoMode;
use super::workload::DEFAULT_WOBBLE;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Planning cycles of the main run (N = 50, the paper's ~42k points); each baseline
    /// gets as many.
    #[arg(long, default_value_t = DEFAULT_CYCLES)]
    pub cycles: usize,
    /// Cycles per sweep point (default: cycles / 5, at least 20).
    #[arg(long)]
    pub sweep_cycles: Option<usize>,
    /// Cloud sizes of the sweep (points, comma separated), made by point spacing.
    #[arg(long, value_delimiter = ',', default_values_t = vec![1_000usize, 10_000, 40_000, 160_000])]
    pub points: Vec<usize>,
    /// Shooting intervals N of the sweep (comma separated).
    #[arg(long, value_delimiter = ',', default_values_t = vec![25usize, 50, 100, 200])]
    pub intervals: Vec<usize>,
    /// Pin this process to CPU 0, the service and the echo peer to CPU 1.
    #[arg(long)]
    pub pin: bool,
    /// Paper case (1, 2 or 3).
    #[arg(long, default_value_t = 1)]
    pub case: u8,
    /// Only the main run (no sweeps).
    #[arg(long)]
    pub no_sweep: bool,
    /// Frames per episode (10 Hz); the ego restarts from the case's start after each.
    #[arg(long, default_value_t = 16)]
    pub episode_frames: usize,
    /// Ego states: `closed` (follow each received trajectory for one cycle period) or
    /// `open` (the scripted path: constant speed, steering held).
    #[arg(long, value_enum, default_value_t = EgoMode::Closed)]
    pub ego: EgoMode,
    /// Largest displacement (m) of each object from one cloud to the next (every cloud
    /// differs anyway by its jitter seed).
    #[arg(long, value_name = "M", default_value_t = DEFAULT_WOBBLE)]
    pub object_wobble: f64,
    /// Cycles per block; full cycles, pings and in-process cycles take turns by block.
    #[arg(long, default_value_t = 10)]
    pub block: usize,
    /// Raw round trips per cycle (each of the one-point and the cloud-sized ping): they
    /// are cheap, and a p99 needs far more samples than a cycle count gives.
    #[arg(long, default_value_t = DEFAULT_PINGS_PER_CYCLE)]
    pub pings: usize,
    /// Cycle budget (ms) of the service and the in-process planner (default: the service's).
    #[arg(long, value_name = "MS")]
    pub budget_ms: Option<f64>,
    /// The riskplan-service binary (default: next to this executable, or $RISKPLAN_SERVICE_BIN).
    #[arg(long, value_name = "PATH")]
    pub service_bin: Option<PathBuf>,
    /// SQP iterations per level of a warm solve (`[sqp] warm_max_iterations`; default the
    /// service's; 1 = real-time iteration).
    #[arg(long, value_name = "K")]
    pub warm_iterations: Option<usize>,
    /// Real-time priority (1..=99, SCHED_FIFO) of the service's cycle thread and of this
    /// process's client thread (`[cycle] realtime_priority`; needs CAP_SYS_NICE). 0 =
    /// normal scheduling.
    #[arg(long, value_name = "PRIO", default_value_t = 0)]
    pub realtime: u8,
    /// Scheduling of the service's fit thread (`[cycle] fit_priority`): normal, low
    /// (SCHED_BATCH at nice 10, the default) or idle (SCHED_IDLE).
    #[arg(long, value_enum, default_value_t = FitPriorityArg::Low)]
    pub fit_priority: FitPriorityArg,
    /// The longest (ms) the service's background fit steps aside per cloud while a plan
    /// runs (`[cycle] fit_yield_ms`; 0 = it runs beside the plan).
    #[arg(long, value_name = "MS", default_value_t = riskplan_service::cycle::DEFAULT_FIT_YIELD_MS)]
    pub fit_yield_ms: f64,
    /// With `--pin`: the CPU of the service's fit thread, `client` (CPU 0, beside this
    /// mostly waiting process) or `cycle` (CPU 1, beside the cycle thread, which then
    /// preempts it: give the fit a lower priority, e.g. `--fit-priority idle`).
    #[arg(long, value_enum, default_value_t = FitCpu::Client)]
    pub fit_cpu: FitCpu,
    /// Busy-poll up to this long (µs) for each answer and pong before blocking on its
    /// event (`PlannerClient::set_spin`; default 0: block at once). Spends the bench's
    /// CPU to save the wake-up from idle; pair it with `--pin --fit-cpu cycle`.
    #[arg(long, value_name = "US", default_value_t = 0)]
    pub client_spin: u64,
    /// The service busy-polls its inputs up to this long (µs) after each one before it
    /// sleeps (`[cycle] spin_us`; default 0: it sleeps at once). With `--client-spin`
    /// neither side of a round trip waits for a wake-up through the kernel; spends the
    /// service's CPU (and, with `--fit-cpu cycle`, delays its fit by up to this long
    /// after each input).
    #[arg(long, value_name = "US", default_value_t = 0)]
    pub service_spin: u32,
    /// The service holds a CPU latency bound of US µs (`[cycle] cpu_latency_us`, Linux
    /// PM QoS, machine-wide while it runs; 0 = idle CPUs poll instead of halting, which
    /// saves the wake-up of a halted CPU on both sides of every round trip; needs root).
    /// Default: none.
    #[arg(long, value_name = "US")]
    pub cpu_latency: Option<u32>,
    /// Fit inline on the service's thread (`[cycle] fit_in_background = false`): the
    /// state then waits for the fit of the cloud published with it. Default: the fit
    /// runs on the service's background thread beside the cycle (see the module docs).
    #[arg(long)]
    pub fit_inline: bool,
    /// Skip the quality reference: by default every answer of the main run is compared
    /// with a fully converged solve of the same problem in this process (J1, J2,
    /// clearance; outside every timing, about 2x the run's wall time).
    #[arg(long)]
    pub no_reference: bool,
    /// Write every sample as JSON here.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Run as the echo peer of an instance (used by the bench itself).
    #[arg(long, hide = true)]
    pub echo_peer: bool,
    #[arg(long, hide = true)]
    pub peer_instance: Option<String>,
    #[arg(long, hide = true)]
    pub peer_prefix: Option<String>,
    #[arg(long, hide = true)]
    pub peer_root: Option<String>,
}

/// `--fit-priority` (clap's value enum for [`FitPriority`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FitPriorityArg {
    Normal,
    Low,
    Idle,
}

impl From<FitPriorityArg> for FitPriority {
    fn from(a: FitPriorityArg) -> Self {
        match a {
            FitPriorityArg::Normal => Self::Normal,
            FitPriorityArg::Low => Self::Low,
            FitPriorityArg::Idle => Self::Idle,
        }
    }
}

/// `--fit-cpu`: where `--pin` puts the service's fit thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
pub enum FitCpu {
    /// CPU 0, with the bench (client) process.
    Client,
    /// CPU 1, with the service's cycle thread.
    Cycle,
}

/// How to run the bench (the library form of [`Args`]).
#[derive(Debug, Clone)]
pub struct BenchOptions {
    pub cycles: usize,
    pub sweep_cycles: usize,
    pub points: Vec<usize>,
    pub intervals: Vec<usize>,
    pub pin: bool,
    pub case: u8,
    pub sweep: bool,
    pub episode_frames: usize,
    /// Closed- or open-loop ego states.
    pub ego: EgoMode,
    /// Object displacement between clouds (m).
    pub wobble: f64,
    pub block: usize,
    /// Raw round trips (of each size) per cycle.
    pub pings: usize,
    pub budget_ms: Option<f64>,
    pub service_bin: Option<PathBuf>,
    /// `[sqp] warm_max_iterations` of the service and the in-process planner.
    pub warm_iterations: Option<usize>,
    /// `[cycle] fit_in_background` of the service (and how the in-process baseline
    /// counts the fit).
    pub fit_in_background: bool,
    /// `[cycle] realtime_priority` of the service, and of this process's thread.
    pub realtime: u8,
    /// `[cycle] fit_priority` of the service.
    pub fit_priority: FitPriority,
    /// `[cycle] fit_yield_ms` of the service.
    pub fit_yield_ms: f64,
    /// With `pin`: the CPU of the service's fit thread.
    pub fit_cpu: FitCpu,
    /// Busy-polling of this process's waits for answers and pongs.
    pub client_spin: Duration,
    /// `[cycle] spin_us` of the service.
    pub service_spin_us: u32,
    /// `[cycle] cpu_latency_us` of the service.
    pub cpu_latency_us: Option<u32>,
    /// Echo peer when the service does not serve the echo: a process, or (tests) a thread.
    pub echo_fallback: EchoMode,
    /// Compare the main run's answers with a converged reference (see `reference`).
    pub reference: bool,
    /// Print progress lines.
    pub verbose: bool,
}

impl BenchOptions {
    pub(super) fn validate(&self) -> Result<()> {
        if self.cycles == 0 || self.sweep_cycles == 0 || self.block == 0 || self.pings == 0 {
            bail!("--cycles, --sweep-cycles, --block and --pings must be >= 1");
        }
        if self.episode_frames < 2 {
            bail!("--episode-frames must be >= 2");
        }
        if let Some(n) = self
            .intervals
            .iter()
            .find(|&&n| n == 0 || n > MAX_INTERVALS)
        {
            bail!("--intervals: {n} is outside 1..={MAX_INTERVALS}");
        }
        if let Some(n) = self
            .points
            .iter()
            .find(|&&n| !(10..=2_000_000).contains(&n))
        {
            bail!("--points: {n} is outside 10..=2000000");
        }
        if let Some(b) = self.budget_ms
            && !(b.is_finite() && b > 0.0)
        {
            bail!("--budget-ms must be > 0, got {b}");
        }
        if !(self.wobble.is_finite() && (0.0..=1.0).contains(&self.wobble)) {
            bail!("--object-wobble must be in 0..=1 m, got {}", self.wobble);
        }
        Ok(())
    }
}

impl BenchOptions {
    /// The options of a command line (the echo peer falls back to a process).
    pub fn from_args(args: &Args) -> Self {
        Self {
            cycles: args.cycles,
            sweep_cycles: args.sweep_cycles.unwrap_or((args.cycles / 5).max(20)),
            points: args.points.clone(),
            intervals: args.intervals.clone(),
            pin: args.pin,
            case: args.case,
            sweep: !args.no_sweep,
            episode_frames: args.episode_frames,
            ego: args.ego,
            wobble: args.object_wobble,
            block: args.block,
            pings: args.pings,
            budget_ms: args.budget_ms,
            service_bin: args.service_bin.clone(),
            warm_iterations: args.warm_iterations,
            fit_in_background: !args.fit_inline,
            realtime: args.realtime,
            fit_priority: args.fit_priority.into(),
            fit_yield_ms: args.fit_yield_ms,
            fit_cpu: args.fit_cpu,
            client_spin: Duration::from_micros(args.client_spin),
            service_spin_us: args.service_spin,
            cpu_latency_us: args.cpu_latency,
            echo_fallback: EchoMode::Process,
            reference: !args.no_reference,
            verbose: true,
        }
    }
}

/// Where the echo side of the raw-IPC baseline runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum EchoMode {
    /// In the planning service's own WaitSet loop (same two processes as the cycle).
    Daemon,
    /// In a `riskplan bench --echo-peer` process next to the service.
    Process,
    /// In a thread of the bench process (tests only).
    #[allow(dead_code)]
    Thread,
}
