//! Where the bench's in-process fit spends its time: the clouds of `riskplan bench`'s
//! main run (paper case 1, the default 0.25 m grid, the objects wobbling 5 cm, a new
//! jitter seed per cycle, 16-frame episodes at 10 Hz), each taken by
//! [`Planner::on_cloud`] as the bench does; between clouds a pass over 32 MB stands in
//! for the plan that evicts the fit's data from the caches (`NOTHRASH=1`: none).
//! Prints the fit's wall time (`fit_ns`, the bench's `in-process: fit`) and its parts
//! (assembly, solve, the rest: moving objects and the map's refill), with the Newton /
//! CG / product counts.
//!
//! `cargo run --release -p riskplan-service --example fit_profile`; `CYCLES=n` (300),
//! `V=1` one line per cycle. What makes consecutive clouds differ: `FIXSEED=1` the
//! same jitter seed every cycle, `NOWOBBLE=1` no object wobble, `FIXT=1` every cloud at
//! the episode's start (both of the first two: the same cloud, a refit of 0 Newton
//! steps).
use std::hint::black_box;
use std::time::Instant;

use glam::DVec2;
use riskplan_service::cycle::{Planner, PlannerConfig, RiskClass};
use riskplan_service::risk_map::RECOMMENDED_INFLATE_PER_EGO_WIDTH;
use riskplan_types::cloud::{PointSettings, generate_points};
use riskplan_types::scenario::{Scenario, paper_case};
use riskplan_types::stream::{Frame, StreamHeader};
use riskplan_types::wire::LabeledPoint;

#[path = "common/cloud_header.rs"]
mod cloud_header;
use cloud_header::cloud_header;

/// The bench's object wobble (m) and frames per episode.
const WOBBLE: f64 = 0.05;
const FRAMES: usize = 16;

/// The bench workload's displacement of object `i` in cycle `k`.
fn offset(i: usize, k: usize) -> DVec2 {
    let (i, k) = (i as f64, k as f64);
    let r = WOBBLE * (0.5 + 0.5 * (1.3 * k + 2.1 * i).sin().abs());
    r * DVec2::from_angle(2.399_963 * k + 0.7 * i)
}

fn cloud(s0: &Scenario, header: &StreamHeader, k: usize) -> Vec<LabeledPoint> {
    let settings = PointSettings::default()
        .inflate(RECOMMENDED_INFLATE_PER_EGO_WIDTH * s0.vehicle.width)
        .seed(if std::env::var("FIXSEED").is_ok() {
            1
        } else {
            1 + k as u64
        });
    let mut s = s0.at_time(if std::env::var("FIXT").is_ok() {
        0.0
    } else {
        (k % FRAMES) as f64 * 0.1
    });
    if std::env::var("NOWOBBLE").is_err() {
        for (i, o) in s.objects.iter_mut().enumerate() {
            o.shape = o.shape.translated(offset(i, k));
        }
    }
    let c = generate_points(&s, &settings).expect("points");
    Frame::from_cloud(0.0, None, &c, header)
        .expect("frame")
        .wire_points()
}

/// This thread's CPU time (ms).
fn cpu_ms() -> f64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid timespec to write into.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    t.tv_sec as f64 * 1e3 + t.tv_nsec as f64 * 1e-6
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn main() {
    let cycles: usize = std::env::var("CYCLES")
        .ok()
        .and_then(|c| c.parse().ok())
        .unwrap_or(300);
    let thrash = std::env::var("NOTHRASH").is_err();
    let verbose = std::env::var("V").is_ok();
    let s = paper_case(1).expect("case 1");
    let header = StreamHeader::from_scenario(&s, 10.0, false, "fit_profile").expect("header");
    let mut config = PlannerConfig::default();
    config.risk.classes = header.risk_table.iter().map(RiskClass::from).collect();
    config.map.max_coefficients = config.map.max_coefficients.max(100_000);
    let mut planner = Planner::new(config).expect("planner");
    let clouds: Vec<_> = (0..cycles.min(64)).map(|k| cloud(&s, &header, k)).collect();
    let mut junk = vec![0u64; 4 << 20];
    let mut rows = Vec::new();
    for k in 0..cycles {
        let points = &clouds[k % clouds.len()];
        let a = s.area;
        let h = cloud_header(&a, k, points.len());
        if thrash {
            for (i, j) in junk.iter_mut().enumerate() {
                *j = j.wrapping_add(i as u64);
            }
            black_box(&junk);
        }
        let (t, c0) = (Instant::now(), cpu_ms());
        let r = planner.on_cloud(&h, points);
        let cpu = cpu_ms() - c0;
        let wall = t.elapsed().as_secs_f64() * 1e3;
        let fit = r.fit.expect("a fit");
        let fit_ms = r.fit_ns as f64 * 1e-6;
        let (asm, solve) = (fit.assembly_time * 1e3, fit.solve_time * 1e3);
        if verbose {
            println!(
                "{k:3} fit {fit_ms:.3} asm {asm:.3} solve {solve:.3} rest {:.3} on_cloud {wall:.3} \
                 newton {} cg {} products {} kkt {:.2e} {:?}",
                fit_ms - asm - solve,
                fit.iterations,
                fit.cg_iterations,
                fit.products,
                fit.kkt_residual,
                fit.status
            );
        }
        if k >= FRAMES {
            rows.push([
                fit_ms,
                asm,
                solve,
                fit_ms - asm - solve,
                wall - fit_ms,
                fit.iterations as f64,
                fit.cg_iterations as f64,
                fit.products as f64,
                cpu,
            ]);
        }
    }
    let names = [
        "fit",
        "assembly",
        "solve",
        "rest",
        "on_cloud-fit",
        "newton",
        "cg",
        "products",
        "cpu",
    ];
    for (c, name) in names.iter().enumerate() {
        let mut v: Vec<f64> = rows.iter().map(|r| r[c]).collect();
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        println!(
            "{name:>13}: p50 {:.3} p90 {:.3} mean {mean:.3}",
            quantile(&mut v, 0.5),
            quantile(&mut v, 0.9)
        );
    }
}
