//! `riskplan-fault-client`: a planner client to be SIGKILLed by the fault tests
//! (tests/tests/faults.rs). It publishes paper case 1 (a 1 m grid cloud) and states in a
//! loop, alternating zero-copy loaned clouds and copied ones, and reports on stdout:
//!
//! - `SENT-CLOUD <seq>` after a cloud's `send` returned,
//! - `SENT-STATE <seq>` after a state's `send` returned,
//! - `ANSWERED <seq> <status>` when its answer arrived,
//! - `HOLDING-LOAN <points>` once a second client of this process holds a loaned,
//!   never-sent cloud sample (with `--hold-loan-after K`, after K answered states); the
//!   first client then goes on streaming states and clouds until killed.
//!
//! Usage: `riskplan-fault-client --instance I --prefix P --root R [--first-seq N]
//! [--hold-loan-after K]`. State `n` has timestamp `n * 10 ms`.

use std::time::Duration;

use riskplan_client::{CloudInfo, PlannerClient};
use riskplan_types::cloud::{PointSettings, generate_points};
use riskplan_types::scenario::paper_case;
use riskplan_types::services::config_with_prefix;
use riskplan_types::wire::{LabeledPoint, VehicleState, default_class_id};

const MS: u64 = 1_000_000;

struct Args {
    instance: String,
    prefix: String,
    root: String,
    first_seq: u64,
    hold_loan_after: u64,
}

fn parse() -> Result<Args, String> {
    let mut a = Args {
        instance: String::new(),
        prefix: String::new(),
        root: String::new(),
        first_seq: 1,
        hold_loan_after: 0,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let value = it.next().ok_or(format!("{flag} needs a value"))?;
        let number = || value.parse::<u64>().map_err(|e| format!("{flag}: {e}"));
        match flag.as_str() {
            "--instance" => a.instance = value.clone(),
            "--prefix" => a.prefix = value.clone(),
            "--root" => a.root = value.clone(),
            "--first-seq" => a.first_seq = number()?,
            "--hold-loan-after" => a.hold_loan_after = number()?,
            _ => return Err(format!("unknown flag {flag}")),
        }
    }
    if a.instance.is_empty() || a.prefix.is_empty() || a.root.is_empty() {
        return Err("--instance, --prefix and --root are required".into());
    }
    Ok(a)
}

fn main() -> Result<(), String> {
    let args = parse()?;
    let config = config_with_prefix(&args.prefix, Some(&args.root)).map_err(|e| e.to_string())?;
    let connect =
        || PlannerClient::connect_with_config(&args.instance, &config).map_err(|e| e.to_string());
    let mut client = connect()?;
    let s = paper_case(1).ok_or("paper case 1")?;
    let cloud = generate_points(&s, &PointSettings::default().spacing(1.0).inflate(0.9))
        .map_err(|e| e.to_string())?;
    let points: Vec<LabeledPoint> = cloud
        .points
        .iter()
        .map(|p| LabeledPoint {
            x: p.pos.x as f32,
            y: p.pos.y as f32,
            class: cloud.class_name(p).and_then(default_class_id).unwrap_or(0),
            vx: 0.0,
            vy: 0.0,
        })
        .collect();
    let ego = [s.ego.x, s.ego.y, s.ego.phi, s.ego.v, s.ego.delta];
    let info = |ts: u64| CloudInfo {
        timestamp_ns: ts,
        x_min: s.area.x_min,
        x_max: s.area.x_max,
        y_min: s.area.y_min,
        y_max: s.area.y_max,
    };
    // The second client (leaked) and its loan live until the process is killed.
    let mut held = None;
    for (i, seq) in (args.first_seq..).enumerate() {
        let ts = seq * 10 * MS;
        let cloud_seq = if i % 2 == 0 {
            let mut loan = client
                .loan_points(points.len())
                .map_err(|e| e.to_string())?;
            loan.points_mut().copy_from_slice(&points);
            loan.send(info(ts)).map_err(|e| e.to_string())?
        } else {
            client
                .publish_points(&points, info(ts))
                .map_err(|e| e.to_string())?
        };
        println!("SENT-CLOUD {cloud_seq}");
        client
            .publish_state(&VehicleState::new(seq, ts, ego))
            .map_err(|e| e.to_string())?;
        println!("SENT-STATE {seq}");
        if let Ok(t) = client.wait_answer(seq, Duration::from_secs(60)) {
            println!("ANSWERED {seq} {}", t.status);
        }
        if args.hold_loan_after > 0 && i as u64 + 1 == args.hold_loan_after {
            let second: &'static mut PlannerClient = Box::leak(Box::new(connect()?));
            let mut loan = second
                .loan_points(points.len())
                .map_err(|e| e.to_string())?;
            // Half written: a producer killed while filling shared memory.
            let half = points.len() / 2;
            loan.points_mut()[..half].copy_from_slice(&points[..half]);
            held = Some(loan);
            println!("HOLDING-LOAN {}", points.len());
        }
    }
    drop(held);
    Ok(())
}
