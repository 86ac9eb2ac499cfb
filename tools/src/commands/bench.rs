//! `riskplan bench`: the latency of a planning cycle over iceoryx2, with its two
//! baselines measured in the same run.
//!
//! A private `riskplan-service` is started ([`SpawnedService`]: its own instance,
//! iceoryx2 prefix and root); this process is the client. A paper case is replayed as
//! a stream of *episodes*: `--episode-frames` frames at 10 Hz, each with a freshly
//! generated labelled cloud ([`workload`]: objects wobbling by a few cm, a new jitter
//! seed every cycle, so no cloud repeats and the map is refitted every cycle) and an
//! ego state ([`ego`]): by default *closed loop* (`--ego closed`: the previous state
//! integrated along the received trajectory's controls for one cycle period, with the
//! replay's simulation of the planner's car model, as a vehicle that follows its plan),
//! or the scripted *open-loop* path (`--ego open`: constant speed, steering held,
//! whatever the planner answers). Every cycle publishes the cloud, then the state,
//! and waits (on the trajectory event) for the trajectory that answers the state. The
//! latency is measured from just before the state is published to the answer copied
//! out of shared memory. The service fits each cloud on its background thread while
//! it plans the state on the previous cloud's map (the fit overlaps the cycle, on the
//! other core); the bench then waits until the cloud's map is in use before the next
//! cycle, so every cloud is fitted and the map is refitted every cycle (the report
//! gives the cloud -> map time and how many answers used which map). `--fit-inline`
//! makes the service fit on its cycle thread instead: the state then waits for the
//! fit of its own cloud. The first cycle of each episode (the ego jumps back to the
//! start, so the shifted warm start is useless) is reported separately and left out of
//! the percentiles. Sequence numbers and timestamps increase throughout.
//!
//! In the same run, in blocks of `--block` cycles taking turns with the full cycles:
//! 1. *raw IPC*: an iceoryx2 round trip of a ping (a one-point slice with a cloud header)
//!    answered by a `Trajectory`-sized pong, with the same WaitSet + event wake-ups
//!    (`riskplan_service::daemon::echo`), between this process and the echo peer: the
//!    planning service itself when it serves the echo topic, else a `riskplan bench
//!    --echo-peer` process started next to it (the report says which); the same ping
//!    with the whole cloud's number of points shows the transport does not copy
//!    (`--pings` round trips of each per cycle, 10 by default, so that the p99 rests on
//!    enough samples); and
//!    once per block a *busy* ping, whose peer spins for the block's median service
//!    time before answering (this side sleeps on the event meanwhile, as in a cycle),
//!    reported minus the busy time: what waking up after a long sleep costs;
//! 2. *in-process planning*: the same [`Planner`] cycle (`on_cloud` + `plan`, same
//!    configuration, same clouds) called directly, without IPC; in closed loop its ego
//!    follows its own answers. Its time is `plan` alone when the service fits in the
//!    background (the part on the state's path), `on_cloud` + `plan` with `--fit-inline`.
//!
//! The breakdown of a full cycle is the answer's own `timing` (the wire's
//! `CycleTiming`): receive + validate, fit, OCP1 and OCP2 (the solver measures their
//! sum; the split between them is the daemon's estimate by iteration counts), the rest
//! of the cycle (whole cycle minus those parts), and *IPC + waiting* = latency minus
//! the service's time (clamped at 0; the cycles where it was negative, the daemon
//! having woken on the cloud's event just before the state was published, are
//! counted). Also reported: statuses, SQP iterations per level (p50/p99/max), the
//! in-process cycles' interior-point iterations, line-search trials and linearisations,
//! the SQP iterations'
//! medians by frame of the episode (how the warm start settles after the jump), and
//! the *warm-start gap* (the state sent vs where the previous answer planned the ego
//! to be at that time: what the shifted warm start is off by).
//!
//! Then a sweep over cloud sizes (`--points`, clouds made by point spacing) and over
//! the number of shooting intervals (`--intervals`), each with the same three
//! measurements. `--pin` pins this process and the service's fit thread to CPU 0, the
//! service's cycle thread (and the echo peer) to CPU 1; with `--fit-cpu cycle` the fit
//! thread shares CPU 1 with the cycle thread instead, so (at a lower priority) it only
//! runs while no cycle does.

pub mod ego;
pub mod workload;

pub use riskplan_service::daemon::echo;

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use riskplan_client::{CloudInfo, PlannerClient};
use riskplan_service::cycle::background::FIT_THREAD_NAME;
use riskplan_service::cycle::config::FitPriority;
use riskplan_service::cycle::{Planner, PlannerConfig};
use riskplan_types::cloud::PointSettings;
use riskplan_types::scenario::{Area, Scenario, paper_case};
use riskplan_types::services::{self, Ipc, config_with_prefix};
use riskplan_types::stream::StreamHeader;
use riskplan_types::wire::{
    CloudHeader, LabeledPoint, MAX_INTERVALS, PlanStatus, PlannerStatus, Trajectory, VehicleState,
    WIRE_VERSION,
};
use serde::Serialize;

use self::echo::EchoClient;
use self::ego::{Ego, EgoMode};
use self::workload::{DEFAULT_WOBBLE, Workload};
use crate::harness::spawn::{SpawnedService, service_binary, service_config, unique};
use crate::harness::stats::{self, Histogram, Summary, summarize};

/// Cycles of the main run by default (a few minutes for the whole bench here).
pub const DEFAULT_CYCLES: usize = 100;
/// Frame rate of the replayed stream (Hz): the state's timestamps advance by 1/rate.
pub const FRAME_RATE: f64 = 10.0;
/// Shooting intervals of the main run (the paper's N).
pub const MAIN_INTERVALS: usize = 50;
/// How long to wait for any one answer.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(60);
/// Raw round trips of each size per cycle (`--pings`).
pub const DEFAULT_PINGS_PER_CYCLE: usize = 10;
/// How long a ping may wait for its pong.
const PING_TIMEOUT: Duration = Duration::from_secs(5);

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
    /// (nice 10, the default) or idle (SCHED_IDLE).
    #[arg(long, value_enum, default_value_t = FitPriorityArg::Low)]
    pub fit_priority: FitPriorityArg,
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
    /// Print progress lines.
    pub verbose: bool,
}

impl BenchOptions {
    fn validate(&self) -> Result<()> {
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

/// One full cycle over IPC.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FullSample {
    /// State sequence sent, and the one the answer says it answers.
    pub sequence: u64,
    pub answered_sequence: u64,
    pub episode_start: bool,
    /// The ego state sent `[x, y, phi, v, delta]`.
    pub ego: [f64; 5],
    /// Warm-start gap of the state sent (m, see [`Ego::state_at`]; NaN: none).
    pub start_gap_m: f64,
    /// State published -> trajectory received (ns).
    pub latency_ns: u64,
    /// Publishing the cloud (copy into shared memory + send + notify), before the state (ns).
    pub cloud_publish_ns: u64,
    /// Publishing the state (send + notify), the first part of the latency (ns).
    pub state_publish_ns: u64,
    /// The first full cycle of its block (after the block before's pings and
    /// in-process cycles: the service has been idle for a while).
    pub block_start: bool,
    /// The service's own timing fields (ns).
    pub receive_ns: u64,
    pub fit_ns: u64,
    pub ocp1_ns: u64,
    pub ocp2_ns: u64,
    pub cycle_ns: u64,
    /// The service's time inside the latency: `cycle_ns`, plus `fit_ns` when the fit ran
    /// in an earlier wake-up (on the cloud event) than the cycle (on the state event).
    pub service_ns: u64,
    /// `latency - service` (ns, may be slightly negative, see the notes).
    pub ipc_wait_ns: i64,
    /// True when the fit ran in the same wake-up as the cycle (inline fit only).
    pub fit_in_cycle: bool,
    /// The service fitted on its background thread (the fit is not in `service_ns`).
    pub fit_in_background: bool,
    /// Cloud published -> the service reports its map in use (background fit; the
    /// fit overlapped the cycle; ns). 0 with the inline fit.
    pub map_ns: u64,
    /// Cycles the map planned on lags this cycle's cloud: 0 = planned on it (inline
    /// fit), 1 = on the previous cloud's map (its fit ran beside the previous cycle).
    pub map_lag: u64,
    pub status: u32,
    pub iterations: [u32; 2],
    pub warm: bool,
}

/// One in-process cycle (no IPC).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct InProcSample {
    pub episode_start: bool,
    /// The ego state planned from.
    pub ego: [f64; 5],
    /// `plan` (ns), plus `on_cloud` with the inline fit.
    pub total_ns: u64,
    pub fit_ns: u64,
    pub ocp1_ns: u64,
    pub ocp2_ns: u64,
    pub status: u32,
    pub iterations: [u32; 2],
    pub warm: bool,
    /// Interior-point (QP) iterations, line-search trials and linearisations of both
    /// levels.
    pub qp_iterations: u32,
    pub trials: u32,
    pub linearizations: u32,
}

/// What one workload (cloud size x N) measured.
#[derive(Debug, Clone, Serialize)]
pub struct RunResult {
    pub label: String,
    pub intervals: usize,
    /// Points per frame (first frame; all frames are within a few points of it).
    pub points: usize,
    pub echo: EchoMode,
    pub ego: EgoMode,
    /// Frames per episode: sample `i` is frame `i % episode_frames` of its episode.
    pub episode_frames: usize,
    pub full: Vec<FullSample>,
    /// Raw round trips: a one-point ping, and a ping of the cloud's number of points (ns).
    pub raw_ns: Vec<u64>,
    pub raw_cloud_ns: Vec<u64>,
    /// Where in `raw_ns` (and `raw_cloud_ns`) each block's pings begin: the first ping
    /// after the block's full cycles, when both processes have been waiting or planning
    /// for milliseconds (cold caches, idle CPUs), unlike the back-to-back pings after it.
    pub raw_block_starts: Vec<usize>,
    /// Raw round trips of a one-point ping whose peer stays busy for the median service
    /// time of the block before answering, minus that busy time (one per block, ns).
    pub raw_busy_ns: Vec<u64>,
    pub inproc: Vec<InProcSample>,
    /// Deadline misses the service counted during this workload.
    pub deadline_misses: Option<u64>,
    /// Inputs the service took by busy-polling (`--service-spin`) during this workload.
    pub wakeups_polled: Option<u64>,
    /// Zero-copy evidence from the service's status: allocations and bytes while
    /// receiving and validating the last cloud.
    pub receive_allocations: Option<u64>,
    pub receive_bytes: Option<u64>,
}

/// Everything a bench run measured.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub case: u8,
    pub pinned: bool,
    /// The machine's CPU latency bound (µs) while the main run's service was up (`None`:
    /// the device could not be read).
    pub cpu_latency_in_force_us: Option<u32>,
    pub ego: EgoMode,
    /// Object wobble between clouds (m).
    pub wobble: f64,
    pub main: RunResult,
    pub points_sweep: Vec<RunResult>,
    pub intervals_sweep: Vec<RunResult>,
}

/// Point spacing (m) that gives about `n` points over `area`.
fn spacing_for(area: &Area, n: usize) -> f64 {
    (area.width() * area.height() / n as f64).sqrt()
}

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
fn pin(pid: u32, cpu: usize) -> Result<()> {
    threads(pid)
        .into_iter()
        .try_for_each(|tid| pin_thread(tid, cpu))
}

/// Pins the service: its cycle thread (and everything else) to CPU 1, its background
/// fit thread to CPU 0 beside this (mostly waiting) process, as a deployment on two
/// cores would, or with [`FitCpu::Cycle`] to CPU 1 as well.
fn pin_service(pid: u32, fit_cpu: FitCpu) -> Result<()> {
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

/// A running service with this process connected as its client and echo client.
struct Peer {
    // Drop order: the echo peer stops first (Drop), then the ports, then the service.
    echo_client: EchoClient,
    _echo_node: iceoryx2::node::Node<Ipc>,
    client: PlannerClient,
    echo_child: Option<Child>,
    echo_thread: Option<(std::thread::JoinHandle<()>, Arc<AtomicBool>)>,
    echo: EchoMode,
    spawned: SpawnedService,
    sequence: u64,
    timestamp_ns: u64,
    fit_in_background: bool,
}

impl Drop for Peer {
    fn drop(&mut self) {
        if let Some(mut c) = self.echo_child.take() {
            // SAFETY: kill(2) on our own child's pid.
            unsafe {
                libc::kill(c.id() as i32, libc::SIGTERM);
            }
            let start = Instant::now();
            while start.elapsed() < Duration::from_secs(2) {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
        if let Some((h, stop)) = self.echo_thread.take() {
            stop.store(true, Ordering::Relaxed);
            let _ = h.join();
        }
    }
}

impl Peer {
    fn start(config: PlannerConfig, opts: &BenchOptions, bin: &std::path::Path) -> Result<Self> {
        let instance = format!("bench-{}", unique());
        let mut spawned = SpawnedService::prepare(config, Some(&instance))?;
        let iox = config_with_prefix(&spawned.prefix, Some(&spawned.root_str()))?;
        let mut client = PlannerClient::connect_with_config(&spawned.instance, &iox)
            .context("connecting to the spawned service's namespace")?;
        let echo_node = services::create_node("riskplan-bench-echo", Some(&iox))?;
        let mut echo_client = EchoClient::new(&echo_node, &spawned.instance)?;
        spawned.start(bin)?;
        spawned.wait_ready(&mut client)?;
        if opts.pin
            && let Some(pid) = spawned.pid()
        {
            pin_service(pid, opts.fit_cpu).context("pinning the service")?;
        }
        client.set_spin(opts.client_spin);
        echo_client.set_spin(opts.client_spin);
        let mut peer = Peer {
            echo_client,
            _echo_node: echo_node,
            client,
            echo_child: None,
            echo_thread: None,
            echo: EchoMode::Daemon,
            spawned,
            sequence: 0,
            timestamp_ns: 1_000_000_000,
            fit_in_background: opts.fit_in_background,
        };
        if !peer.echo_client.peer_present() {
            peer.start_echo(opts.echo_fallback, &iox, opts.pin)?;
        }
        peer.wait_echo()?;
        Ok(peer)
    }

    fn start_echo(
        &mut self,
        mode: EchoMode,
        iox: &iceoryx2::config::Config,
        pin_it: bool,
    ) -> Result<()> {
        let instance = self.spawned.instance.clone();
        match mode {
            EchoMode::Thread => {
                let stop = Arc::new(AtomicBool::new(false));
                let flag = stop.clone();
                let iox = iox.clone();
                let h = std::thread::spawn(move || {
                    let Ok(node) = services::create_node("riskplan-bench-echo-peer", Some(&iox))
                    else {
                        return;
                    };
                    let _ = echo::run_until(&node, &instance, &|| flag.load(Ordering::Relaxed));
                });
                self.echo_thread = Some((h, stop));
                self.echo = EchoMode::Thread;
            }
            EchoMode::Process | EchoMode::Daemon => {
                let exe = std::env::current_exe().context("locating the riskplan executable")?;
                let child = Command::new(exe)
                    .args(["bench", "--echo-peer", "--peer-instance", &instance])
                    .args(["--peer-prefix", &self.spawned.prefix])
                    .args(["--peer-root", &self.spawned.root_str()])
                    .stdin(Stdio::null())
                    .stdout(Stdio::null())
                    .spawn()
                    .context("starting the echo peer")?;
                if pin_it {
                    pin(child.id(), 1).context("pinning the echo peer")?;
                }
                self.echo_child = Some(child);
                self.echo = EchoMode::Process;
            }
        }
        Ok(())
    }

    /// Pings until the echo peer answers (it may still be starting).
    fn wait_echo(&mut self) -> Result<()> {
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(30) {
            if let Some(c) = self.echo_child.as_mut()
                && let Ok(Some(s)) = c.try_wait()
            {
                bail!("the echo peer exited: {s}");
            }
            if self.echo_client.peer_present()
                && self
                    .echo_client
                    .ping(1, Duration::from_millis(200))?
                    .is_some()
            {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        bail!("the echo peer did not answer within 30 s")
    }

    fn status(&mut self) -> Option<PlannerStatus> {
        self.client.status().ok().flatten()
    }

    /// One cycle: cloud, then `ego`'s state at `frame` of the episode; waits for the
    /// answer, which `ego` then follows.
    fn full_cycle(
        &mut self,
        w: &Workload,
        points: &[LabeledPoint],
        ego: &mut Ego,
        frame: usize,
    ) -> Result<FullSample> {
        let (x, gap) = ego.state_at(frame);
        self.sequence += 1;
        self.timestamp_ns += (1e9 / FRAME_RATE) as u64;
        let (seq, ts) = (self.sequence, self.timestamp_ns);
        let a = &w.area;
        let info = CloudInfo {
            timestamp_ns: ts,
            x_min: a.x_min,
            x_max: a.x_max,
            y_min: a.y_min,
            y_max: a.y_max,
        };
        let c0 = Instant::now();
        let cloud_seq = self
            .client
            .publish_points(points, info)
            .context("publishing a cloud")?;
        let cloud_publish_ns = c0.elapsed().as_nanos() as u64;
        let state = VehicleState::new(seq, ts, x);
        let t0 = Instant::now();
        self.client
            .publish_state(&state)
            .context("publishing a state")?;
        let state_publish_ns = t0.elapsed().as_nanos() as u64;
        let answer = self.client.wait_answer(seq, ANSWER_TIMEOUT);
        let latency_ns = t0.elapsed().as_nanos() as u64;
        let t = answer.with_context(|| {
            format!(
                "waiting for the answer to state {seq}\n{}",
                self.spawned.log_tail()
            )
        })?;
        ego.follow(x, &t);
        let mut s = full_sample(&t, seq, frame == 0, x, latency_ns, cloud_publish_ns);
        s.state_publish_ns = state_publish_ns;
        s.start_gap_m = gap;
        s.map_lag = cloud_seq.saturating_sub(t.cloud_sequence);
        if self.fit_in_background {
            // The cloud's fit ran beside this cycle: wait for its map before the next
            // cycle, so every cloud is fitted (the map is refitted every cycle).
            self.client
                .wait_cloud_taken(cloud_seq, ANSWER_TIMEOUT)
                .with_context(|| format!("waiting for the map of cloud {cloud_seq}"))?;
            s.map_ns = c0.elapsed().as_nanos() as u64;
            s.fit_in_cycle = false;
            s.fit_in_background = true;
            s.service_ns = s.cycle_ns;
            s.ipc_wait_ns = s.latency_ns as i64 - s.service_ns as i64;
        }
        Ok(s)
    }
}

fn full_sample(
    t: &Trajectory,
    seq: u64,
    episode_start: bool,
    ego: [f64; 5],
    latency_ns: u64,
    cloud_publish_ns: u64,
) -> FullSample {
    let tm = t.timing;
    let inside = tm.fit_ns + tm.ocp1_ns + tm.ocp2_ns;
    let fit_in_cycle = tm.cycle_ns >= inside;
    let service_ns = if fit_in_cycle {
        tm.cycle_ns
    } else {
        tm.cycle_ns + tm.fit_ns
    };
    FullSample {
        sequence: seq,
        answered_sequence: t.state_sequence,
        episode_start,
        ego,
        start_gap_m: f64::NAN,
        latency_ns,
        cloud_publish_ns,
        state_publish_ns: 0,
        block_start: false,
        receive_ns: tm.receive_ns,
        fit_ns: tm.fit_ns,
        ocp1_ns: tm.ocp1_ns,
        ocp2_ns: tm.ocp2_ns,
        cycle_ns: tm.cycle_ns,
        service_ns,
        ipc_wait_ns: latency_ns as i64 - service_ns as i64,
        fit_in_cycle,
        fit_in_background: false,
        map_ns: 0,
        map_lag: 0,
        status: t.status,
        iterations: [t.sqp_iterations_ocp1, t.sqp_iterations_ocp2],
        warm: t.warm_start != 0,
    }
}

/// The in-process baseline: the same cycle as the daemon's, called directly.
struct InProc {
    planner: Planner,
    /// Count only `plan` (the fit runs beside the cycle in the service).
    fit_in_background: bool,
    out: Box<Trajectory>,
    budget: Duration,
    sequence: u64,
    timestamp_ns: u64,
}

impl InProc {
    fn new(config: PlannerConfig) -> Result<Self> {
        let budget = Duration::from_nanos(config.budget_ns());
        Ok(Self {
            fit_in_background: config.cycle.fit_in_background,
            planner: Planner::new(config)?,
            out: Box::default(),
            budget,
            sequence: 0,
            timestamp_ns: 1_000_000_000,
        })
    }

    /// One cycle on `points` from `ego`'s state at `frame`; `ego` follows the answer.
    fn cycle(
        &mut self,
        w: &Workload,
        points: &[LabeledPoint],
        ego: &mut Ego,
        frame: usize,
    ) -> InProcSample {
        let (x, _) = ego.state_at(frame);
        self.sequence += 1;
        self.timestamp_ns += (1e9 / FRAME_RATE) as u64;
        let a = &w.area;
        let header = CloudHeader {
            version: WIRE_VERSION,
            reserved: 0,
            sequence: self.sequence,
            timestamp_ns: self.timestamp_ns,
            x_min: a.x_min,
            x_max: a.x_max,
            y_min: a.y_min,
            y_max: a.y_max,
            num_points: points.len() as u64,
        };
        let state = VehicleState::new(self.sequence, self.timestamp_ns, x);
        let mut t0 = Instant::now();
        let cloud = self.planner.on_cloud(&header, points);
        if self.fit_in_background {
            // The service fits beside the cycle: only `plan` is on the state's path.
            t0 = Instant::now();
        }
        // As the daemon: 85 % of what is left of the budget (after an inline fit).
        let remaining = self.budget.saturating_sub(t0.elapsed()).mul_f64(0.85);
        let r = self.planner.plan(&state, remaining, &mut self.out);
        let total_ns = t0.elapsed().as_nanos() as u64;
        ego.follow(x, &self.out);
        InProcSample {
            episode_start: frame == 0,
            ego: x,
            total_ns,
            fit_ns: cloud.fit_ns,
            ocp1_ns: r.ocp1_ns,
            ocp2_ns: r.ocp2_ns,
            status: self.out.status,
            iterations: r.iterations,
            warm: r.warm,
            qp_iterations: r.work.qp_iterations,
            trials: r.work.trials,
            linearizations: r.work.linearizations,
        }
    }
}

fn measure(
    peer: &mut Peer,
    config: &PlannerConfig,
    scenario: &Scenario,
    w: &Workload,
    cycles: usize,
    opts: &BenchOptions,
) -> Result<RunResult> {
    let mut inproc = InProc::new(config.clone())?;
    let cloud_points = w.points;
    let frames = opts.episode_frames;
    let period = 1.0 / FRAME_RATE;
    // Each series drives its own ego (closed loop: along its own answers).
    let mut ego_full = Ego::new(opts.ego, scenario, frames, period);
    let mut ego_inproc = Ego::new(opts.ego, scenario, frames, period);
    let before = peer.status();
    let mut r = RunResult {
        label: w.label.clone(),
        intervals: config.horizon.intervals,
        points: cloud_points,
        echo: peer.echo,
        ego: opts.ego,
        episode_frames: frames,
        full: Vec::with_capacity(cycles),
        raw_ns: Vec::with_capacity(cycles),
        raw_cloud_ns: Vec::with_capacity(cycles),
        raw_block_starts: Vec::new(),
        raw_busy_ns: Vec::new(),
        inproc: Vec::with_capacity(cycles),
        deadline_misses: None,
        wakeups_polled: None,
        receive_allocations: None,
        receive_bytes: None,
    };
    let started = Instant::now();
    let mut k = 0;
    while k < cycles {
        let end = (k + opts.block).min(cycles);
        // The block's clouds, made before its cycles (outside every measurement).
        let clouds = (k..end)
            .map(|i| w.cloud(i, (i % frames) as f64 * period))
            .collect::<Result<Vec<_>>>()?;
        for (i, points) in (k..end).zip(&clouds) {
            let mut s = peer.full_cycle(w, points, &mut ego_full, i % frames)?;
            s.block_start = i == k;
            r.full.push(s);
        }
        r.raw_block_starts.push(r.raw_ns.len());
        for _ in 0..(end - k) * opts.pings {
            let p = peer.echo_client.ping(1, PING_TIMEOUT)?;
            let p = p.context("the echo peer did not answer a ping")?;
            r.raw_ns.push(p.round_trip.as_nanos() as u64);
            let p = peer.echo_client.ping(cloud_points, PING_TIMEOUT)?;
            let p = p.context("the echo peer did not answer a cloud-sized ping")?;
            r.raw_cloud_ns.push(p.round_trip.as_nanos() as u64);
        }
        let mut svc: Vec<f64> = r.full[k..].iter().map(|s| s.service_ns as f64).collect();
        svc.sort_by(f64::total_cmp);
        let busy = Duration::from_nanos(stats::quantile(&svc, 0.5) as u64);
        let p = peer.echo_client.ping_busy(1, busy, PING_TIMEOUT + busy)?;
        let p = p.context("the echo peer did not answer a busy ping")?;
        r.raw_busy_ns
            .push(p.round_trip.saturating_sub(p.peer_busy).as_nanos() as u64);
        for (i, points) in (k..end).zip(&clouds) {
            r.inproc
                .push(inproc.cycle(w, points, &mut ego_inproc, i % frames));
        }
        k = end;
        if opts.verbose && (k % (10 * opts.block) == 0 || k == cycles) {
            eprintln!(
                "  {}: {k}/{cycles} cycles, {:.1} s",
                w.label,
                started.elapsed().as_secs_f64()
            );
        }
    }
    // The last status (published right after the last trajectory) may still be on its way.
    let want = before.map_or(0, |s| s.cycles_served) + cycles as u64;
    let after = peer
        .client
        .wait_status(Duration::from_secs(2), |s| s.cycles_served >= want)
        .ok();
    if let (Some(b), Some(a)) = (before, after) {
        r.deadline_misses = Some(a.deadline_misses.saturating_sub(b.deadline_misses));
        r.wakeups_polled = Some(a.wakeups_polled.saturating_sub(b.wakeups_polled));
    }
    if let Some(a) = after {
        r.receive_allocations = Some(a.last_receive_allocations);
        r.receive_bytes = Some(a.last_receive_bytes);
    }
    Ok(r)
}

/// The planner configuration of the bench: the stream's (risk table, vehicle, horizon),
/// with `intervals` and room for the largest cloud.
fn bench_config(
    header: &StreamHeader,
    scenario: &Scenario,
    opts: &BenchOptions,
    intervals: usize,
) -> Result<PlannerConfig> {
    let mut c = service_config(header, scenario, opts.budget_ms)?;
    c.horizon.intervals = intervals;
    if let Some(k) = opts.warm_iterations {
        c.sqp.warm_max_iterations = k;
    }
    c.cycle.fit_in_background = opts.fit_in_background;
    c.cycle.realtime_priority = opts.realtime;
    c.cycle.fit_priority = opts.fit_priority;
    c.cycle.cpu_latency_us = opts.cpu_latency_us;
    c.cycle.spin_us = opts.service_spin_us;
    let largest = opts.points.iter().copied().max().unwrap_or(0);
    c.map.max_points = c.map.max_points.max(2 * largest);
    c.validate().context("bench configuration")?;
    Ok(c)
}

/// What the report says about the CPU latency bound asked for and the one in force.
fn cpu_latency_line(asked: Option<u32>, in_force: Option<u32>) -> String {
    let force = match in_force {
        // the kernel's "no request" value is 2,000,000,000 µs
        Some(us) if us >= 1_000_000_000 => "none in force".to_string(),
        Some(us) => format!("{us} µs in force"),
        None => format!(
            "{} unreadable",
            riskplan_service::daemon::cpu_latency::DEVICE
        ),
    };
    match asked {
        Some(us) => format!("CPU latency bound: {us} µs held by the service ({force})"),
        None => format!("CPU latency bound: none asked ({force}; the kernel's idle states)"),
    }
}

/// Runs the whole bench as `opts` says.
pub fn run_bench(opts: &BenchOptions) -> Result<BenchReport> {
    opts.validate()?;
    let scenario = paper_case(opts.case)
        .with_context(|| format!("--case {}: there are paper cases 1, 2 and 3", opts.case))?;
    let header = StreamHeader::from_scenario(&scenario, FRAME_RATE, false, "riskplan bench")?;
    let bin = service_binary(opts.service_bin.as_deref())?;
    if opts.pin {
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        if cpus < 2 {
            bail!("--pin needs 2 CPUs, this process may use {cpus}");
        }
        pin(0, 0).context("pinning the bench process")?;
    }
    riskplan_service::daemon::set_realtime(opts.realtime).context("--realtime")?;
    let paper_spacing = PointSettings::default().spacing;
    let log = |s: String| {
        if opts.verbose {
            eprintln!("{s}");
        }
    };

    let config = bench_config(&header, &scenario, opts, MAIN_INTERVALS)?;
    let mut peer = Peer::start(config.clone(), opts, &bin)?;
    log(format!(
        "service {} up (pid {:?}), echo peer: {:?}",
        peer.spawned.instance,
        peer.spawned.pid(),
        peer.echo
    ));
    let main_w = Workload::new(
        &scenario,
        &header,
        paper_spacing,
        opts.wobble,
        format!("N={MAIN_INTERVALS} paper cloud"),
    )?;
    log(format!(
        "main run: N = {MAIN_INTERVALS}, {} points, {} cycles, {:?}-loop ego",
        main_w.points, opts.cycles, opts.ego
    ));
    let cpu_latency_in_force_us = riskplan_service::daemon::cpu_latency::current_us();
    let main = measure(&mut peer, &config, &scenario, &main_w, opts.cycles, opts)?;

    let mut points_sweep = Vec::new();
    let mut intervals_sweep = Vec::new();
    if opts.sweep {
        for &n in &opts.points {
            let w = Workload::new(
                &scenario,
                &header,
                spacing_for(&scenario.area, n),
                opts.wobble,
                format!("N={MAIN_INTERVALS} ~{n} points"),
            )?;
            log(format!("sweep: {} ({} points)", w.label, w.points));
            points_sweep.push(measure(
                &mut peer,
                &config,
                &scenario,
                &w,
                opts.sweep_cycles,
                opts,
            )?);
        }
        drop(peer);
        for &n in &opts.intervals {
            let c = bench_config(&header, &scenario, opts, n)?;
            let mut p = Peer::start(c.clone(), opts, &bin)?;
            let w = Workload::new(
                &scenario,
                &header,
                paper_spacing,
                opts.wobble,
                format!("N={n} paper cloud"),
            )?;
            log(format!("sweep: {}", w.label));
            intervals_sweep.push(measure(&mut p, &c, &scenario, &w, opts.sweep_cycles, opts)?);
        }
    }
    Ok(BenchReport {
        case: opts.case,
        pinned: opts.pin,
        cpu_latency_in_force_us,
        ego: opts.ego,
        wobble: opts.wobble,
        main,
        points_sweep,
        intervals_sweep,
    })
}

// ---------------------------------------------------------------- report

fn ms(ns: f64) -> f64 {
    ns * 1e-6
}

fn steady_full(r: &RunResult) -> impl Iterator<Item = &FullSample> {
    r.full.iter().filter(|s| !s.episode_start)
}

fn steady_inproc(r: &RunResult) -> impl Iterator<Item = &InProcSample> {
    r.inproc.iter().filter(|s| !s.episode_start)
}

fn sum_of<T>(it: impl Iterator<Item = T>, f: impl Fn(T) -> f64) -> Option<Summary> {
    summarize(&it.map(f).collect::<Vec<f64>>())
}

/// Medians and percentiles of one workload, the figures the tables print (ns).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Figures {
    pub full: Summary,
    pub raw: Summary,
    pub raw_cloud: Summary,
    /// The one-point pings split: the first of each block (right after its full cycles)
    /// and the back-to-back rest (`None` if a part has no sample).
    pub raw_first: Option<Summary>,
    pub raw_rest: Option<Summary>,
    /// `None` without busy pings.
    pub raw_busy: Option<Summary>,
    pub inproc: Summary,
    pub receive: Summary,
    pub fit: Summary,
    pub ocp1: Summary,
    pub ocp2: Summary,
    /// OCP1 + OCP2 (the solver's measured total; the split above is an estimate).
    pub ocp: Summary,
    /// The rest of the service's time: whole cycle - receive - fit - OCP1 - OCP2
    /// (clamped at 0; state handling, shift, copying the answer, publishing).
    pub rest: Summary,
    pub service: Summary,
    /// SQP iterations of OCP1 and OCP2.
    pub iterations: [Summary; 2],
    pub ipc_wait: Summary,
    /// Publishing the state (part of `ipc_wait`).
    pub state_publish: Summary,
    /// `ipc_wait` of the first cycle of each block, and of the others.
    pub ipc_wait_first: Option<Summary>,
    pub ipc_wait_rest: Option<Summary>,
    pub inproc_fit: Summary,
    pub inproc_ocp: Summary,
    /// (OCP1 + OCP2 time) / (OCP1 + OCP2 SQP iterations) of the full cycles.
    pub per_iteration: Option<Summary>,
}

impl Figures {
    /// `None` if a measurement has no steady-state sample.
    pub fn of(r: &RunResult) -> Option<Self> {
        let raw: Vec<f64> = r.raw_ns.iter().map(|&v| v as f64).collect();
        let raw_cloud: Vec<f64> = r.raw_cloud_ns.iter().map(|&v| v as f64).collect();
        let first_of_block = |i: &usize| r.raw_block_starts.binary_search(i).is_ok();
        let (first, rest): (Vec<f64>, Vec<f64>) = (
            (0..raw.len())
                .filter(first_of_block)
                .map(|i| raw[i])
                .collect(),
            (0..raw.len())
                .filter(|i| !first_of_block(i))
                .map(|i| raw[i])
                .collect(),
        );
        Some(Self {
            full: sum_of(steady_full(r), |s| s.latency_ns as f64)?,
            raw: summarize(&raw)?,
            raw_cloud: summarize(&raw_cloud)?,
            raw_first: summarize(&first),
            raw_rest: summarize(&rest),
            raw_busy: summarize(&r.raw_busy_ns.iter().map(|&v| v as f64).collect::<Vec<_>>()),
            inproc: sum_of(steady_inproc(r), |s| s.total_ns as f64)?,
            receive: sum_of(steady_full(r), |s| s.receive_ns as f64)?,
            fit: sum_of(steady_full(r), |s| s.fit_ns as f64)?,
            ocp1: sum_of(steady_full(r), |s| s.ocp1_ns as f64)?,
            ocp2: sum_of(steady_full(r), |s| s.ocp2_ns as f64)?,
            ocp: sum_of(steady_full(r), |s| (s.ocp1_ns + s.ocp2_ns) as f64)?,
            rest: sum_of(steady_full(r), |s| {
                let fit = if s.fit_in_background { 0 } else { s.fit_ns };
                let parts = s.receive_ns + fit + s.ocp1_ns + s.ocp2_ns;
                s.service_ns.saturating_sub(parts) as f64
            })?,
            service: sum_of(steady_full(r), |s| s.service_ns as f64)?,
            iterations: [
                sum_of(steady_full(r), |s| f64::from(s.iterations[0]))?,
                sum_of(steady_full(r), |s| f64::from(s.iterations[1]))?,
            ],
            ipc_wait: sum_of(steady_full(r), |s| s.ipc_wait_ns.max(0) as f64)?,
            state_publish: sum_of(steady_full(r), |s| s.state_publish_ns as f64)?,
            ipc_wait_first: sum_of(steady_full(r).filter(|s| s.block_start), |s| {
                s.ipc_wait_ns.max(0) as f64
            }),
            ipc_wait_rest: sum_of(steady_full(r).filter(|s| !s.block_start), |s| {
                s.ipc_wait_ns.max(0) as f64
            }),
            inproc_fit: sum_of(steady_inproc(r), |s| s.fit_ns as f64)?,
            inproc_ocp: sum_of(steady_inproc(r), |s| (s.ocp1_ns + s.ocp2_ns) as f64)?,
            per_iteration: sum_of(steady_full(r), |s| {
                let it = s.iterations[0] + s.iterations[1];
                if it == 0 {
                    f64::NAN
                } else {
                    (s.ocp1_ns + s.ocp2_ns) as f64 / f64::from(it)
                }
            }),
        })
    }

    /// Full cycle / (raw IPC + in-process planning), on medians.
    pub fn ratio_p50(&self) -> f64 {
        self.full.p50 / (self.raw.p50 + self.inproc.p50)
    }

    /// The same on the 99th percentiles.
    pub fn ratio_p99(&self) -> f64 {
        self.full.p99 / (self.raw.p99 + self.inproc.p99)
    }
}

fn row_ms(name: &str, s: &Summary) -> String {
    format!(
        "  {name:<28} {:>6} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3}\n",
        s.n,
        ms(s.min),
        ms(s.p50),
        ms(s.p90),
        ms(s.p99),
        ms(s.p999),
        ms(s.max)
    )
}

fn row_us(name: &str, s: &Summary) -> String {
    format!(
        "  {name:<28} {:>6} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1}\n",
        s.n,
        s.min * 1e-3,
        s.p50 * 1e-3,
        s.p90 * 1e-3,
        s.p99 * 1e-3,
        s.p999 * 1e-3,
        s.max * 1e-3
    )
}

/// `Status count, ...` of a series of status codes.
fn status_counts(codes: impl Iterator<Item = u32>) -> String {
    let mut counts = std::collections::BTreeMap::<String, usize>::new();
    for c in codes {
        let name =
            PlanStatus::from_u32(c).map_or_else(|| format!("code {c}"), |p| format!("{p:?}"));
        *counts.entry(name).or_default() += 1;
    }
    counts
        .iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn status_line(r: &RunResult) -> String {
    status_counts(r.full.iter().map(|s| s.status))
}

fn inproc_status_line(r: &RunResult) -> String {
    status_counts(r.inproc.iter().map(|s| s.status))
}

/// The in-process cycles' solver work (episode starts left out): what the OCP time is
/// made of.
fn inproc_work_line(r: &RunResult) -> String {
    let steady = || r.inproc.iter().filter(|s| !s.episode_start);
    let (Some(qp), Some(tr), Some(li)) = (
        sum_of(steady(), |s| f64::from(s.qp_iterations)),
        sum_of(steady(), |s| f64::from(s.trials)),
        sum_of(steady(), |s| f64::from(s.linearizations)),
    ) else {
        return String::new();
    };
    format!(
        "in-process work per cycle (both levels): interior-point iterations p50 {:.0} p99 {:.0} \
         max {:.0}; line-search trials p50 {:.0} p99 {:.0}; linearisations p50 {:.0} p99 {:.0}\n",
        qp.p50, qp.p99, qp.max, tr.p50, tr.p99, li.p50, li.p99
    )
}

/// Medians of the OCP time and SQP iterations by frame of the episode (frame 0, the
/// jump back to the start, included): how fast the warm start settles after a jump.
fn by_frame(r: &RunResult) -> String {
    let e = r.episode_frames.max(1);
    let mut o = String::from("by frame of the episode (p50 OCP1+OCP2 ms / SQP its OCP1+OCP2):");
    for f in 0..e {
        let at = || r.full.iter().enumerate().filter(move |(i, _)| i % e == f);
        let ocp = sum_of(at(), |(_, s)| ms((s.ocp1_ns + s.ocp2_ns) as f64));
        let its = sum_of(at(), |(_, s)| f64::from(s.iterations[0] + s.iterations[1]));
        if let (Some(a), Some(b)) = (ocp, its) {
            o += &format!(" {f}: {:.1}/{:.0}", a.p50, b.p50);
        }
    }
    o + "\n"
}

/// The detailed report of one workload.
pub fn detail(r: &RunResult) -> String {
    let Some(f) = Figures::of(r) else {
        return format!("{}: no steady-state samples\n", r.label);
    };
    let head = format!(
        "  {:<28} {:>6} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
        "", "n", "min", "p50", "p90", "p99", "p99.9", "max"
    );
    let mut o = format!(
        "{}: N = {}, {} points per cloud, {:?}-loop ego, echo peer: {:?}\n",
        r.label, r.intervals, r.points, r.ego, r.echo
    );
    o += &format!(
        "full cycle over IPC (ms; first cycle of each episode left out; breakdown = the \
         trajectory's timing fields):\n{head}"
    );
    o += &row_ms("latency state -> trajectory", &f.full);
    o += &row_ms("  service: receive+validate", &f.receive);
    o += &row_ms("  service: fit", &f.fit);
    o += &row_ms("  service: OCP1 (est. split)", &f.ocp1);
    o += &row_ms("  service: OCP2 (est. split)", &f.ocp2);
    o += &row_ms("  service: OCP1+OCP2", &f.ocp);
    o += &row_ms("  service: rest of cycle", &f.rest);
    o += &row_ms("  service: whole cycle", &f.service);
    o += "baselines (same run, in turns of blocks):\n";
    o += &row_ms("(2) in-process planning", &f.inproc);
    o += &row_ms("    in-process: fit", &f.inproc_fit);
    o += &row_ms("    in-process: OCP1+OCP2", &f.inproc_ocp);
    o += &format!("IPC (µs):\n{head}");
    o += &row_us("IPC + waiting (lat - svc)", &f.ipc_wait);
    o += &row_us("    of which: publish state", &f.state_publish);
    if let (Some(first), Some(rest)) = (&f.ipc_wait_first, &f.ipc_wait_rest) {
        o += &row_us("    1st cycle of block", first);
        o += &row_us("    the other cycles", rest);
    }
    o += &row_us("(1) raw round trip, 1 point", &f.raw);
    o += &row_us(&format!("    raw, {} points", r.points), &f.raw_cloud);
    if let (Some(first), Some(rest)) = (&f.raw_first, &f.raw_rest) {
        o += &row_us("    raw, 1 pt, 1st of block", first);
        o += &row_us("    raw, 1 pt, the others", rest);
    }
    if let Some(b) = &f.raw_busy {
        o += &row_us("    raw, peer busy (- busy)", b);
    }
    o += &format!(
        "IPC overhead (1) = {:.1} µs p50, {:.1} µs p99; planning (2) = {:.3} ms p50, {:.3} ms p99\n",
        f.raw.p50 * 1e-3,
        f.raw.p99 * 1e-3,
        ms(f.inproc.p50),
        ms(f.inproc.p99)
    );
    o += &format!(
        "full / ((1) + (2)) = {:.3} on medians, {:.3} on p99\n",
        f.ratio_p50(),
        f.ratio_p99()
    );
    let starts: Vec<f64> = r
        .full
        .iter()
        .filter(|s| s.episode_start)
        .map(|s| s.latency_ns as f64)
        .collect();
    if let Some(s) = summarize(&starts) {
        o += &format!(
            "episode starts (left out): {} cycles, latency p50 {:.3} ms, max {:.3} ms\n",
            s.n,
            ms(s.p50),
            ms(s.max)
        );
    }
    if let Some(m) = sum_of(steady_full(r).filter(|s| s.fit_in_background), |s| {
        s.map_ns as f64
    }) {
        let lag = |k: u64| steady_full(r).filter(|s| s.map_lag == k).count();
        o += &format!(
            "fit on the service's background thread, beside the cycle (`service: fit` = the \
             fit that ended before the cycle): cloud published -> its map in use p50 {:.3} ms, \
             p99 {:.3} ms; answers planned on this cycle's cloud {}, on the previous cloud's \
             map {}, older {}\n",
            ms(m.p50),
            ms(m.p99),
            lag(0),
            lag(1),
            steady_full(r).filter(|s| s.map_lag > 1).count()
        );
    }
    let warm = steady_full(r).filter(|s| s.warm).count();
    let n = steady_full(r).count();
    let split = r.full.iter().filter(|s| !s.fit_in_cycle).count();
    let neg = r.full.iter().filter(|s| s.ipc_wait_ns < 0).count();
    let [it1, it2] = f.iterations;
    o += &format!(
        "statuses: {}; warm starts {warm}/{n}; fit in an earlier wake-up than the cycle: \
         {split}; latency < service time: {neg}\n",
        status_line(r),
    );
    o += &format!(
        "SQP iterations per cycle: OCP1 p50 {:.0} p99 {:.0} max {:.0}; OCP2 p50 {:.0} p99 {:.0} \
         max {:.0}; in-process statuses: {}\n",
        it1.p50,
        it1.p99,
        it1.max,
        it2.p50,
        it2.p99,
        it2.max,
        inproc_status_line(r)
    );
    o += &inproc_work_line(r);
    o += &by_frame(r);
    if let Some(g) = sum_of(steady_full(r), |s| s.start_gap_m * 1e3) {
        o += &format!(
            "warm-start gap (state sent vs where the previous answer planned it, mm): \
             p50 {:.3} p90 {:.3} p99 {:.3} max {:.3}\n",
            g.p50, g.p90, g.p99, g.max
        );
    }
    if let Some(d) = r.deadline_misses {
        o += &format!("service deadline misses: {d}");
    }
    if let Some(p) = r.wakeups_polled.filter(|&p| p > 0) {
        o += &format!("; inputs taken by the service's busy-polling: {p}");
    }
    if let (Some(a), Some(b)) = (r.receive_allocations, r.receive_bytes) {
        o += &format!("; receive+validate of the last cloud: {a} allocations, {b} bytes");
    }
    o += "\n";
    let lat: Vec<f64> = steady_full(r).map(|s| s.latency_ns as f64).collect();
    if let Some(h) = Histogram::auto(&lat, 20) {
        o += "histogram of the full-cycle latency:\n";
        o += &h.render(1e6, "ms", 50);
    }
    o
}

/// One line per workload of a sweep.
pub fn sweep_table(title: &str, runs: &[RunResult]) -> String {
    let mut o = format!(
        "{title}\n  {:<24} {:>7} {:>4} | {:>19} | {:>19} | {:>8} {:>8} {:>6} {:>8} | {:>6}\n",
        "workload",
        "points",
        "N",
        "full p50 / p99 ms",
        "inproc p50 / p99 ms",
        "fit ms",
        "OCP ms",
        "SQP it",
        "ms/it",
        "ratio"
    );
    o += &format!(
        "  {:<24} {:>7} {:>4}   {:>19}   {:>19}   {:>8} {:>8} {:>6} {:>8}   {:>6}\n",
        "", "", "", "", "", "p50", "p50", "p50", "p50", "p50"
    );
    for r in runs {
        let Some(f) = Figures::of(r) else {
            o += &format!("  {:<24} no samples\n", r.label);
            continue;
        };
        let its = sum_of(steady_full(r), |s| {
            f64::from(s.iterations[0] + s.iterations[1])
        });
        o += &format!(
            "  {:<24} {:>7} {:>4} | {:>9.3} {:>9.3} | {:>9.3} {:>9.3} | {:>8.3} {:>8.3} {:>6.0} {:>8.3} | {:>6.3}\n",
            r.label,
            r.points,
            r.intervals,
            ms(f.full.p50),
            ms(f.full.p99),
            ms(f.inproc.p50),
            ms(f.inproc.p99),
            ms(f.fit.p50),
            ms(f.ocp1.p50 + f.ocp2.p50),
            its.map_or(f64::NAN, |s| s.p50),
            f.per_iteration.map_or(f64::NAN, |s| ms(s.p50)),
            f.ratio_p50()
        );
        let busy = f.raw_busy.map_or_else(
            || "-".to_string(),
            |b| format!("{:.1} / {:.1}", b.p50 * 1e-3, b.p99 * 1e-3),
        );
        o += &format!(
            "  {:<24} IPC µs p50 / p99: raw 1 pt {:.1} / {:.1}, raw {} pts {:.1} / {:.1}, raw busy {busy}, \
             lat-svc {:.1} / {:.1}; statuses {}\n",
            "",
            f.raw.p50 * 1e-3,
            f.raw.p99 * 1e-3,
            r.points,
            f.raw_cloud.p50 * 1e-3,
            f.raw_cloud.p99 * 1e-3,
            f.ipc_wait.p50 * 1e-3,
            f.ipc_wait.p99 * 1e-3,
            status_line(r)
        );
    }
    o
}

fn run_echo_peer(args: &Args) -> Result<()> {
    let (Some(instance), Some(prefix)) = (&args.peer_instance, &args.peer_prefix) else {
        bail!("--echo-peer needs --peer-instance and --peer-prefix");
    };
    let iox = config_with_prefix(prefix, args.peer_root.as_deref())?;
    let node = services::create_node("riskplan-bench-echo-peer", Some(&iox))?;
    echo::run_standalone(&node, instance)?;
    Ok(())
}

pub fn run(args: Args) -> Result<()> {
    if args.echo_peer {
        return run_echo_peer(&args);
    }
    let opts = BenchOptions {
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
        fit_cpu: args.fit_cpu,
        client_spin: Duration::from_micros(args.client_spin),
        service_spin_us: args.service_spin,
        cpu_latency_us: args.cpu_latency,
        echo_fallback: EchoMode::Process,
        verbose: true,
    };
    let started = Instant::now();
    let report = run_bench(&opts)?;
    println!(
        "riskplan bench: paper case {}, {:?}-loop ego, {} cycles (sweeps {}), {}, block {}, episode {} \
         frames at {} Hz, object wobble {} m, warm SQP iterations {}, fit {}, scheduling {}",
        report.case,
        opts.ego,
        opts.cycles,
        opts.sweep_cycles,
        if !report.pinned {
            "not pinned"
        } else if opts.fit_cpu == FitCpu::Cycle {
            "bench on CPU 0, service cycle thread + fit thread + echo on CPU 1"
        } else {
            "bench + service fit thread on CPU 0, service cycle thread + echo on CPU 1"
        },
        opts.block,
        opts.episode_frames,
        FRAME_RATE,
        opts.wobble,
        opts.warm_iterations
            .map_or_else(|| "service default".to_string(), |k| k.to_string()),
        if opts.fit_in_background {
            "in the background"
        } else {
            "inline"
        },
        if opts.realtime > 0 {
            format!(
                "SCHED_FIFO {} (bench and service cycle threads), fit thread {:?}",
                opts.realtime, opts.fit_priority
            )
        } else {
            format!("normal, fit thread {:?}", opts.fit_priority)
        }
    );
    if !opts.client_spin.is_zero() {
        println!(
            "the bench busy-polls up to {} µs for each answer and pong before blocking",
            opts.client_spin.as_micros()
        );
    }
    if opts.service_spin_us > 0 {
        println!(
            "the service busy-polls up to {} µs after each input before it sleeps",
            opts.service_spin_us
        );
    }
    println!(
        "{}",
        cpu_latency_line(opts.cpu_latency_us, report.cpu_latency_in_force_us)
    );
    println!();
    print!("{}", detail(&report.main));
    if !report.points_sweep.is_empty() {
        println!();
        print!(
            "{}",
            sweep_table(
                "sweep over cloud size (zero copy: raw IPC flat):",
                &report.points_sweep
            )
        );
    }
    if !report.intervals_sweep.is_empty() {
        println!();
        print!(
            "{}",
            sweep_table("sweep over shooting intervals N:", &report.intervals_sweep)
        );
    }
    println!("\nwall time {:.1} s", started.elapsed().as_secs_f64());
    if let Some(path) = &args.json {
        let text = serde_json::to_string(&report).context("encoding the samples")?;
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
        println!("samples: {}", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The riskplan-service binary: `$RISKPLAN_SERVICE_BIN`, else built (release) by cargo.
    fn service_bin() -> PathBuf {
        if let Some(p) = std::env::var_os("RISKPLAN_SERVICE_BIN") {
            return PathBuf::from(p);
        }
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let status = Command::new(cargo)
            .args([
                "build",
                "--release",
                "-p",
                "riskplan-service",
                "--bin",
                "riskplan-service",
            ])
            .status()
            .expect("running cargo build");
        assert!(status.success(), "building riskplan-service failed");
        let target = std::env::var_os("CARGO_TARGET_DIR").map_or_else(
            || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target"),
            PathBuf::from,
        );
        target.join("release/riskplan-service")
    }

    #[test]
    fn every_cycle_is_answered_with_its_own_sequence_number() {
        let opts = BenchOptions {
            cycles: 12,
            sweep_cycles: 4,
            points: vec![1000, 4000],
            intervals: vec![25],
            pin: false,
            case: 1,
            sweep: true,
            episode_frames: 4,
            ego: EgoMode::Closed,
            wobble: DEFAULT_WOBBLE,
            block: 4,
            pings: 3,
            budget_ms: None,
            service_bin: Some(service_bin()),
            warm_iterations: None,
            fit_in_background: true,
            realtime: 0,
            fit_priority: FitPriority::Low,
            fit_cpu: FitCpu::Client,
            client_spin: Duration::from_micros(50),
            // long enough that back-to-back pings are taken by polling even on a busy
            // machine (asserted below)
            service_spin_us: 2000,
            // where the device is writable (root), the service holds a 0 µs bound
            cpu_latency_us: std::fs::OpenOptions::new()
                .write(true)
                .open(riskplan_service::daemon::cpu_latency::DEVICE)
                .ok()
                .map(|_| 0),
            echo_fallback: EchoMode::Thread,
            verbose: false,
        };
        let report = run_bench(&opts).expect("bench");
        if opts.cpu_latency_us.is_some() {
            assert_eq!(
                report.cpu_latency_in_force_us,
                Some(0),
                "held by the service"
            );
        }
        let runs = std::iter::once(&report.main)
            .chain(&report.points_sweep)
            .chain(&report.intervals_sweep);
        let mut n = 0;
        for r in runs {
            let want = if n == 0 { 12 } else { 4 };
            assert_eq!(r.full.len(), want, "{}", r.label);
            assert_eq!(r.inproc.len(), want);
            for s in &r.inproc {
                // A planned answer took at least one QP, and so one linearisation.
                if PlanStatus::from_u32(s.status).is_some_and(|st| st.is_planned()) {
                    assert!(s.qp_iterations >= 1 && s.linearizations >= 1, "{s:?}");
                }
            }
            assert_eq!(r.raw_ns.len(), want * opts.pings);
            assert_eq!(r.raw_cloud_ns.len(), want * opts.pings);
            assert_eq!(r.raw_busy_ns.len(), want.div_ceil(opts.block));
            // one burst of pings per block, each starting where the last one ended
            let bursts: Vec<usize> = (0..want.div_ceil(opts.block))
                .map(|b| b * opts.block * opts.pings)
                .collect();
            assert_eq!(r.raw_block_starts, bursts, "{}", r.label);
            // the service's spin took inputs (pings at least) without a wake-up
            assert!(r.wakeups_polled.is_some_and(|p| p > 0), "{}", r.label);
            let f = Figures::of(r).expect("figures");
            let (first, rest) = (f.raw_first.expect("first"), f.raw_rest.expect("rest"));
            assert_eq!((first.n, first.n + rest.n), (bursts.len(), r.raw_ns.len()));
            for (i, s) in r.full.iter().enumerate() {
                assert_eq!(s.answered_sequence, s.sequence, "{} cycle {i}", r.label);
                assert!(PlanStatus::from_u32(s.status).is_some());
                assert!(s.latency_ns > 0);
            }
            // sequence numbers increase by one per cycle within a service
            for w in r.full.windows(2) {
                assert_eq!(w[1].sequence, w[0].sequence + 1);
            }
            assert!(r.full.iter().filter(|s| s.episode_start).count() >= 1);
            // Closed loop: episodes start at the case's start; in between, the ego
            // moves on by about v * period along the plan it was sent.
            let start = crate::harness::sim::ego_array(&paper_case(1).expect("case").ego);
            for (i, w) in r.full.windows(2).enumerate() {
                if w[1].episode_start {
                    assert_eq!(w[1].ego, start, "{} cycle {}", r.label, i + 1);
                    continue;
                }
                let step = glam::DVec2::new(w[1].ego[0] - w[0].ego[0], w[1].ego[1] - w[0].ego[1]);
                let v = w[0].ego[3].max(w[1].ego[3]);
                assert!(
                    step.length() <= v / FRAME_RATE + 1e-6,
                    "{} cycle {i}",
                    r.label
                );
                assert!(w[1].ego.iter().all(|x| x.is_finite()));
            }
            let first = r.full.first().map(|s| s.episode_start);
            assert_eq!(first, Some(true));
            n += 1;
        }
        assert_eq!(n, 1 + 2 + 1);
        assert_eq!(report.points_sweep[0].intervals, MAIN_INTERVALS);
        assert_eq!(report.intervals_sweep[0].intervals, 25);
        // the report renders
        assert!(detail(&report.main).contains("full / ((1) + (2))"));
    }
}
