//! The bench end to end at a tiny size: every cycle answered with its own sequence
//! number, every series the right length, the report renders.

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use riskplan_service::cycle::FitPriority;
use riskplan_types::scenario::paper_case;
use riskplan_types::wire::PlanStatus;

use super::args::EchoMode;
use super::args::FitCpu;
use super::ego::EgoMode;
use super::report::{Figures, detail};
use super::workload::DEFAULT_WOBBLE;
use super::*;

/// The riskplan-service binary: `$RISKPLAN_SERVICE_BIN`, else the one beside this test
/// executable (`cargo test --workspace` builds it with the workspace's features, the
/// echo included), else built (release) by cargo. Building it again with `-p` alone
/// would rebuild it, and its dependencies, with other features.
fn service_bin() -> PathBuf {
    if let Some(p) = std::env::var_os("RISKPLAN_SERVICE_BIN") {
        return PathBuf::from(p);
    }
    let beside = std::env::current_exe()
        .ok()
        .and_then(|exe| Some(exe.parent()?.parent()?.join("riskplan-service")))
        .filter(|bin| bin.is_file());
    if let Some(bin) = beside {
        return bin;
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
        fit_yield_ms: riskplan_service::cycle::DEFAULT_FIT_YIELD_MS,
        fit_cpu: FitCpu::Client,
        client_spin: Duration::from_micros(50),
        // long enough that back-to-back pings are taken by polling even on a busy
        // machine (asserted below)
        service_spin_us: 2000,
        // where the device is writable (root), the service holds a 0 µs bound
        cpu_latency_us: std::fs::OpenOptions::new()
            .write(true)
            .open(riskplan_service::sys::cpu_latency::DEVICE)
            .ok()
            .map(|_| 0),
        echo_fallback: EchoMode::Thread,
        reference: true,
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
    // Every in-process plan of the main run was compared with its converged reference,
    // which planned and met its own risk budget; every plan (over IPC too) clears the
    // true objects; the sweeps have no reference.
    assert_eq!(report.main.quality.len(), 12);
    for q in &report.main.quality {
        assert!(
            PlanStatus::from_u32(q.status_ref).is_some_and(|s| s.is_planned()),
            "{q:?}"
        );
        assert!(
            q.j1_ref.is_finite() && q.j2_ref.is_finite() && q.eps_ref > 0.0,
            "{q:?}"
        );
        assert!(
            q.j1_ref <= q.j1_star_ref + q.eps_ref * (1.0 + 1e-6),
            "{q:?}"
        );
        assert!(q.clearance > 0.0, "{q:?}");
    }
    for s in &report.main.full {
        assert!(s.clearance > 0.0, "{s:?}");
    }
    assert!(report.points_sweep.iter().all(|r| r.quality.is_empty()));
    assert_eq!(report.points_sweep[0].intervals, MAIN_INTERVALS);
    assert_eq!(report.intervals_sweep[0].intervals, 25);
    // the report renders
    assert!(detail(&report.main).contains("full / ((1) + (2))"));
}
