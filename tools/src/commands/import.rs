//! `riskplan import`: a CommonRoad XML scene -> a `risk-scenario/1` file (and the
//! import's side file `NAME.import.json`: time steps, goal region, counts, warnings).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use riskplan_types::scenario::Horizon;

use crate::commonroad::{ImportOptions, Imported, TimeStepChoice, import_file};

#[derive(Debug, Clone, clap::Args)]
pub struct ImportArgs {
    /// Planning problem id (default: the first in the file).
    #[arg(long, value_name = "ID")]
    pub planning_problem: Option<String>,
    /// Size of the axis-aligned window around the ego, `LxW` (m along x, m along y).
    #[arg(long, value_name = "LxW", default_value = "100x100", value_parser = parse_window)]
    pub window: [f64; 2],
    /// Time step of the recorded motion: `auto` (the header's unless the motion shows
    /// another), `header`, `data`, or seconds.
    #[arg(long, value_name = "auto|header|data|SECONDS", default_value = "auto")]
    pub time_step: TimeStepChoice,
    /// Planning horizon t_final (s).
    #[arg(long, default_value_t = 2.5)]
    pub t_final: f64,
    /// Shooting intervals N of the horizon.
    #[arg(long = "horizon-intervals", default_value_t = 50)]
    pub horizon_intervals: usize,
}

impl ImportArgs {
    pub fn options(&self) -> ImportOptions {
        ImportOptions {
            planning_problem: self.planning_problem.clone(),
            window: self.window,
            time_step: self.time_step,
            horizon: Horizon {
                t_final: self.t_final,
                intervals: self.horizon_intervals,
            },
            ..ImportOptions::default()
        }
    }
}

fn parse_window(s: &str) -> Result<[f64; 2], String> {
    let parse = |t: &str| {
        t.trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v > 0.0)
    };
    match s.split_once(['x', 'X']) {
        Some((a, b)) => match (parse(a), parse(b)) {
            (Some(a), Some(b)) => Ok([a, b]),
            _ => Err(format!(
                "expected LxW with two positive numbers, got \"{s}\""
            )),
        },
        None => Err(format!("expected LxW (e.g. 100x60), got \"{s}\"")),
    }
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// CommonRoad scenario (XML, 2018b or 2020a).
    #[arg(value_name = "SCENE.xml")]
    pub scene: PathBuf,
    /// The `risk-scenario/1` file to write; `NAME.import.json` goes beside it.
    #[arg(long, short, value_name = "S.json")]
    pub out: PathBuf,
    #[command(flatten)]
    pub import: ImportArgs,
}

/// The side file's path: `S.json` -> `S.import.json`.
pub fn info_path(out: &Path) -> PathBuf {
    out.with_extension("import.json")
}

/// One line of counts (what was kept, what was dropped).
pub fn describe(im: &Imported) -> String {
    let c = &im.info.counts;
    let ts = &im.info.time_step;
    format!(
        "{}: {} lanelets ({} roads in the window, {} not driving lanes, {} outside), {} obstacles ({} dynamic): {} kept as {} objects, {} outside the window dropped, {} absent at t0, {} the ego itself; {} trajectory states; time step {} s (header {}{}); {} warnings",
        im.scenario.name,
        c.lanelets,
        c.roads,
        c.lanelets_not_road,
        c.lanelets_outside,
        c.obstacles,
        c.dynamic_obstacles,
        c.obstacles_kept,
        c.objects,
        c.obstacles_outside,
        c.obstacles_absent,
        c.obstacles_ego,
        c.trajectory_states,
        ts.used,
        ts.header,
        ts.data.map_or(String::new(), |d| format!(", data {d:.4}")),
        im.info.warnings.len()
    )
}

pub fn run(args: Args) -> Result<()> {
    let im = import_file(&args.scene, &args.import.options())
        .with_context(|| format!("importing {}", args.scene.display()))?;
    for w in &im.info.warnings {
        eprintln!("warning: {w}");
    }
    let text = im.scenario.to_json_string_pretty()?;
    std::fs::write(&args.out, text).with_context(|| format!("writing {}", args.out.display()))?;
    let info = info_path(&args.out);
    std::fs::write(&info, serde_json::to_string_pretty(&im.info)?)
        .with_context(|| format!("writing {}", info.display()))?;
    println!("{}", describe(&im));
    println!("-> {} (+ {})", args.out.display(), info.display());
    Ok(())
}
