//! `riskplan replay`: publishes a stream's frames through the client to a planning
//! service (a running one, or a private one started with `--spawn`), waits for each
//! answer and reports status, J1/J2, SQP iterations and latency per frame, then a
//! table of latency percentiles, deadline misses, statuses and the minimum
//! clearance to the objects; optionally a recording (`.rpr`) and figures.
//!
//! Per frame: the cloud is published, the replay waits until the service has fitted
//! it (the service fits in the background and plans each state on the newest map
//! ready, so without the wait a state could be planned on the previous frame's map),
//! then the ego state is published (sequence numbers and timestamps from the stream's
//! clock: `timestamp = base + t`); the latency is measured from publishing the state to
//! receiving the trajectory that answers it, the frame latency from publishing the
//! cloud (fit included). Before the first frame the scenario's reference line is sent
//! (or the service's cleared); a line longer than the wire carries goes as windows
//! from the ego forward, the next one before the frame whose ego has driven
//! `--resend-line-at` of the current one, see `line.rs`.
//! In closed loop the ego between two frames follows the received plan (see
//! [`crate::harness::sim`]); the replay is then a simulation of the planner driving.
//!
//! [`replay`] is the library entry point (used by `demo`).

pub mod figures;
mod line;
pub mod report;

use std::fs::File;
use std::io::{BufReader, BufWriter, IsTerminal};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use riskplan_client::{ClientError, CloudInfo, PlannerClient};
use riskplan_service::cycle::PlannerConfig;
use riskplan_service::sqp::Objective;
use riskplan_types::scenario::Scenario;
use riskplan_types::services::config_with_prefix;
use riskplan_types::stream::{
    Answer, Frame, RecordingHeader, RecordingWriter, StreamHeader, StreamReader, TrajectorySummary,
};
use riskplan_types::wire::{PlannerStatus, VehicleState};

use crate::harness::sim::{DrivenSample, Driver, clearance, ego_array, objects_at, plan_clearance};
use crate::harness::spawn::{SpawnedService, service_binary, service_config};
pub use report::{FrameResult, ReplayReport};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The stream file (`.rps`, from `riskplan stream`).
    #[arg(value_name = "S.rps")]
    pub stream: PathBuf,
    #[command(flatten)]
    pub options: ReplayOptions,
    /// Also export the replay (stream, answers, driven path) as MCAP for Foxglove.
    #[arg(long, value_name = "OUT.mcap")]
    pub mcap: Option<PathBuf>,
}

/// How to replay (shared with `demo`).
#[derive(Debug, Clone, clap::Args)]
pub struct ReplayOptions {
    /// Planner instance (`riskplan/<instance>/...`); with --spawn default a unique name,
    /// else `default`.
    #[arg(long)]
    pub instance: Option<String>,
    /// iceoryx2 file prefix of a running service (its --iceoryx-prefix).
    #[arg(long)]
    pub iceoryx_prefix: Option<String>,
    /// iceoryx2 root directory of a running service (its --iceoryx-root).
    #[arg(long)]
    pub iceoryx_root: Option<String>,
    /// Start a private riskplan-service (next to this executable) with its own instance
    /// and iceoryx2 prefix, configured from the stream, and stop it at the end.
    #[arg(long)]
    pub spawn: bool,
    /// Run a private planner in a thread of this process instead (the same daemon over
    /// the same iceoryx2 path; no riskplan-service binary needed).
    #[arg(long, conflicts_with_all = ["spawn", "service_bin"])]
    pub in_process: bool,
    /// The riskplan-service binary for --spawn (default: next to this executable).
    #[arg(long, value_name = "PATH")]
    pub service_bin: Option<PathBuf>,
    /// Cycle budget (ms) of the spawned service (default: the service's default).
    #[arg(long, value_name = "MS")]
    pub budget_ms: Option<f64>,
    /// OCP2's objective in the spawned service (its `[sqp] objective`): `drive`
    /// (progress to the ego's `v_ref`; the service's default) or `paper` (the paper's
    /// J2 = integral delta_s^2). Default: the stream's (`stream --objective`), else
    /// the service's default. A running service's objective is its config's.
    #[arg(long, value_name = "drive|paper")]
    pub objective: Option<Objective>,
    /// Publish the frames at the stream's rate (wall clock).
    #[arg(long, conflicts_with = "as_fast_as_possible")]
    pub realtime: bool,
    /// Publish each frame as soon as the previous one is answered (the default).
    #[arg(long)]
    pub as_fast_as_possible: bool,
    /// Drive the ego with the planner's answers also for an open-loop stream (a
    /// closed-loop stream is always replayed in closed loop).
    #[arg(long)]
    pub closed_loop: bool,
    /// Write the planner's answers to this recording file (`.rpr`).
    #[arg(long, value_name = "R.rpr")]
    pub record: Option<PathBuf>,
    /// Write the figures (driven path over the map, states over time, latency) here.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// How long to wait for each answer (s).
    #[arg(long, default_value_t = 30.0)]
    pub timeout: f64,
    /// No line per frame (the summary table only).
    #[arg(long)]
    pub quiet: bool,
    /// A reference line longer than the wire carries (256 points) goes as windows from
    /// the ego forward: the next one when the ego has driven this fraction (0-1] of
    /// the current window's length (each new line makes the planner's next solve cold).
    #[arg(long, value_name = "FRACTION", default_value_t = line::DEFAULT_RESEND_AT)]
    pub resend_line_at: f64,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        Self {
            instance: None,
            iceoryx_prefix: None,
            iceoryx_root: None,
            spawn: false,
            in_process: false,
            service_bin: None,
            budget_ms: None,
            objective: None,
            realtime: false,
            as_fast_as_possible: false,
            closed_loop: false,
            record: None,
            out: None,
            timeout: 30.0,
            quiet: false,
            resend_line_at: line::DEFAULT_RESEND_AT,
        }
    }
}

impl ReplayOptions {
    /// True when the replay runs its own planner (`--spawn` or `--in-process`).
    pub fn private(&self) -> bool {
        self.spawn || self.in_process
    }

    fn validate(&self) -> Result<()> {
        if !(self.timeout.is_finite() && self.timeout > 0.0) {
            bail!("--timeout must be > 0 s, got {}", self.timeout);
        }
        if !(self.resend_line_at > 0.0 && self.resend_line_at <= 1.0) {
            bail!(
                "--resend-line-at is a fraction of the window in (0, 1], got {}",
                self.resend_line_at
            );
        }
        if let Some(b) = self.budget_ms
            && !(b.is_finite() && b > 0.0)
        {
            bail!("--budget-ms must be > 0, got {b}");
        }
        if self.objective.is_some() && !self.private() {
            bail!(
                "--objective sets the private service's `[sqp] objective`: use it with --spawn or --in-process (a running service plans with its config's objective)"
            );
        }
        if self.budget_ms.is_some() && !self.private() {
            bail!(
                "--budget-ms sets the private service's budget: use it with --spawn or --in-process"
            );
        }
        Ok(())
    }
}

pub fn run(args: Args) -> Result<()> {
    if let Some(path) = &args.mcap {
        // before the replay, which may run long: can the export be written?
        File::create(path).with_context(|| format!("creating {}", path.display()))?;
    }
    let report = replay(&args.stream, &args.options).inspect_err(|_| {
        if let Some(path) = &args.mcap {
            let _ = std::fs::remove_file(path);
        }
    })?;
    print!("{}", report::summary_table(&report));
    if let Some(dir) = &args.options.out {
        let f = figures::write_figures(&report, dir)?;
        println!(
            "figures: {}, {}, {}",
            f.map.display(),
            f.time.display(),
            f.latency.display()
        );
    }
    if let Some(r) = &args.options.record {
        println!("recording: {}", r.display());
    }
    if let Some(path) = &args.mcap {
        let counts = crate::export::sources::export_replay(
            &args.stream,
            &report,
            path,
            crate::export::DEFAULT_GRID_CELL,
        )?;
        super::export::print_counts(path, &counts);
    }
    Ok(())
}

/// The objective the stream's header asks for, if any.
fn stream_objective(header: &StreamHeader) -> Result<Option<Objective>> {
    header
        .objective
        .as_deref()
        .map(|o| {
            o.parse::<Objective>()
                .map_err(|e| anyhow::anyhow!("the stream's objective: {e}"))
        })
        .transpose()
}

/// Where the replay talks to: the client, and the spawned service if any.
struct Connection {
    // Field order = drop order: the client goes before its service.
    client: PlannerClient,
    spawned: Option<SpawnedService>,
    instance: String,
    status: Option<PlannerStatus>,
    fit: riskplan_service::risk_map::FitSettings,
}

fn connect(header: &StreamHeader, scenario: &Scenario, opts: &ReplayOptions) -> Result<Connection> {
    if opts.private() {
        let bin = match opts.in_process {
            true => None,
            false => Some(service_binary(opts.service_bin.as_deref())?),
        };
        let mut config = service_config(header, scenario, opts.budget_ms)?;
        if let Some(o) = opts.objective.or(stream_objective(header)?) {
            config.sqp.objective = o;
        }
        let mut spawned = SpawnedService::prepare(config, opts.instance.as_deref())?;
        let iox = config_with_prefix(&spawned.prefix, Some(&spawned.root_str()))?;
        let mut client = PlannerClient::connect_with_config(&spawned.instance, &iox)
            .context("connecting to the spawned service's namespace")?;
        match &bin {
            Some(bin) => spawned.start(bin)?,
            None => spawned.start_in_process()?,
        }
        let status = spawned.wait_ready(&mut client)?;
        return Ok(Connection {
            client,
            instance: spawned.instance.clone(),
            fit: spawned.config.fit.clone(),
            spawned: Some(spawned),
            status: Some(status),
        });
    }
    let instance = opts.instance.clone().unwrap_or_else(|| "default".into());
    let mut client = match (&opts.iceoryx_prefix, &opts.iceoryx_root) {
        (None, None) => PlannerClient::connect(&instance),
        (p, r) => {
            let prefix = p.as_deref().unwrap_or("iox2_");
            PlannerClient::connect_with_config(
                &instance,
                &config_with_prefix(prefix, r.as_deref())?,
            )
        }
    }
    .with_context(|| format!("connecting to instance `{instance}`"))?;
    if !client.is_service_running() {
        bail!(
            "no riskplan-service is running for instance `{instance}`: start one \
             (`riskplan-service --instance {instance}`) or replay with --spawn"
        );
    }
    let status = client.wait_status(Duration::from_secs(5), |_| true).ok();
    if let Some(s) = &status {
        warn_incompatible(header, scenario, s);
    }
    Ok(Connection {
        client,
        spawned: None,
        instance,
        status,
        fit: PlannerConfig::default().fit,
    })
}

/// Warns when a running service's configuration does not fit the stream.
fn warn_incompatible(header: &StreamHeader, scenario: &Scenario, s: &PlannerStatus) {
    let c = &s.config;
    let n = (c.num_classes as usize).min(16);
    if c.num_classes <= 16 {
        for class in &header.risk_table {
            if !c.class_ids[..n].contains(&class.id) {
                eprintln!(
                    "warning: the service's risk table lacks class {} ({}) of the stream",
                    class.id, class.name
                );
            }
        }
    }
    if let Some(o) = &header.objective {
        eprintln!(
            "note: the stream asks for objective `{o}`; a running service plans with its \
             config's `[sqp] objective` (replay with --spawn to use the stream's)"
        );
    }
    if (f64::from(c.wheelbase) - scenario.vehicle.wheelbase).abs() > 1e-3 {
        eprintln!(
            "warning: the service plans for wheelbase {} m, the stream's vehicle has {} m",
            c.wheelbase, scenario.vehicle.wheelbase
        );
    }
}

fn progress_bar(len: u64, hidden: bool) -> ProgressBar {
    if hidden || len < 20 || !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new(len);
    if let Ok(style) =
        ProgressStyle::with_template("{elapsed_precise} [{wide_bar}] frame {pos}/{len} {per_sec}")
    {
        pb.set_style(style.progress_chars("=> "));
    }
    pb
}

/// Decodes the whole stream once (strictly, so a damaged file is refused before
/// anything is published or started); returns the number of frames.
fn count_frames(stream: &Path) -> Result<u64> {
    let file = File::open(stream).with_context(|| format!("opening {}", stream.display()))?;
    let mut reader = StreamReader::new(BufReader::new(file)).map_err(|e| e.in_file(stream))?;
    reader.header().scenario().map_err(|e| e.in_file(stream))?;
    let mut n = 0;
    while reader
        .next_frame()
        .map_err(|e| e.in_file(stream))?
        .is_some()
    {
        n += 1;
    }
    if n == 0 {
        bail!("{}: the stream has no frames", stream.display());
    }
    Ok(n)
}

/// The planner's counters before the replay's first cycle.
struct Baseline {
    boot_id: u64,
    cycles: u64,
    misses: u64,
    budget_ms: f64,
}

impl Baseline {
    /// From a status that already counts `own_cycles` of the replay's cycles, with
    /// `own_misses` deadline misses among them.
    fn of(s: &PlannerStatus, own_cycles: u64, own_misses: u64) -> Self {
        Self {
            boot_id: s.boot_id,
            cycles: s.cycles_served.saturating_sub(own_cycles),
            misses: s.deadline_misses.saturating_sub(own_misses),
            budget_ms: s.config.cycle_budget_ns as f64 * 1e-6,
        }
    }
}

/// Stream clock -> the wire's nanosecond timestamps.
struct Clock {
    base_ns: u64,
    base_seq: u64,
}

impl Clock {
    /// A fresh (spawned) planner gets sequence numbers from 1 and timestamps from
    /// 1 s, so its recordings are reproducible; a running one gets them from the wall
    /// clock (microseconds and nanoseconds since 1970), newer than any earlier replay's.
    fn new(fresh: bool) -> Self {
        if fresh {
            return Self {
                base_seq: 0,
                base_ns: 1_000_000_000,
            };
        }
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        Self {
            base_seq: now / 1000,
            base_ns: now,
        }
    }

    fn ns(&self, t: f64) -> u64 {
        self.base_ns
            .saturating_add((t.max(0.0) * 1e9).round() as u64)
    }
}

/// Replays `stream` as `opts` says and returns what it measured. Prints one line
/// per frame unless `opts.quiet`. The spawned service (if any) is stopped before
/// returning. A replay that fails mid-way still ends its recording (`--record`) with
/// the answers so far, so the file reads as a whole one, and says so.
pub fn replay(stream: &Path, opts: &ReplayOptions) -> Result<ReplayReport> {
    opts.validate()?;
    let count = count_frames(stream)?;
    let file = File::open(stream).with_context(|| format!("opening {}", stream.display()))?;
    let mut reader = StreamReader::new(BufReader::new(file)).map_err(|e| e.in_file(stream))?;
    let header = reader.header().clone();
    let scenario = header.scenario().map_err(|e| e.in_file(stream))?;
    let closed_loop = header.closed_loop || opts.closed_loop;
    let mut conn = connect(&header, &scenario, opts)?;
    let mut feed = line::LineFeed::start(
        &mut conn.client,
        &scenario,
        opts.resend_line_at,
        opts.timeout,
    )?;
    let pb = progress_bar(count, opts.quiet);
    let mut run = Run {
        recorder: open_recorder(&header, &conn.instance, closed_loop, opts)?,
        pb,
        clock: Clock::new(conn.spawned.is_some()),
        closed_loop,
        start_status: conn.status.map(|s| Baseline::of(&s, 0, 0)),
        driver: None,
        frames: Vec::new(),
        driven_open: Vec::new(),
        last_frame: None,
    };
    if !opts.quiet {
        run.pb.suspend(|| println!("{}", report::frame_header()));
    }
    let wall = Instant::now();
    let frames_result = run.frames(&mut reader, stream, &scenario, &mut conn, &mut feed, opts);
    run.pb.finish_and_clear();
    let finished = run.recorder.take().map(finish_recording).transpose();
    if let Err(e) = frames_result {
        if let Some(path) = &opts.record {
            let answered = run.frames.iter().filter(|f| f.answer.is_some()).count();
            match finished {
                Ok(_) => eprintln!(
                    "note: the replay stopped after {} frames: the recording {} holds the \
                     {answered} answers before the error",
                    run.frames.len(),
                    path.display()
                ),
                Err(f) => eprintln!(
                    "note: the recording {} could not be finished: {f:#}",
                    path.display()
                ),
            }
        }
        return Err(e);
    }
    finished?;
    let wall_time = wall.elapsed().as_secs_f64();
    let Run {
        start_status,
        driver,
        frames,
        driven_open,
        last_frame,
        ..
    } = run;
    let answered = frames.iter().filter(|f| f.answer.is_some()).count() as u64;
    let service_deadline_misses = start_status
        .as_ref()
        .and_then(|s0| misses_since(&mut conn.client, s0, answered));
    let reference_lines_counted = conn.client.status()?.map(|st| feed.counted(&st));
    let driven = match &driver {
        Some(d) => d.samples(),
        None => driven_open,
    };
    let (min_clearance, min_clearance_time) = driven_clearance(&scenario, &driven);
    let budget_ms = start_status.as_ref().map(|s| s.budget_ms);
    let report = ReplayReport {
        scenario,
        header,
        closed_loop,
        realtime: opts.realtime,
        instance: conn.instance.clone(),
        frames,
        driven,
        min_clearance,
        min_clearance_time,
        last_frame,
        fit_settings: conn.fit.clone(),
        budget_ms,
        service_deadline_misses,
        wall_time,
        reference_line_points: feed.first_points() as u32,
        reference_line_length: feed.line_points(),
        reference_lines: feed.sent,
        reference_lines_counted,
    };
    drop(conn);
    Ok(report)
}

/// A replay's frame loop and what it gathered (kept when a frame fails).
struct Run {
    /// The recording of `--record`.
    recorder: Option<RecordingWriter<BufWriter<File>>>,
    pb: ProgressBar,
    clock: Clock,
    closed_loop: bool,
    /// The planner's counters before the replay's first cycle.
    start_status: Option<Baseline>,
    /// The simulated ego (closed loop).
    driver: Option<Driver>,
    frames: Vec<FrameResult>,
    /// The stream's ego states and the first controls planned for them (open loop).
    driven_open: Vec<DrivenSample>,
    last_frame: Option<Frame>,
}

impl Run {
    /// Replays the stream's frames (the reference line's next window before each
    /// frame's state when due), recording the answers; stops at the first error.
    fn frames(
        &mut self,
        reader: &mut StreamReader<BufReader<File>>,
        stream: &Path,
        scenario: &Scenario,
        conn: &mut Connection,
        feed: &mut line::LineFeed,
        opts: &ReplayOptions,
    ) -> Result<()> {
        let wall = Instant::now();
        let mut t_first = None;
        let mut k = 0usize;
        while let Some(frame) = reader.next_frame().map_err(|e| e.in_file(stream))? {
            let t0 = *t_first.get_or_insert(frame.time);
            if opts.realtime {
                let due = Duration::from_secs_f64((frame.time - t0).max(0.0));
                if let Some(wait) = due.checked_sub(wall.elapsed()) {
                    std::thread::sleep(wait);
                }
            }
            let state = frame_state(&frame, k, self.closed_loop, scenario, &mut self.driver)?;
            feed.update(&mut conn.client, k, glam::DVec2::new(state[0], state[1]))?;
            let fr = replay_frame(conn, &self.clock, scenario, &frame, k, state, opts)?;
            if let Some(a) = &fr.answer {
                if self.start_status.is_none() {
                    self.start_status = first_baseline(&mut conn.client, a);
                }
                if let Some(d) = self.driver.as_mut() {
                    d.follow(frame.time, a);
                }
                if let Some(rec) = self.recorder.as_mut() {
                    rec.write_answer(&Answer {
                        frame: k as u64,
                        summary: a.clone(),
                    })?;
                }
            }
            if !self.closed_loop {
                let control = fr
                    .answer
                    .as_ref()
                    .and_then(|a| a.control(0))
                    .unwrap_or([f64::NAN; 2]);
                self.driven_open.push(DrivenSample {
                    t: frame.time,
                    state,
                    control,
                });
            }
            if !opts.quiet {
                self.pb.suspend(|| println!("{}", report::frame_line(&fr)));
            }
            self.frames.push(fr);
            self.pb.inc(1);
            self.last_frame = Some(frame);
            k += 1;
        }
        Ok(())
    }
}

/// Writes the recording's end marker and flushes it.
fn finish_recording(rec: RecordingWriter<BufWriter<File>>) -> Result<()> {
    let mut w = rec.finish()?;
    std::io::Write::flush(&mut w).context("writing the recording")
}

/// The recording writer of `--record`, its header naming the replay's mode.
fn open_recorder(
    header: &StreamHeader,
    instance: &str,
    closed_loop: bool,
    opts: &ReplayOptions,
) -> Result<Option<RecordingWriter<BufWriter<File>>>> {
    let Some(path) = &opts.record else {
        return Ok(None);
    };
    let f = File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let h = RecordingHeader {
        scenario_name: header.scenario_name.clone(),
        stream_note: header.note.clone(),
        note: format!(
            "riskplan replay {}: instance {instance}, {}, {}",
            env!("CARGO_PKG_VERSION"),
            if closed_loop {
                "closed loop"
            } else {
                "open loop"
            },
            if opts.realtime {
                "real time"
            } else {
                "as fast as possible"
            }
        ),
    };
    Ok(Some(RecordingWriter::new(BufWriter::new(f), h)?))
}

/// The baseline of a running service, which publishes its status only after a cycle:
/// the status after the first answer `a`, less that cycle.
fn first_baseline(client: &mut PlannerClient, a: &TrajectorySummary) -> Option<Baseline> {
    client
        .wait_status(Duration::from_secs(1), |s| s.cycles_served > 0)
        .ok()
        .map(|s| {
            Baseline::of(
                &s,
                1,
                u64::from(a.timing.cycle_ns > s.config.cycle_budget_ns),
            )
        })
}

/// Deadline misses the service counted since `s0`, once its status counts the
/// replay's `answered` cycles (`None` if that status does not come).
fn misses_since(client: &mut PlannerClient, s0: &Baseline, answered: u64) -> Option<u64> {
    let want = s0.cycles + answered;
    client
        .wait_status(Duration::from_secs(2), |s| {
            s.boot_id == s0.boot_id && s.cycles_served >= want
        })
        .ok()
        .map(|b| b.deadline_misses.saturating_sub(s0.misses))
}

/// The ego state of frame `k`: the stream's (open loop), or the simulated one
/// (closed loop, started from frame 0's state).
fn frame_state(
    frame: &Frame,
    k: usize,
    closed_loop: bool,
    scenario: &Scenario,
    driver: &mut Option<Driver>,
) -> Result<[f64; 5]> {
    if !closed_loop {
        return match &frame.ego {
            Some(e) => Ok(ego_array(e)),
            None => bail!(
                "frame {k} of the open-loop stream has no ego state (replay it with --closed-loop)"
            ),
        };
    }
    match driver {
        Some(d) => {
            d.advance_to(frame.time);
            Ok(d.state())
        }
        None => {
            let x0 = frame
                .ego
                .as_ref()
                .map_or_else(|| ego_array(&scenario.ego), ego_array);
            *driver = Some(Driver::new(&scenario.vehicle, frame.time, x0));
            Ok(x0)
        }
    }
}

/// Publishes one frame (cloud, then state) and waits for its answer.
fn replay_frame(
    conn: &mut Connection,
    clock: &Clock,
    scenario: &Scenario,
    frame: &Frame,
    k: usize,
    state: [f64; 5],
    opts: &ReplayOptions,
) -> Result<FrameResult> {
    let a = &scenario.area;
    let ts = clock.ns(frame.time);
    let info = CloudInfo {
        timestamp_ns: ts,
        x_min: a.x_min,
        x_max: a.x_max,
        y_min: a.y_min,
        y_max: a.y_max,
    };
    let seq = clock.base_seq + k as u64 + 1;
    let cloud_sent = Instant::now();
    let cloud_seq = conn
        .client
        .publish_points(&frame.wire_points(), info)
        .with_context(|| format!("publishing the cloud of frame {k}"))?;
    // The service fits in the background and plans a state on the newest map ready:
    // a replay waits for the frame's map, so each state is planned on its own cloud.
    conn.client
        .wait_cloud_taken(cloud_seq, Duration::from_secs_f64(opts.timeout))
        .with_context(|| format!("waiting for the map of frame {k}"))?;
    // the scenario's desired speed (else its initial speed) in every frame: a
    // closed loop must not lower its own reference as it slows down
    let v_ref = scenario.ego.v_ref.unwrap_or(scenario.ego.v);
    let state_msg = VehicleState::new(seq, ts, state).with_v_ref(v_ref);
    let sent = Instant::now();
    conn.client
        .publish_state(&state_msg)
        .with_context(|| format!("publishing the state of frame {k}"))?;
    let answer = match conn
        .client
        .wait_answer(seq, Duration::from_secs_f64(opts.timeout))
    {
        Ok(t) => {
            let latency = sent.elapsed().as_nanos() as u64;
            Some((
                TrajectorySummary::from_wire(&t, latency),
                cloud_sent.elapsed(),
            ))
        }
        Err(ClientError::Timeout { .. } | ClientError::ServiceRestarted { .. }) => None,
        Err(e) => {
            let log = conn
                .spawned
                .as_ref()
                .map(|s| s.log_tail())
                .unwrap_or_default();
            return Err(anyhow::Error::new(e)
                .context(format!("waiting for the answer to frame {k}\n{log}")));
        }
    };
    if let Some(s) = conn.spawned.as_mut() {
        s.check_alive()?;
    }
    let objects = objects_at(scenario, frame.time);
    let plan_clear = answer.as_ref().map_or(f64::INFINITY, |(a, _)| {
        plan_clearance(scenario, frame.time, a)
    });
    Ok(FrameResult {
        frame: k,
        time: frame.time,
        state,
        frame_latency_ms: answer.as_ref().map(|(_, d)| d.as_secs_f64() * 1e3),
        answer: answer.map(|(a, _)| a),
        clearance: clearance(&objects, &scenario.vehicle, &state),
        plan_clearance: plan_clear,
    })
}

/// Smallest clearance along the driven samples (objects at each sample's time).
fn driven_clearance(scenario: &Scenario, driven: &[DrivenSample]) -> (f64, f64) {
    driven
        .iter()
        .map(|s| {
            (
                clearance(&objects_at(scenario, s.t), &scenario.vehicle, &s.state),
                s.t,
            )
        })
        .fold(
            (f64::INFINITY, 0.0),
            |best, x| if x.0 < best.0 { x } else { best },
        )
}
