//! `riskplan`: the command line of the riskplan planner. Every subcommand runs the
//! same library code as the service; see `riskplan --help`.

mod commands;
mod commonroad;
mod eval;
mod export;
mod harness;
mod plot;
mod scenario_arg;

use anyhow::Result;
use clap::{Parser, Subcommand};

/// Risk-based path planning for autonomous vehicles (Wang & Gerdts): make labelled
/// point clouds, fit B-spline risk maps, plan two-level optimal trajectories, plot.
#[derive(Debug, Parser)]
#[command(name = "riskplan", version, about, long_about = None)]
struct Cli {
    /// Log filter (tracing env-filter syntax), e.g. `info` or `riskplan_service=debug`;
    /// default: `RUST_LOG`, else `warn`.
    #[arg(long, global = true, value_name = "FILTER")]
    log: Option<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Generate the labelled point cloud of a scenario (CSV `x,y,risk,class,vx,vy`).
    Points(commands::points::Args),
    /// Fit a B-spline risk map (`risk-map/1`) to a labelled point cloud.
    Fit(commands::fit::Args),
    /// Render a risk map as a heat map with the scenario's object outlines.
    Map(commands::map::Args),
    /// Plan: points (or a map) -> fit -> OCP1 (risk) -> OCP2 (steering); write trajectories.
    Plan(commands::plan::Args),
    /// Run the offline pipeline on an embedded paper case and write its figures.
    Demo(commands::demo::Args),
    /// Import a CommonRoad XML scene as a `risk-scenario/1` file.
    Import(commands::import::Args),
    /// Evaluate the planner on scenes (CommonRoad XML or scenario JSON) beside two
    /// baselines, judged by an independent validator; results.jsonl + summary.md.
    Eval(eval::Args),
    /// Make a stream file (.rps) of frames (time, ego state, labelled cloud) from a scenario.
    Stream(commands::stream::Args),
    /// Show what a stream (.rps) or recording (.rpr) file holds.
    Inspect(commands::inspect::Args),
    /// Replay a stream to the planning service; report latency, statuses, clearance.
    Replay(commands::replay::Args),
    /// Export a stream, a recording or a scenario's plan as MCAP (Foxglove).
    Export(commands::export::Args),
    /// Latency benchmark: full cycle over IPC vs raw IPC and in-process planning; sweeps.
    Bench(commands::bench::Args),
    /// Soak: many cycles with moving objects; memory must stay flat, nothing lost.
    Soak(commands::soak::Args),
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    init_logging(cli.log.as_deref())?;
    match cli.command {
        Command::Points(a) => commands::points::run(a),
        Command::Fit(a) => commands::fit::run(a),
        Command::Map(a) => commands::map::run(a),
        Command::Plan(a) => commands::plan::run(a),
        Command::Demo(a) => commands::demo::run(a),
        Command::Import(a) => commands::import::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Stream(a) => commands::stream::run(a),
        Command::Inspect(a) => commands::inspect::run(a),
        Command::Replay(a) => commands::replay::run(a),
        Command::Export(a) => commands::export::run(a),
        Command::Bench(a) => commands::bench::run(a),
        Command::Soak(a) => commands::soak::run(a),
    }
}

/// Logs to stderr through `--log`, else `RUST_LOG`, else `warn`
/// ([`riskplan_service::logging::init`]).
fn init_logging(flag: Option<&str>) -> Result<()> {
    Ok(riskplan_service::logging::init(flag, "warn")?)
}
