//! What the bench measures: the samples of a full cycle over IPC and of an
//! in-process cycle, and the measurement of one workload (blocks of full cycles,
//! raw pings and in-process cycles taking turns).

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use riskplan_service::cycle::{Planner, PlannerConfig};
use riskplan_types::scenario::{Area, Scenario};
use riskplan_types::stream::{StreamHeader, TrajectorySummary};
use riskplan_types::wire::{
    CloudHeader, LabeledPoint, PlannerStatus, Trajectory, VehicleState, WIRE_VERSION,
};
use serde::Serialize;

use super::args::BenchOptions;
use super::args::EchoMode;
use super::ego::{Ego, EgoMode};
use super::peer::{FullSample, Peer};
use super::reference::{QualitySample, answer_clearance};
use super::workload::Workload;
use super::{FRAME_RATE, PING_TIMEOUT};
use crate::harness::spawn::service_config;
use crate::harness::stats::quantile;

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
    /// Every in-process plan against a converged solve of the same problem (empty
    /// without the reference, see [`super::reference`]).
    pub quality: Vec<QualitySample>,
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
pub(super) fn spacing_for(area: &Area, n: usize) -> f64 {
    (area.width() * area.height() / n as f64).sqrt()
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
    /// The converged reference's answer (`None`: no reference, see [`super::reference`]).
    reference: Option<Box<Trajectory>>,
    /// The scenario (true objects) and the workload's period, for the clearance.
    scenario: Scenario,
}

impl InProc {
    fn new(config: PlannerConfig, scenario: &Scenario, reference: bool) -> Result<Self> {
        let budget = Duration::from_nanos(config.budget_ns());
        Ok(Self {
            fit_in_background: config.cycle.fit_in_background,
            planner: Planner::new(config)?,
            out: Box::default(),
            budget,
            sequence: 0,
            timestamp_ns: 1_000_000_000,
            reference: reference.then(Box::default),
            scenario: scenario.clone(),
        })
    }

    /// One cycle on `points` from `ego`'s state at `frame`; `ego` follows the answer.
    fn cycle(
        &mut self,
        w: &Workload,
        points: &[LabeledPoint],
        ego: &mut Ego,
        frame: usize,
    ) -> (InProcSample, Option<QualitySample>) {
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
        let t_fit = Instant::now();
        let cloud = self.planner.on_cloud(&header, points);
        // The service fits beside the cycle: then only `plan` is on the state's path.
        let before = if self.fit_in_background {
            Duration::ZERO
        } else {
            t_fit.elapsed()
        };
        // the converged solve of the same problem first (it leaves the planner as is)
        if let Some(r) = self.reference.as_mut() {
            self.planner.plan_converged(&state, r);
        }
        let t0 = Instant::now();
        // As the daemon: 85 % of what is left of the budget (after an inline fit).
        let remaining = self.budget.saturating_sub(before).mul_f64(0.85);
        let r = self.planner.plan(&state, remaining, &mut self.out);
        let total_ns = (before + t0.elapsed()).as_nanos() as u64;
        ego.follow(x, &self.out);
        let quality = self.reference.as_ref().map(|rf| {
            let mut q = QualitySample::of(&self.out, rf, frame == 0);
            let answer = TrajectorySummary::from_wire(&self.out, 0);
            q.clearance = answer_clearance(&self.scenario, frame as f64 / FRAME_RATE, &answer);
            q
        });
        let sample = InProcSample {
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
        };
        (sample, quality)
    }
}

/// Measures one workload: `cycles` full cycles, each block of them followed by its
/// pings and its in-process cycles.
pub(super) fn measure(
    peer: &mut Peer,
    config: &PlannerConfig,
    scenario: &Scenario,
    w: &Workload,
    cycles: usize,
    opts: &BenchOptions,
    reference: bool,
) -> Result<RunResult> {
    let mut run = Series {
        inproc: InProc::new(config.clone(), scenario, reference)?,
        scenario: scenario.clone(),
        // Each series drives its own ego (closed loop: along its own answers).
        ego_full: Ego::new(opts.ego, scenario, opts.episode_frames, 1.0 / FRAME_RATE),
        ego_inproc: Ego::new(opts.ego, scenario, opts.episode_frames, 1.0 / FRAME_RATE),
        r: RunResult::empty(w, config.horizon.intervals, peer.echo, opts, cycles),
    };
    let before = peer.status();
    let started = Instant::now();
    let mut k = 0;
    while k < cycles {
        let end = (k + opts.block).min(cycles);
        run.block(peer, w, k..end, opts)?;
        k = end;
        if opts.verbose && (k % (10 * opts.block) == 0 || k == cycles) {
            eprintln!(
                "  {}: {k}/{cycles} cycles, {:.1} s",
                w.label,
                started.elapsed().as_secs_f64()
            );
        }
    }
    let mut r = run.r;
    r.add_service_counters(peer, before, cycles);
    Ok(r)
}

/// The measurement series of one workload while it runs.
struct Series {
    inproc: InProc,
    /// The scenario (its true objects, for the answers' clearance).
    scenario: Scenario,
    ego_full: Ego,
    ego_inproc: Ego,
    r: RunResult,
}

impl Series {
    /// One block: its full cycles, then its pings, then its in-process cycles.
    fn block(
        &mut self,
        peer: &mut Peer,
        w: &Workload,
        cycles: std::ops::Range<usize>,
        opts: &BenchOptions,
    ) -> Result<()> {
        let (k, frames) = (cycles.start, opts.episode_frames);
        let period = 1.0 / FRAME_RATE;
        // The block's clouds, made before its cycles (outside every measurement).
        let clouds = cycles
            .clone()
            .map(|i| w.cloud(i, (i % frames) as f64 * period))
            .collect::<Result<Vec<_>>>()?;
        for (i, points) in cycles.clone().zip(&clouds) {
            let (mut s, answer) = peer.full_cycle(w, points, &mut self.ego_full, i % frames)?;
            s.block_start = i == k;
            // the plan's clearance from the true objects (outside every timing)
            let start = (i % frames) as f64 * period;
            s.clearance = answer_clearance(&self.scenario, start, &answer);
            self.r.full.push(s);
        }
        self.pings(peer, w.points, cycles.len() * opts.pings, k)?;
        for (i, points) in cycles.zip(&clouds) {
            let (s, q) = self
                .inproc
                .cycle(w, points, &mut self.ego_inproc, i % frames);
            self.r.inproc.push(s);
            self.r.quality.extend(q);
        }
        Ok(())
    }

    /// `n` raw round trips of each size, then one busy ping: the peer stays busy for
    /// the median service time of the block's full cycles (from index `k`).
    fn pings(&mut self, peer: &mut Peer, cloud_points: usize, n: usize, k: usize) -> Result<()> {
        let r = &mut self.r;
        r.raw_block_starts.push(r.raw_ns.len());
        for _ in 0..n {
            let p = peer.echo_client.ping(1, PING_TIMEOUT)?;
            let p = p.context("the echo peer did not answer a ping")?;
            r.raw_ns.push(p.round_trip.as_nanos() as u64);
            let p = peer.echo_client.ping(cloud_points, PING_TIMEOUT)?;
            let p = p.context("the echo peer did not answer a cloud-sized ping")?;
            r.raw_cloud_ns.push(p.round_trip.as_nanos() as u64);
        }
        let mut svc: Vec<f64> = r.full[k..].iter().map(|s| s.service_ns as f64).collect();
        svc.sort_by(f64::total_cmp);
        let busy = Duration::from_nanos(quantile(&svc, 0.5) as u64);
        let p = peer.echo_client.ping_busy(1, busy, PING_TIMEOUT + busy)?;
        let p = p.context("the echo peer did not answer a busy ping")?;
        r.raw_busy_ns
            .push(p.round_trip.saturating_sub(p.peer_busy).as_nanos() as u64);
        Ok(())
    }
}

impl RunResult {
    /// A result without samples, with room for `cycles`.
    fn empty(
        w: &Workload,
        intervals: usize,
        echo: EchoMode,
        opts: &BenchOptions,
        cycles: usize,
    ) -> Self {
        Self {
            label: w.label.clone(),
            intervals,
            points: w.points,
            echo,
            ego: opts.ego,
            episode_frames: opts.episode_frames,
            full: Vec::with_capacity(cycles),
            raw_ns: Vec::with_capacity(cycles),
            raw_cloud_ns: Vec::with_capacity(cycles),
            raw_block_starts: Vec::new(),
            raw_busy_ns: Vec::new(),
            inproc: Vec::with_capacity(cycles),
            quality: Vec::new(),
            deadline_misses: None,
            wakeups_polled: None,
            receive_allocations: None,
            receive_bytes: None,
        }
    }

    /// The service's counters over the workload (`before`: its status at the start).
    fn add_service_counters(
        &mut self,
        peer: &mut Peer,
        before: Option<PlannerStatus>,
        cycles: usize,
    ) {
        // The last status (published right after the last trajectory) may still be on its way.
        let want = before.map_or(0, |s| s.cycles_served) + cycles as u64;
        let after = peer
            .client
            .wait_status(Duration::from_secs(2), |s| s.cycles_served >= want)
            .ok();
        if let (Some(b), Some(a)) = (before, after) {
            self.deadline_misses = Some(a.deadline_misses.saturating_sub(b.deadline_misses));
            self.wakeups_polled = Some(a.wakeups_polled.saturating_sub(b.wakeups_polled));
        }
        if let Some(a) = after {
            self.receive_allocations = Some(a.last_receive_allocations);
            self.receive_bytes = Some(a.last_receive_bytes);
        }
    }
}

/// The planner configuration of the bench: the stream's (risk table, vehicle, horizon),
/// with `intervals` and room for the largest cloud.
pub(super) fn bench_config(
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
    c.cycle.fit_yield_ms = opts.fit_yield_ms;
    c.cycle.cpu_latency_us = opts.cpu_latency_us;
    c.cycle.spin_us = opts.service_spin_us;
    let largest = opts.points.iter().copied().max().unwrap_or(0);
    c.map.max_points = c.map.max_points.max(2 * largest);
    c.validate().context("bench configuration")?;
    Ok(c)
}
