//! `riskplan demo`: the README's first command. With nothing else running it
//! 1. plans an embedded paper case offline (points -> fit -> OCP1 -> OCP2) and draws the
//!    paper's figures for both levels;
//! 2. makes a closed-loop stream of the case, starts the planning service in a thread of
//!    this process (the same daemon, over the same iceoryx2 shared-memory path, in a
//!    private namespace), replays the stream through the client while the ego drives
//!    the received plans, and prints the summary table;
//! 3. writes the figures of the drive (risk map with the driven path; speed,
//!    acceleration, steering and risk over time; latency) into the output directory.

use std::path::PathBuf;

use anyhow::{Context, Result};
use riskplan_types::scenario::paper_case;

use super::plan::{PlanOptions, plan, print_summary, write_outputs};
use super::replay::{ReplayOptions, figures::write_figures, replay, report::summary_table};
use super::stream::{StreamOptions, write_stream};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Which embedded paper case (1, 2 or 3).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u8).range(1..=3))]
    pub case: u8,
    /// Output directory for the figures and files.
    #[arg(long, short, default_value = "riskplan-demo")]
    pub out: PathBuf,
    /// Length of the closed-loop drive (s), at 10 frames per second.
    #[arg(long, default_value_t = 3.0)]
    pub duration: f64,
    /// Cycle budget of the demo's planner (ms; default: the service's default).
    #[arg(long, value_name = "MS")]
    pub budget_ms: Option<f64>,
    #[command(flatten)]
    pub options: PlanOptions,
}

pub fn run(args: Args) -> Result<()> {
    let scenario = paper_case(args.case).context("embedded paper case missing")?;
    let dir = &args.out;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    println!(
        "riskplan demo: {} — {}",
        scenario.name, scenario.description
    );

    println!("\n== 1. offline two-level plan (OCP1: least risk, OCP2: least steering)");
    let out = plan(scenario.clone(), &args.options, None, None)?;
    print_summary(&out);
    write_outputs(&out, dir, true)?;

    println!("\n== 2. closed-loop drive: the planning service answers every frame");
    let stream = dir.join(format!("{}.rps", scenario.name));
    let stream_opts = StreamOptions {
        duration: args.duration,
        closed_loop: true,
        cloud: args.options.cloud.clone(),
        ..StreamOptions::default()
    };
    write_stream(&scenario, &stream_opts, &stream)?;
    let report = replay(
        &stream,
        &ReplayOptions {
            in_process: true,
            closed_loop: true,
            budget_ms: args.budget_ms,
            // the closed loop plans with the offline plan's objective
            objective: Some(args.options.objective),
            record: Some(dir.join(format!("{}.rpr", scenario.name))),
            ..ReplayOptions::default()
        },
    )?;
    print!("{}", summary_table(&report));

    println!("\n== 3. figures");
    let files = write_figures(&report, dir)?;
    println!(
        "-> {} (paper figures of both levels), {}, {}, {}",
        dir.join(format!("{}.map.png", scenario.name)).display(),
        files.map.display(),
        files.time.display(),
        files.latency.display()
    );
    Ok(())
}
