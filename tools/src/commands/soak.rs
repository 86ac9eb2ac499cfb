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

mod memory;

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use riskplan_client::{ClientError, CloudInfo, PlannerClient};
use riskplan_service::cycle::PlannerConfig;
use riskplan_service::risk_map::RECOMMENDED_INFLATE_PER_EGO_WIDTH;
use riskplan_types::cloud::{PointSettings, generate_points};
use riskplan_types::scenario::{Area, Scenario, paper_case};
use riskplan_types::services::config_with_prefix;
use riskplan_types::stream::{Frame, StreamHeader, TrajectorySummary};
use riskplan_types::wire::{LabeledPoint, MAX_INTERVALS, PlanStatus, PlannerStatus, VehicleState};
use serde::Serialize;

pub use memory::{Percentiles, Rss, read_rss};

use crate::harness::sim::{Driver, ego_array};
use crate::harness::spawn::{SpawnedService, service_binary, service_config, unique};
use crate::harness::stats::LogHistogram;

/// Simulated time per cycle (s): state timestamps advance by 100 ms.
pub const CYCLE_DT: f64 = 0.1;

#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Planning cycles (states published and answered), warm-up included.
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

/// The scenario with every object moved to phase `j / m` of its motion.
pub fn moved_scenario(base: &Scenario, j: usize, m: usize, amplitude: f64) -> Scenario {
    const GOLDEN_ANGLE: f64 = 2.399_963_229_728_653;
    let mut s = base.clone();
    let phase = std::f64::consts::TAU * j as f64 / m as f64;
    for (i, o) in s.objects.iter_mut().enumerate() {
        let dir = glam::DVec2::from_angle(i as f64 * GOLDEN_ANGLE);
        let off = amplitude * (phase + 0.7 * i as f64).sin();
        o.shape = o.shape.translated(off * dir);
        o.velocity = None;
    }
    s
}

/// The ring of clouds of one motion period.
struct Workload {
    clouds: Vec<Vec<LabeledPoint>>,
    area: Area,
}

fn make_workload(scenario: &Scenario, header: &StreamHeader, args: &Args) -> Result<Workload> {
    let spacing = match args.points {
        Some(n) => (scenario.area.width() * scenario.area.height() / n as f64).sqrt(),
        None => PointSettings::default().spacing,
    };
    let settings = PointSettings::default()
        .spacing(spacing)
        .inflate(RECOMMENDED_INFLATE_PER_EGO_WIDTH * scenario.vehicle.width);
    let mut clouds = Vec::with_capacity(args.clouds);
    for j in 0..args.clouds {
        let moved = moved_scenario(scenario, j, args.clouds, args.amplitude);
        let cloud = generate_points(&moved, &settings.seed(1 + j as u64))
            .with_context(|| format!("points of cloud {j}"))?;
        let frame = Frame::from_cloud(0.0, None, &cloud, header)?;
        clouds.push(frame.wire_points());
    }
    Ok(Workload {
        clouds,
        area: scenario.area,
    })
}

/// Memory of both processes at one cycle count.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MemorySample {
    /// Cycles done when the sample was taken.
    pub cycle: usize,
    /// Seconds since the start of the loop.
    pub elapsed_s: f64,
    pub service: Rss,
    pub client: Rss,
}

/// How one process's memory developed after the warm-up (KiB).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Growth {
    pub start_kib: u64,
    pub end_kib: u64,
    pub max_kib: u64,
    /// `end - start` of `VmRSS`.
    pub end_minus_start_kib: i64,
    /// Least-squares slope of `VmRSS` over the samples (KiB per 1000 cycles).
    pub slope_kib_per_1000: f64,
    /// The slope times the measured cycles: the fitted growth over the run (KiB).
    pub fitted_growth_kib: f64,
    /// The same two for `RssAnon` (heap: where a leak shows first).
    pub anon_end_minus_start_kib: i64,
    pub anon_slope_kib_per_1000: f64,
    /// Within the threshold on both measures.
    pub flat: bool,
}

fn growth(samples: &[MemorySample], pick: impl Fn(&MemorySample) -> Rss, max: f64) -> Growth {
    let first = samples.first().map(&pick).unwrap_or_default();
    let last = samples.last().map(&pick).unwrap_or_default();
    let span = match (samples.first(), samples.last()) {
        (Some(a), Some(b)) => (b.cycle - a.cycle) as f64,
        _ => 0.0,
    };
    let fit = |f: &dyn Fn(&Rss) -> u64| {
        let pts: Vec<(f64, f64)> = samples
            .iter()
            .map(|s| (s.cycle as f64 / 1000.0, f(&pick(s)) as f64))
            .collect();
        memory::slope(&pts).unwrap_or(0.0)
    };
    let slope = fit(&|r| r.vm_rss_kib);
    let end_minus_start = last.vm_rss_kib as i64 - first.vm_rss_kib as i64;
    let fitted = slope * span / 1000.0;
    Growth {
        start_kib: first.vm_rss_kib,
        end_kib: last.vm_rss_kib,
        max_kib: samples
            .iter()
            .map(|s| pick(s).vm_rss_kib)
            .max()
            .unwrap_or(0),
        end_minus_start_kib: end_minus_start,
        slope_kib_per_1000: slope,
        fitted_growth_kib: fitted,
        anon_end_minus_start_kib: last.anon_kib as i64 - first.anon_kib as i64,
        anon_slope_kib_per_1000: fit(&|r| r.anon_kib),
        flat: (end_minus_start as f64) <= max && fitted <= max,
    }
}

/// States that got no answer, by reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Unanswered {
    /// Timed out, and the service counted a superseded or dropped state meanwhile.
    pub superseded_or_dropped: u64,
    /// The answer came from a restarted planner (a new boot id).
    pub restart: u64,
    /// Timed out with nothing counted: a lost input.
    pub without_reason: u64,
}

/// Clouds published and what the service says it did with them (counter differences).
/// The service fits in the background and drives as fast as it answers, so clouds that
/// arrive during a fit are superseded by newer ones: `received = fits + superseded +
/// rejected + in_flight`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct CloudAccounting {
    pub published: u64,
    pub received: u64,
    pub fits: u64,
    pub superseded: u64,
    pub dropped: u64,
    /// Received but not finished at the end (being fitted, or held for the next fit).
    pub in_flight: u64,
}

/// Everything a soak run measured.
#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    pub case: u8,
    pub mode: &'static str,
    /// Cycles done (fewer than requested if `--max-seconds` stopped the run).
    pub cycles: usize,
    pub cycles_requested: usize,
    pub warmup: usize,
    pub points_per_cloud: usize,
    pub clouds: usize,
    pub cloud_every: usize,
    pub intervals: usize,
    pub budget_ms: f64,
    pub warm_iterations: usize,
    /// Unix time (s) of the start, and the load averages at start and end.
    pub started_unix_s: u64,
    pub load_start: [f64; 3],
    pub load_end: [f64; 3],
    pub wall_s: f64,
    /// Cycles per second after the warm-up.
    pub cycles_per_s: f64,
    pub answered: u64,
    pub unanswered: Unanswered,
    /// Answers that cannot be used: unknown status code, non-finite numbers, < 2 nodes.
    pub unusable: u64,
    pub statuses: BTreeMap<String, u64>,
    /// The service's deadline misses, in all and after the warm-up.
    pub deadline_misses: Option<u64>,
    pub deadline_misses_measured: Option<u64>,
    /// State published -> trajectory received, after the warm-up.
    pub latency: Option<Percentiles>,
    /// The service's own cycle time (`timing.cycle_ns`), after the warm-up.
    pub service_cycle: Option<Percentiles>,
    pub cloud_accounting: CloudAccounting,
    pub max_growth_kib: f64,
    pub service_pid: u32,
    pub client_pid: u32,
    pub service_memory: Growth,
    pub client_memory: Growth,
    pub memory_samples: Vec<MemorySample>,
    /// Why the run failed (empty: passed).
    /// A signal ended the run early (the report covers `cycles`).
    pub interrupted: bool,
    pub failures: Vec<String>,
}

fn load_average() -> [f64; 3] {
    let text = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let mut it = text
        .split_whitespace()
        .map(|v| v.parse().unwrap_or(f64::NAN));
    [
        it.next().unwrap_or(f64::NAN),
        it.next().unwrap_or(f64::NAN),
        it.next().unwrap_or(f64::NAN),
    ]
}

fn progress_bar(len: u64, hidden: bool) -> ProgressBar {
    if hidden || len < 20 || !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new(len);
    if let Ok(style) = ProgressStyle::with_template(
        "{elapsed_precise} [{wide_bar}] cycle {pos}/{len} {per_sec} {msg}",
    ) {
        pb.set_style(style.progress_chars("=> "));
    }
    pb
}

/// The private service and this process as its client.
struct Connection {
    // Field order = drop order: the client goes before its service.
    client: PlannerClient,
    spawned: SpawnedService,
}

fn connect(config: PlannerConfig, args: &Args) -> Result<Connection> {
    let bin = match args.in_process {
        true => None,
        false => Some(service_binary(args.service_bin.as_deref())?),
    };
    let instance = format!("soak-{}", unique());
    let mut spawned = SpawnedService::prepare(config, Some(&instance))?;
    let iox = config_with_prefix(&spawned.prefix, Some(&spawned.root_str()))?;
    // The client creates the services before the planner starts (see spawn.rs).
    let mut client = PlannerClient::connect_with_config(&spawned.instance, &iox)
        .context("connecting to the private service's namespace")?;
    match &bin {
        Some(bin) => spawned.start(bin)?,
        None => spawned.start_in_process()?,
    }
    spawned.wait_ready(&mut client)?;
    Ok(Connection { client, spawned })
}

fn soak_config(header: &StreamHeader, scenario: &Scenario, args: &Args) -> Result<PlannerConfig> {
    let mut c = service_config(header, scenario, args.budget_ms)?;
    if let Some(n) = args.intervals {
        c.horizon.intervals = n;
    }
    if let Some(k) = args.warm_iterations {
        c.sqp.warm_max_iterations = k;
    }
    c.validate().context("soak configuration")?;
    Ok(c)
}

/// Counters of the service that explain inputs without an answer.
fn explained(s: &PlannerStatus) -> u64 {
    s.superseded_states + s.dropped_states
}

/// Runs the soak as `args` says and returns its report (failures listed in it).
pub fn run_soak(args: &Args) -> Result<SoakReport> {
    args.validate()?;
    let scenario = paper_case(args.case)
        .with_context(|| format!("--case {}: there are paper cases 1, 2 and 3", args.case))?;
    let header = StreamHeader::from_scenario(&scenario, 1.0 / CYCLE_DT, true, "riskplan soak")?;
    let config = soak_config(&header, &scenario, args)?;
    let log = |s: String| {
        if !args.quiet {
            eprintln!("{s}");
        }
    };
    let workload = make_workload(&scenario, &header, args)?;
    let points_per_cloud = workload.clouds.first().map_or(0, Vec::len);
    let (intervals, budget_ms, warm_iterations) = (
        config.horizon.intervals,
        config.cycle.budget_ms,
        config.sqp.warm_max_iterations,
    );
    let mut conn = connect(config, args)?;
    let service_pid = conn
        .spawned
        .pid()
        .context("the service has no process id")?;
    let client_pid = std::process::id();
    log(format!(
        "soak: service {} (pid {service_pid}), paper case {}, {} clouds of ~{points_per_cloud} points, \
         a new one every {} cycles, N = {intervals}",
        conn.spawned.instance, args.case, args.clouds, args.cloud_every
    ));

    let warmup = args.warmup_cycles();
    let period = args.sample_period();
    let timeout = Duration::from_secs_f64(args.timeout);
    let started_unix_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let load_start = load_average();
    // Ctrl-C ends the run with a (partial) report instead of killing the process.
    conn.client
        .catch_termination_signals()
        .context("interrupted before the soak started")?;
    let first_status = conn.client.status().ok().flatten();
    let mut warm_status: Option<PlannerStatus> = None;
    let mut latency = LogHistogram::default();
    let mut service_cycle = LogHistogram::default();
    let mut statuses = [0u64; PlanStatus::ALL.len()];
    let mut unknown_status = BTreeMap::<u32, u64>::new();
    let mut unanswered = Unanswered::default();
    let (mut answered, mut unusable, mut published_clouds) = (0u64, 0u64, 0u64);
    let mut samples = Vec::with_capacity((args.cycles - warmup) / period + 2);
    let mut explained_seen = first_status.as_ref().map_or(0, explained);
    let mut driver = Driver::new(&scenario.vehicle, 0.0, ego_array(&scenario.ego));
    let pb = progress_bar(args.cycles as u64, args.quiet);
    let loop_start = Instant::now();
    let mut measured_start = loop_start;
    let mut cycles_done = 0;
    let mut interrupted = false;

    for c in 0..args.cycles {
        let k = c % args.episode_frames;
        if k == 0 {
            driver = Driver::new(&scenario.vehicle, 0.0, ego_array(&scenario.ego));
        }
        let seq = c as u64 + 1;
        let ts = 1_000_000_000 + c as u64 * (CYCLE_DT * 1e9) as u64;
        if c % args.cloud_every == 0 {
            let points = &workload.clouds[(c / args.cloud_every) % workload.clouds.len()];
            let a = &workload.area;
            let info = CloudInfo {
                timestamp_ns: ts,
                x_min: a.x_min,
                x_max: a.x_max,
                y_min: a.y_min,
                y_max: a.y_max,
            };
            conn.client
                .publish_points(points, info)
                .context("publishing a cloud")?;
            published_clouds += 1;
        }
        let state = VehicleState::new(seq, ts, driver.state());
        let t0 = Instant::now();
        conn.client
            .publish_state(&state)
            .context("publishing a state")?;
        let answer = conn.client.wait_answer(seq, timeout);
        let latency_ns = t0.elapsed().as_nanos() as u64;
        let t_k = k as f64 * CYCLE_DT;
        match answer {
            Ok(t) => {
                answered += 1;
                match t.plan_status() {
                    Some(s) => statuses[s.code() as usize] += 1,
                    None => *unknown_status.entry(t.status).or_default() += 1,
                }
                if t.plan_status().is_none() || !t.is_finite() || t.nodes() < 2 {
                    unusable += 1;
                }
                if c >= warmup {
                    latency.add(latency_ns);
                    service_cycle.add(t.timing.cycle_ns);
                }
                driver.follow(t_k, &TrajectorySummary::from_wire(&t, latency_ns));
            }
            Err(ClientError::Timeout { .. }) => {
                let now = conn.client.status().ok().flatten();
                let e = now.as_ref().map_or(explained_seen, explained);
                if e > explained_seen {
                    unanswered.superseded_or_dropped += 1;
                } else {
                    unanswered.without_reason += 1;
                }
                explained_seen = e;
                pb.suspend(|| eprintln!("state {seq}: no answer within {timeout:?}"));
            }
            Err(ClientError::ServiceRestarted { .. }) => unanswered.restart += 1,
            Err(ClientError::Interrupted) => {
                // Ctrl-C: stop here and report what was measured.
                interrupted = true;
                break;
            }
            Err(e) => {
                return Err(e).with_context(|| {
                    format!(
                        "waiting for the answer to state {seq}\n{}",
                        conn.spawned.log_tail()
                    )
                });
            }
        }
        driver.advance_to(t_k + CYCLE_DT);
        if conn.client.termination_requested() {
            interrupted = true;
        }
        let done = c + 1;
        cycles_done = done;
        let out_of_time = args
            .max_seconds
            .is_some_and(|s| done >= warmup + 2 && loop_start.elapsed().as_secs_f64() >= s);
        if done == warmup {
            warm_status = conn.client.status().ok().flatten();
            measured_start = Instant::now();
        }
        let last = done == args.cycles || out_of_time || interrupted;
        if done >= warmup && ((done - warmup).is_multiple_of(period) || last) {
            let sample = MemorySample {
                cycle: done,
                elapsed_s: loop_start.elapsed().as_secs_f64(),
                service: read_rss(service_pid).context("reading the service's memory")?,
                client: read_rss(client_pid).unwrap_or_default(),
            };
            pb.set_message(format!("service RSS {} KiB", sample.service.vm_rss_kib));
            // Without a bar (not a TTY), a progress line every 10 samples.
            if !args.quiet && pb.is_hidden() && (done - warmup).is_multiple_of(period * 10) {
                eprintln!(
                    "  {done}/{} cycles, {:.0} s, service RSS {} KiB, client RSS {} KiB",
                    args.cycles,
                    sample.elapsed_s,
                    sample.service.vm_rss_kib,
                    sample.client.vm_rss_kib
                );
            }
            samples.push(sample);
        }
        pb.inc(1);
        if out_of_time {
            pb.suspend(|| eprintln!("--max-seconds reached after {done} cycles"));
            break;
        }
        if interrupted {
            pb.suspend(|| eprintln!("interrupted by a signal after {done} cycles"));
            break;
        }
    }
    pb.finish_and_clear();
    let wall_s = loop_start.elapsed().as_secs_f64();
    let measured_s = measured_start.elapsed().as_secs_f64();

    // The status published right after the last trajectory may still be on its way.
    let want = first_status.map_or(0, |s| s.cycles_served) + answered;
    let last_status = conn
        .client
        .wait_status(Duration::from_secs(2), |s| s.cycles_served >= want)
        .ok()
        .or_else(|| conn.client.status().ok().flatten());
    let diff = |f: fn(&PlannerStatus) -> u64, from: Option<PlannerStatus>| {
        last_status.map(|b| f(&b).saturating_sub(from.map_or(0, |a| f(&a))))
    };
    let cloud_accounting = CloudAccounting {
        published: published_clouds,
        received: diff(|s| s.clouds_received, first_status).unwrap_or(0),
        fits: diff(|s| s.fits, first_status).unwrap_or(0),
        superseded: diff(|s| s.superseded_clouds, first_status).unwrap_or(0),
        dropped: diff(|s| s.dropped_clouds, first_status).unwrap_or(0),
        in_flight: last_status.map_or(0, |s| s.clouds_received.saturating_sub(s.clouds_finished)),
    };
    let deadline_misses = diff(|s| s.deadline_misses, first_status);
    let deadline_misses_measured = diff(|s| s.deadline_misses, warm_status);

    let max = args.max_growth_kib;
    let service_memory = growth(&samples, |s| s.service, max);
    let client_memory = growth(&samples, |s| s.client, max);
    let mut status_map: BTreeMap<String, u64> = PlanStatus::ALL
        .iter()
        .zip(statuses)
        .filter(|(_, n)| *n > 0)
        .map(|(s, n)| (format!("{s:?}"), n))
        .collect();
    for (code, n) in &unknown_status {
        status_map.insert(format!("code {code}"), *n);
    }
    let mut report = SoakReport {
        case: args.case,
        mode: if args.in_process {
            "in-process"
        } else {
            "spawn"
        },
        cycles: cycles_done,
        cycles_requested: args.cycles,
        warmup,
        points_per_cloud,
        clouds: args.clouds,
        cloud_every: args.cloud_every,
        intervals,
        budget_ms,
        warm_iterations,
        started_unix_s,
        load_start,
        load_end: load_average(),
        wall_s,
        cycles_per_s: cycles_done.saturating_sub(warmup) as f64 / measured_s.max(1e-9),
        answered,
        unanswered,
        unusable,
        statuses: status_map,
        deadline_misses,
        deadline_misses_measured,
        latency: latency.summary().map(|s| Percentiles::from_ns(&s)),
        service_cycle: service_cycle.summary().map(|s| Percentiles::from_ns(&s)),
        cloud_accounting,
        max_growth_kib: max,
        service_pid,
        client_pid,
        service_memory,
        client_memory,
        memory_samples: samples,
        interrupted,
        failures: Vec::new(),
    };
    report.failures = failures(&report);
    Ok(report)
}

/// What makes a run fail.
pub fn failures(r: &SoakReport) -> Vec<String> {
    let mut f = Vec::new();
    if r.interrupted {
        f.push(format!(
            "interrupted by a signal after {} of {} cycles (this report covers those)",
            r.cycles, r.cycles_requested
        ));
    }
    let mem = |name: &str, g: &Growth, f: &mut Vec<String>| {
        if !g.flat {
            f.push(format!(
                "{name} memory grew: VmRSS end - start {} KiB, fitted {:.0} KiB \
                 (slope {:.1} KiB / 1000 cycles), allowed {} KiB",
                g.end_minus_start_kib, g.fitted_growth_kib, g.slope_kib_per_1000, r.max_growth_kib
            ));
        }
    };
    mem("service", &r.service_memory, &mut f);
    if r.service_pid != r.client_pid {
        mem("client", &r.client_memory, &mut f);
    }
    if r.unanswered.without_reason > 0 {
        f.push(format!(
            "{} states went unanswered without a reason the service counted",
            r.unanswered.without_reason
        ));
    }
    if r.unusable > 0 {
        f.push(format!(
            "{} answers were unusable (unknown status, non-finite, < 2 nodes)",
            r.unusable
        ));
    }
    let a = &r.cloud_accounting;
    if a.received + a.dropped < a.published {
        f.push(format!(
            "clouds: {} published, only {} received and {} counted as dropped",
            a.published, a.received, a.dropped
        ));
    }
    f
}

fn pct_line(name: &str, p: Option<&Percentiles>) -> String {
    match p {
        Some(p) => format!(
            "  {name:<28} {:>7} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3}\n",
            p.n, p.min_ms, p.p50_ms, p.p90_ms, p.p99_ms, p.p999_ms, p.max_ms, p.mean_ms
        ),
        None => format!("  {name:<28} no samples\n"),
    }
}

fn growth_line(name: &str, g: &Growth) -> String {
    format!(
        "  {name:<8} VmRSS start {} KiB, end {} KiB, max {} KiB, end - start {:+} KiB, \
         slope {:+.1} KiB / 1000 cycles (fitted {:+.0} KiB); RssAnon end - start {:+} KiB, \
         slope {:+.1}; {}\n",
        g.start_kib,
        g.end_kib,
        g.max_kib,
        g.end_minus_start_kib,
        g.slope_kib_per_1000,
        g.fitted_growth_kib,
        g.anon_end_minus_start_kib,
        g.anon_slope_kib_per_1000,
        if g.flat { "flat" } else { "GROWS" }
    )
}

/// The report as text.
pub fn summary(r: &SoakReport) -> String {
    let mut o = format!(
        "riskplan soak: paper case {} ({}), {} cycles ({} warm-up), {} clouds of {} points, \
         a new one every {} cycles, N = {}, budget {} ms, warm SQP iterations {}\n",
        r.case,
        r.mode,
        if r.cycles == r.cycles_requested {
            r.cycles.to_string()
        } else {
            format!("{} (of {} requested)", r.cycles, r.cycles_requested)
        },
        r.warmup,
        r.clouds,
        r.points_per_cloud,
        r.cloud_every,
        r.intervals,
        r.budget_ms,
        r.warm_iterations
    );
    o += &format!(
        "wall {:.1} s, {:.2} cycles/s after the warm-up; load average {:.2} {:.2} {:.2} -> {:.2} {:.2} {:.2}\n",
        r.wall_s,
        r.cycles_per_s,
        r.load_start[0],
        r.load_start[1],
        r.load_start[2],
        r.load_end[0],
        r.load_end[1],
        r.load_end[2]
    );
    o += &format!(
        "  {:<28} {:>7} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
        "(ms, after the warm-up)", "n", "min", "p50", "p90", "p99", "p99.9", "max", "mean"
    );
    o += &pct_line("latency state -> trajectory", r.latency.as_ref());
    o += &pct_line("service cycle", r.service_cycle.as_ref());
    let st: Vec<String> = r.statuses.iter().map(|(k, v)| format!("{k} {v}")).collect();
    o += &format!(
        "answered {} of {}; statuses: {}; unusable answers {}\n",
        r.answered,
        r.cycles,
        st.join(", "),
        r.unusable
    );
    let u = &r.unanswered;
    o += &format!(
        "unanswered: {} without reason, {} superseded/dropped (counted by the service), {} across a restart\n",
        u.without_reason, u.superseded_or_dropped, u.restart
    );
    let opt = |v: Option<u64>| v.map_or_else(|| "?".to_string(), |v| v.to_string());
    o += &format!(
        "deadline misses (service): {} in all, {} after the warm-up\n",
        opt(r.deadline_misses),
        opt(r.deadline_misses_measured)
    );
    let a = &r.cloud_accounting;
    o += &format!(
        "clouds: {} published, {} received, {} fits, {} superseded, {} dropped, {} in flight at the end\n",
        a.published, a.received, a.fits, a.superseded, a.dropped, a.in_flight
    );
    o += &format!(
        "memory after the warm-up ({} samples, threshold {} KiB):\n",
        r.memory_samples.len(),
        r.max_growth_kib
    );
    o += &growth_line("service", &r.service_memory);
    if r.service_pid == r.client_pid {
        o += "  client   (the same process: --in-process)\n";
    } else {
        o += &growth_line("client", &r.client_memory);
    }
    if r.failures.is_empty() {
        o += "verdict: PASS (memory flat, every state answered, every answer usable)\n";
    } else {
        o += "verdict: FAIL\n";
        for f in &r.failures {
            o += &format!("  - {f}\n");
        }
    }
    o
}

pub fn run(args: Args) -> Result<()> {
    let report = run_soak(&args)?;
    print!("{}", summary(&report));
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn objects_move_and_stay_within_the_amplitude() {
        let s = paper_case(1).expect("case 1");
        let a = moved_scenario(&s, 0, 8, 1.5);
        let b = moved_scenario(&s, 3, 8, 1.5);
        assert_eq!(a.objects.len(), s.objects.len());
        assert_ne!(a.objects, b.objects, "consecutive phases differ");
        let p = moved_scenario(&s, 8, 8, 1.5);
        // one period later: back where phase 0 was (to rounding)
        let (pa, pp) = (
            serde_json::to_value(&a.objects).expect("json"),
            serde_json::to_value(&p.objects).expect("json"),
        );
        let flat = |v: &serde_json::Value| -> Vec<f64> {
            let mut out = Vec::new();
            fn walk(v: &serde_json::Value, out: &mut Vec<f64>) {
                match v {
                    serde_json::Value::Number(n) => out.extend(n.as_f64()),
                    serde_json::Value::Array(a) => a.iter().for_each(|x| walk(x, out)),
                    serde_json::Value::Object(o) => o.values().for_each(|x| walk(x, out)),
                    _ => {}
                }
            }
            walk(v, &mut out);
            out
        };
        for (x, y) in flat(&pa).iter().zip(flat(&pp)) {
            assert!((x - y).abs() < 1e-9);
        }
        assert!(moved_scenario(&s, 5, 8, 1.5).validate().is_ok());
    }

    #[test]
    fn growth_flags_a_leak_and_passes_flat_memory() {
        let sample = |cycle: usize, kib: u64| MemorySample {
            cycle,
            elapsed_s: 0.0,
            service: Rss {
                vm_rss_kib: kib,
                anon_kib: kib / 2,
                shmem_kib: 0,
                hwm_kib: kib,
            },
            client: Rss::default(),
        };
        let flat: Vec<_> = (0..20).map(|i| sample(100 + 100 * i, 50_000)).collect();
        let g = growth(&flat, |s| s.service, 1024.0);
        assert!(g.flat);
        assert_eq!(g.end_minus_start_kib, 0);
        assert_eq!(g.slope_kib_per_1000, 0.0);
        // 10 KiB per cycle: 10_000 KiB per 1000 cycles, ~19 MiB over the run.
        let leak: Vec<_> = (0..20)
            .map(|i| sample(100 + 100 * i, 50_000 + 1000 * i as u64))
            .collect();
        let g = growth(&leak, |s| s.service, 1024.0);
        assert!(!g.flat);
        assert!((g.slope_kib_per_1000 - 10_000.0).abs() < 1e-6);
        assert!((g.fitted_growth_kib - 19_000.0).abs() < 1e-6);
    }
}
