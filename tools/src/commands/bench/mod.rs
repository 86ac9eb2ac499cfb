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

mod args;
pub mod ego;
mod measure;
mod peer;
mod pinning;
mod reference;
mod report;
pub mod workload;

pub use riskplan_service::daemon::echo;

use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use riskplan_service::cycle::PlannerConfig;
use riskplan_types::cloud::PointSettings;
use riskplan_types::scenario::{Scenario, paper_case};
use riskplan_types::services::{self, config_with_prefix};
use riskplan_types::stream::StreamHeader;

pub use self::args::{Args, BenchOptions};
use self::measure::{BenchReport, RunResult, bench_config, measure, spacing_for};
use self::peer::Peer;
use self::pinning::pin;
use self::workload::Workload;
#[cfg(doc)]
use crate::harness::spawn::SpawnedService;
use crate::harness::spawn::service_binary;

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
    riskplan_service::sys::set_realtime(opts.realtime).context("--realtime")?;
    let bench = Bench {
        opts,
        scenario: &scenario,
        header: &header,
        bin: &bin,
    };
    let config = bench_config(&header, &scenario, opts, MAIN_INTERVALS)?;
    let mut peer = Peer::start(config.clone(), opts, &bin)?;
    bench.log(format!(
        "service {} up (pid {:?}), echo peer: {:?}",
        peer.spawned.instance,
        peer.spawned.pid(),
        peer.echo
    ));
    let main_w = bench.workload(PointSettings::default().spacing, MAIN_INTERVALS, None)?;
    bench.log(format!(
        "main run: N = {MAIN_INTERVALS}, {} points, {} cycles, {:?}-loop ego",
        main_w.points, opts.cycles, opts.ego
    ));
    let cpu_latency_in_force_us = riskplan_service::sys::cpu_latency::current_us();
    let main = measure(
        &mut peer,
        &config,
        &scenario,
        &main_w,
        opts.cycles,
        opts,
        opts.reference,
    )?;
    let (mut points_sweep, mut intervals_sweep) = (Vec::new(), Vec::new());
    if opts.sweep {
        points_sweep = bench.points_sweep(&mut peer, &config)?;
        // The intervals sweep starts a service per N: the main one goes first.
        drop(peer);
        intervals_sweep = bench.intervals_sweep()?;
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

/// What every workload of a run shares.
struct Bench<'a> {
    opts: &'a BenchOptions,
    scenario: &'a Scenario,
    header: &'a StreamHeader,
    bin: &'a std::path::Path,
}

impl Bench<'_> {
    fn log(&self, s: String) {
        if self.opts.verbose {
            eprintln!("{s}");
        }
    }

    /// The clouds of a workload with point `spacing`, labelled by N (and `points`).
    fn workload(&self, spacing: f64, n: usize, points: Option<usize>) -> Result<Workload> {
        let label = match points {
            Some(p) => format!("N={n} ~{p} points"),
            None => format!("N={n} paper cloud"),
        };
        Workload::new(self.scenario, self.header, spacing, self.opts.wobble, label)
    }

    /// The sweep over cloud sizes, on the main run's service.
    fn points_sweep(&self, peer: &mut Peer, config: &PlannerConfig) -> Result<Vec<RunResult>> {
        let mut runs = Vec::new();
        for &n in &self.opts.points {
            let spacing = spacing_for(&self.scenario.area, n);
            let w = self.workload(spacing, MAIN_INTERVALS, Some(n))?;
            self.log(format!("sweep: {} ({} points)", w.label, w.points));
            let cycles = self.opts.sweep_cycles;
            runs.push(measure(
                peer,
                config,
                self.scenario,
                &w,
                cycles,
                self.opts,
                false,
            )?);
        }
        Ok(runs)
    }

    /// The sweep over shooting intervals, a service of its own for each N.
    fn intervals_sweep(&self) -> Result<Vec<RunResult>> {
        let mut runs = Vec::new();
        for &n in &self.opts.intervals {
            let c = bench_config(self.header, self.scenario, self.opts, n)?;
            let mut p = Peer::start(c.clone(), self.opts, self.bin)?;
            let w = self.workload(PointSettings::default().spacing, n, None)?;
            self.log(format!("sweep: {}", w.label));
            let cycles = self.opts.sweep_cycles;
            runs.push(measure(
                &mut p,
                &c,
                self.scenario,
                &w,
                cycles,
                self.opts,
                false,
            )?);
        }
        Ok(runs)
    }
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
    let opts = BenchOptions::from_args(&args);
    let started = Instant::now();
    let report = run_bench(&opts)?;
    print!("{}", report::full_report(&opts, &report));
    println!("\nwall time {:.1} s", started.elapsed().as_secs_f64());
    if let Some(path) = &args.json {
        let text = serde_json::to_string(&report).context("encoding the samples")?;
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
        println!("samples: {}", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests;
