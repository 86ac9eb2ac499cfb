//! The normal soak, step by step: [`Setup`] (workload, private service), then
//! [`Soak`] runs the cycles (inputs, answer, memory sample) and turns what it counted
//! into the [`SoakReport`].

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use riskplan_client::{ClientError, CloudInfo, PlannerClient};
use riskplan_service::cycle::PlannerConfig;
use riskplan_types::scenario::{Scenario, paper_case};
use riskplan_types::services::config_with_prefix;
use riskplan_types::stream::{StreamHeader, TrajectorySummary};
use riskplan_types::wire::{PlanStatus, PlannerStatus, Trajectory, VehicleState};

use super::memory::{MemorySample, growth, read_rss};
use super::report::{CloudAccounting, Percentiles, SoakReport, Unanswered, failures, load_average};
use super::workload::{Workload, make_workload, soak_config};
use super::{Args, CYCLE_DT};
use crate::harness::sim::{Driver, ego_array};
use crate::harness::spawn::{SpawnedService, service_binary, unique};
use crate::harness::stats::LogHistogram;

/// The private service and this process as its client.
pub(super) struct Connection {
    // Field order = drop order: the client goes before its service.
    pub(super) client: PlannerClient,
    pub(super) spawned: SpawnedService,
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

/// What both soaks start from: the case, its clouds, the configuration and the
/// private service (up, Ctrl-C caught).
pub(super) struct Setup {
    pub(super) scenario: Scenario,
    pub(super) config: PlannerConfig,
    pub(super) workload: Workload,
    pub(super) conn: Connection,
    pub(super) service_pid: u32,
}

impl Setup {
    pub(super) fn new(args: &Args) -> Result<Self> {
        args.validate()?;
        let scenario = paper_case(args.case)
            .with_context(|| format!("--case {}: there are paper cases 1, 2 and 3", args.case))?;
        let header = StreamHeader::from_scenario(&scenario, 1.0 / CYCLE_DT, true, "riskplan soak")?;
        let config = soak_config(&header, &scenario, args)?;
        let workload = make_workload(&scenario, &header, args)?;
        let conn = connect(config.clone(), args)?;
        let service_pid = conn
            .spawned
            .pid()
            .context("the service has no process id")?;
        if !args.quiet {
            eprintln!(
                "soak: service {} (pid {service_pid}), paper case {}, {} clouds of ~{} points, \
                 a new one every {} cycles, N = {}",
                conn.spawned.instance,
                args.case,
                args.clouds,
                workload.points(),
                args.cloud_every,
                config.horizon.intervals
            );
        }
        // Ctrl-C ends the run with a (partial) report instead of killing the process.
        conn.client
            .catch_termination_signals()
            .context("interrupted before the soak started")?;
        Ok(Self {
            scenario,
            config,
            workload,
            conn,
            service_pid,
        })
    }
}

pub(super) fn progress_bar(len: u64, hidden: bool) -> ProgressBar {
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

/// Counters of the service that explain inputs without an answer.
fn explained(s: &PlannerStatus) -> u64 {
    s.superseded_states + s.dropped_states
}

/// What the answers showed so far.
#[derive(Default)]
struct Tally {
    latency: LogHistogram,
    service_cycle: LogHistogram,
    statuses: [u64; PlanStatus::ALL.len()],
    unknown_status: BTreeMap<u32, u64>,
    unanswered: Unanswered,
    answered: u64,
    unusable: u64,
    published_clouds: u64,
}

impl Tally {
    /// Statuses by name (unknown codes as `code N`), zero counts left out.
    fn status_map(&self) -> BTreeMap<String, u64> {
        let mut m: BTreeMap<String, u64> = PlanStatus::ALL
            .iter()
            .zip(self.statuses)
            .filter(|(_, n)| *n > 0)
            .map(|(s, n)| (format!("{s:?}"), n))
            .collect();
        for (code, n) in &self.unknown_status {
            m.insert(format!("code {code}"), *n);
        }
        m
    }
}

/// Whether the loop goes on after a cycle.
#[derive(PartialEq)]
enum Step {
    Next,
    Stop,
}

/// The normal soak while it runs.
struct Soak<'a> {
    args: &'a Args,
    setup: Setup,
    warmup: usize,
    period: usize,
    timeout: Duration,
    started_unix_s: u64,
    load_start: [f64; 3],
    first_status: Option<PlannerStatus>,
    warm_status: Option<PlannerStatus>,
    /// [`explained`] of the newest status seen: a timeout is explained if it grew.
    explained_seen: u64,
    driver: Driver,
    tally: Tally,
    samples: Vec<MemorySample>,
    pb: ProgressBar,
    loop_start: Instant,
    measured_start: Instant,
    cycles_done: usize,
    interrupted: bool,
}

/// Runs the soak as `args` says and returns its report (failures listed in it).
pub(super) fn run_soak(args: &Args) -> Result<SoakReport> {
    let mut soak = Soak::start(args, Setup::new(args)?);
    for c in 0..args.cycles {
        if soak.cycle(c)? == Step::Stop {
            break;
        }
    }
    Ok(soak.finish())
}

impl<'a> Soak<'a> {
    fn start(args: &'a Args, mut setup: Setup) -> Self {
        let warmup = args.warmup_cycles();
        let period = args.sample_period();
        let first_status = setup.conn.client.status().ok().flatten();
        let driver = Driver::new(&setup.scenario.vehicle, 0.0, ego_array(&setup.scenario.ego));
        let now = Instant::now();
        Self {
            args,
            warmup,
            period,
            timeout: Duration::from_secs_f64(args.timeout),
            started_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs()),
            load_start: load_average(),
            first_status,
            warm_status: None,
            explained_seen: first_status.as_ref().map_or(0, explained),
            driver,
            tally: Tally::default(),
            samples: Vec::with_capacity((args.cycles - warmup) / period + 2),
            pb: progress_bar(args.cycles as u64, args.quiet),
            loop_start: now,
            measured_start: now,
            cycles_done: 0,
            interrupted: false,
            setup,
        }
    }

    /// Cycle `c`: its cloud (if due), its state, the answer, the bookkeeping.
    fn cycle(&mut self, c: usize) -> Result<Step> {
        let args = self.args;
        if c.is_multiple_of(args.episode_frames) {
            let s = &self.setup.scenario;
            self.driver = Driver::new(&s.vehicle, 0.0, ego_array(&s.ego));
        }
        let seq = c as u64 + 1;
        let ts = 1_000_000_000 + c as u64 * (CYCLE_DT * 1e9) as u64;
        if c.is_multiple_of(args.cloud_every) {
            self.publish_cloud(c / args.cloud_every, ts)?;
        }
        let state = VehicleState::new(seq, ts, self.driver.state());
        let t0 = Instant::now();
        let client = &mut self.setup.conn.client;
        client.publish_state(&state).context("publishing a state")?;
        let answer = client.wait_answer(seq, self.timeout);
        let latency_ns = t0.elapsed().as_nanos() as u64;
        let t_k = (c % args.episode_frames) as f64 * CYCLE_DT;
        if self.take_answer(c, seq, answer, latency_ns, t_k)? == Step::Stop {
            return Ok(Step::Stop);
        }
        self.driver.advance_to(t_k + CYCLE_DT);
        if self.setup.conn.client.termination_requested() {
            self.interrupted = true;
        }
        self.after_cycle(c + 1)
    }

    /// Publishes cloud `j` of the ring, stamped `ts`.
    fn publish_cloud(&mut self, j: usize, ts: u64) -> Result<()> {
        let w = &self.setup.workload;
        let points = &w.clouds[j % w.clouds.len()];
        let a = &w.area;
        let info = CloudInfo {
            timestamp_ns: ts,
            x_min: a.x_min,
            x_max: a.x_max,
            y_min: a.y_min,
            y_max: a.y_max,
        };
        self.setup
            .conn
            .client
            .publish_points(points, info)
            .context("publishing a cloud")?;
        self.tally.published_clouds += 1;
        Ok(())
    }

    /// Counts the answer to state `seq` of cycle `c` (or why there was none); the ego
    /// follows it from episode time `t_k`.
    fn take_answer(
        &mut self,
        c: usize,
        seq: u64,
        answer: Result<Trajectory, ClientError>,
        latency_ns: u64,
        t_k: f64,
    ) -> Result<Step> {
        let t = &mut self.tally;
        match answer {
            Ok(a) => {
                t.answered += 1;
                match a.plan_status() {
                    Some(s) => t.statuses[s.code() as usize] += 1,
                    None => *t.unknown_status.entry(a.status).or_default() += 1,
                }
                if a.plan_status().is_none() || !a.is_finite() || a.nodes() < 2 {
                    t.unusable += 1;
                }
                if c >= self.warmup {
                    t.latency.add(latency_ns);
                    t.service_cycle.add(a.timing.cycle_ns);
                }
                let summary = TrajectorySummary::from_wire(&a, latency_ns);
                self.driver.follow(t_k, &summary);
            }
            Err(ClientError::Timeout { .. }) => {
                let now = self.setup.conn.client.status().ok().flatten();
                let e = now.as_ref().map_or(self.explained_seen, explained);
                if e > self.explained_seen {
                    t.unanswered.superseded_or_dropped += 1;
                } else {
                    t.unanswered.without_reason += 1;
                }
                self.explained_seen = e;
                let timeout = self.timeout;
                self.pb
                    .suspend(|| eprintln!("state {seq}: no answer within {timeout:?}"));
            }
            Err(ClientError::ServiceRestarted { .. }) => t.unanswered.restart += 1,
            Err(ClientError::Interrupted) => {
                // Ctrl-C: stop here and report what was measured.
                self.interrupted = true;
                return Ok(Step::Stop);
            }
            Err(e) => {
                return Err(e).with_context(|| {
                    format!(
                        "waiting for the answer to state {seq}\n{}",
                        self.setup.conn.spawned.log_tail()
                    )
                });
            }
        }
        Ok(Step::Next)
    }

    /// After `done` cycles: the warm-up's end, a memory sample when due, the stop rules.
    fn after_cycle(&mut self, done: usize) -> Result<Step> {
        let args = self.args;
        self.cycles_done = done;
        let out_of_time = args.max_seconds.is_some_and(|s| {
            done >= self.warmup + 2 && self.loop_start.elapsed().as_secs_f64() >= s
        });
        if done == self.warmup {
            self.warm_status = self.setup.conn.client.status().ok().flatten();
            self.measured_start = Instant::now();
        }
        let last = done == args.cycles || out_of_time || self.interrupted;
        if done >= self.warmup && ((done - self.warmup).is_multiple_of(self.period) || last) {
            self.sample_memory(done)?;
        }
        self.pb.inc(1);
        if out_of_time {
            self.pb
                .suspend(|| eprintln!("--max-seconds reached after {done} cycles"));
            return Ok(Step::Stop);
        }
        if self.interrupted {
            self.pb
                .suspend(|| eprintln!("interrupted by a signal after {done} cycles"));
            return Ok(Step::Stop);
        }
        Ok(Step::Next)
    }

    fn sample_memory(&mut self, done: usize) -> Result<()> {
        let sample = MemorySample {
            cycle: done,
            elapsed_s: self.loop_start.elapsed().as_secs_f64(),
            service: read_rss(self.setup.service_pid).context("reading the service's memory")?,
            client: read_rss(std::process::id()).unwrap_or_default(),
        };
        self.pb
            .set_message(format!("service RSS {} KiB", sample.service.vm_rss_kib));
        // Without a bar (not a TTY), a progress line every 10 samples.
        let every = self.period * 10;
        if !self.args.quiet && self.pb.is_hidden() && (done - self.warmup).is_multiple_of(every) {
            eprintln!(
                "  {done}/{} cycles, {:.0} s, service RSS {} KiB, client RSS {} KiB",
                self.args.cycles,
                sample.elapsed_s,
                sample.service.vm_rss_kib,
                sample.client.vm_rss_kib
            );
        }
        self.samples.push(sample);
        Ok(())
    }

    /// The service's counters at the end, and the report.
    fn finish(mut self) -> SoakReport {
        self.pb.finish_and_clear();
        let wall_s = self.loop_start.elapsed().as_secs_f64();
        let measured_s = self.measured_start.elapsed().as_secs_f64();
        // The status published right after the last trajectory may still be on its way.
        let want = self.first_status.map_or(0, |s| s.cycles_served) + self.tally.answered;
        let client = &mut self.setup.conn.client;
        let last_status = client
            .wait_status(Duration::from_secs(2), |s| s.cycles_served >= want)
            .ok()
            .or_else(|| client.status().ok().flatten());
        let diff = |f: fn(&PlannerStatus) -> u64, from: Option<PlannerStatus>| {
            last_status.map(|b| f(&b).saturating_sub(from.map_or(0, |a| f(&a))))
        };
        let first = self.first_status;
        let cloud_accounting = CloudAccounting {
            published: self.tally.published_clouds,
            received: diff(|s| s.clouds_received, first).unwrap_or(0),
            fits: diff(|s| s.fits, first).unwrap_or(0),
            superseded: diff(|s| s.superseded_clouds, first).unwrap_or(0),
            dropped: diff(|s| s.dropped_clouds, first).unwrap_or(0),
            in_flight: last_status
                .map_or(0, |s| s.clouds_received.saturating_sub(s.clouds_finished)),
        };
        let args = self.args;
        let config = &self.setup.config;
        let max = args.max_growth_kib;
        let mut report = SoakReport {
            case: args.case,
            mode: if args.in_process {
                "in-process"
            } else {
                "spawn"
            },
            cycles: self.cycles_done,
            cycles_requested: args.cycles,
            warmup: self.warmup,
            points_per_cloud: self.setup.workload.points(),
            clouds: args.clouds,
            cloud_every: args.cloud_every,
            intervals: config.horizon.intervals,
            budget_ms: config.cycle.budget_ms,
            warm_iterations: config.sqp.warm_max_iterations,
            started_unix_s: self.started_unix_s,
            load_start: self.load_start,
            load_end: load_average(),
            wall_s,
            cycles_per_s: self.cycles_done.saturating_sub(self.warmup) as f64
                / measured_s.max(1e-9),
            answered: self.tally.answered,
            unanswered: self.tally.unanswered,
            unusable: self.tally.unusable,
            statuses: self.tally.status_map(),
            deadline_misses: diff(|s| s.deadline_misses, first),
            deadline_misses_measured: diff(|s| s.deadline_misses, self.warm_status),
            latency: self
                .tally
                .latency
                .summary()
                .map(|s| Percentiles::from_ns(&s)),
            service_cycle: self
                .tally
                .service_cycle
                .summary()
                .map(|s| Percentiles::from_ns(&s)),
            cloud_accounting,
            max_growth_kib: max,
            service_pid: self.setup.service_pid,
            client_pid: std::process::id(),
            service_memory: growth(&self.samples, |s| s.service, max),
            client_memory: growth(&self.samples, |s| s.client, max),
            memory_samples: self.samples,
            interrupted: self.interrupted,
            failures: Vec::new(),
        };
        report.failures = failures(&report);
        report
    }
}
