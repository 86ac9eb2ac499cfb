//! How much the fitted risk at a fixed point changes between clouds of the same scene
//! that differ only by their jitter seed (paper case 1 at t = 0, no object wobble, the
//! bench's 0.25 m grid and default fit): the map is evaluated on a 0.1 m grid after
//! each of `SEEDS` fits (default 8), and the grid points are grouped by their mean
//! risk; per group the median and 90th percentile of the standard deviation across
//! seeds and the share of points whose largest value is over 10 times their smallest.
//! The planner's paths run where the mean risk is 1e-3 to 1e-1 (J1* ~ 1e-3).
//!
//! `cargo run --release -p riskplan-service --example map_noise`; `LAMBDA=x` the fit's
//! lambda (default [`riskplan_service::risk_map::DEFAULT_LAMBDA`]), `SEEDS=n`.
use riskplan_service::cycle::{Planner, PlannerConfig, RiskClass};
use riskplan_service::risk_map::{RECOMMENDED_INFLATE_PER_EGO_WIDTH, RiskField};
use riskplan_types::cloud::{PointSettings, generate_points};
use riskplan_types::scenario::paper_case;
use riskplan_types::stream::{Frame, StreamHeader};

#[path = "common/cloud_header.rs"]
mod cloud_header;
use cloud_header::cloud_header;

fn main() {
    let s = paper_case(1).expect("case 1");
    let header = StreamHeader::from_scenario(&s, 10.0, false, "noise").expect("header");
    let mut config = PlannerConfig::default();
    config.risk.classes = header.risk_table.iter().map(RiskClass::from).collect();
    config.map.max_coefficients = config.map.max_coefficients.max(100_000);
    if let Some(l) = std::env::var("LAMBDA").ok().and_then(|v| v.parse().ok()) {
        config.fit.lambda = l;
    }
    let mut planner = Planner::new(config).expect("planner");
    let a = s.area;
    let (nx, ny) = (
        ((a.x_max - a.x_min) / 0.1) as usize,
        ((a.y_max - a.y_min) / 0.1) as usize,
    );
    let seeds: usize = std::env::var("SEEDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(8)
        .max(2);
    let mut vals = vec![Vec::with_capacity(seeds); nx * ny];
    for k in 0..seeds {
        let settings = PointSettings::default()
            .inflate(RECOMMENDED_INFLATE_PER_EGO_WIDTH * s.vehicle.width)
            .seed(1 + k as u64);
        let c = generate_points(&s, &settings).expect("points");
        let pts = Frame::from_cloud(0.0, None, &c, &header)
            .expect("f")
            .wire_points();
        let h = cloud_header(&a, k, pts.len());
        let r = planner.on_cloud(&h, &pts);
        let f = r.fit.expect("fit");
        println!(
            "seed {k} kkt {:.2e} newton {}",
            f.kkt_residual, f.iterations
        );
        let map = planner.map().expect("map");
        for i in 0..nx {
            for j in 0..ny {
                let p = glam::DVec2::new(
                    a.x_min + 0.05 + 0.1 * i as f64,
                    a.y_min + 0.05 + 0.1 * j as f64,
                );
                vals[i * ny + j].push(map.eval(p).value);
            }
        }
    }
    let peak = vals
        .iter()
        .map(|v| v.iter().sum::<f64>() / v.len() as f64)
        .fold(0.0f64, f64::max);
    println!("peak of the mean map {peak:.2}");
    let bins = [0.0, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 2.0];
    for b in 0..bins.len() - 1 {
        let mut sd = Vec::new();
        let mut ratio10 = 0;
        let mut n = 0;
        for v in &vals {
            let m = v.iter().sum::<f64>() / v.len() as f64;
            if !(m >= bins[b] && m < bins[b + 1]) {
                continue;
            }
            n += 1;
            let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64;
            sd.push(var.sqrt());
            let (lo, hi) = v
                .iter()
                .fold((f64::INFINITY, 0.0f64), |(l, h), &x| (l.min(x), h.max(x)));
            if hi > 10.0 * lo.max(1e-12) && hi > 1e-5 {
                ratio10 += 1;
            }
        }
        sd.sort_by(f64::total_cmp);
        if n == 0 {
            continue;
        }
        println!(
            "mean risk in [{:.0e}, {:.0e}): {n} points, sd p50 {:.2e} p90 {:.2e}, max/min > 10: {:.1} %",
            bins[b],
            bins[b + 1],
            sd[n / 2],
            sd[n * 9 / 10],
            100.0 * ratio10 as f64 / n as f64
        );
    }
}
