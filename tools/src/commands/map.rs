//! `riskplan map`: a risk map rendered as a heat map with the objects' outlines.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use glam::DVec2;
use plotters::style::RGBColor;
use riskplan_service::risk_map::{RiskField, RiskMap};
use riskplan_types::formats::RiskMapFile;
use riskplan_types::scenario::Scenario;

use crate::plot::{MapFigure, PathSeries, RiskGrid, write_map_figure};
use crate::scenario_arg::ScenarioArg;

/// Cell size of the rendered heat map (m).
pub const RENDER_CELL: f64 = 0.2;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The `risk-map/1` JSON file.
    #[arg(value_name = "MAP.json")]
    pub map: PathBuf,
    /// Draw this scenario's object outlines.
    #[arg(long = "scenario", value_name = "SCENARIO.json")]
    pub scenario_file: Option<PathBuf>,
    /// Draw a paper case's object outlines.
    #[arg(long, value_name = "N", conflicts_with = "scenario_file", value_parser = clap::value_parser!(u8).range(1..=3))]
    pub case: Option<u8>,
    /// Output image (.png or .svg).
    #[arg(long, alias = "out", value_name = "FILE")]
    pub png: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    let map = read_map(&args.map)?;
    let scenario = ScenarioArg {
        scenario: args.scenario_file.clone(),
        case: args.case,
    }
    .load_opt()?;
    let title = format!("risk map {}", args.map.display());
    write_map_image(&args.png, &title, &map, scenario.as_ref(), &[], &[])?;
    println!("-> {}", args.png.display());
    Ok(())
}

/// Reads and validates a `risk-map/1` file.
pub fn read_map(path: &Path) -> Result<RiskMap> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let file = RiskMapFile::from_json_str(&text).map_err(|e| e.in_file(path))?;
    RiskMap::from_file(&file).with_context(|| format!("{}: not a usable risk map", path.display()))
}

/// The closed outlines of a scenario's objects.
pub fn object_outlines(scenario: &Scenario) -> Vec<Vec<DVec2>> {
    scenario.objects.iter().map(|o| o.shape.outline()).collect()
}

/// Renders `map` with the scenario's outlines (if any) and `paths`.
pub fn write_map_image(
    path: &Path,
    title: &str,
    map: &RiskMap,
    scenario: Option<&Scenario>,
    paths: &[PathSeries],
    timed: &[(Vec<DVec2>, RGBColor)],
) -> Result<()> {
    let grid = RiskGrid::sample(map.area(), RENDER_CELL, |p| map.risk(p));
    let outlines = scenario.map(object_outlines).unwrap_or_default();
    write_map_figure(
        path,
        &MapFigure {
            title,
            grid: &grid,
            outlines: &outlines,
            timed,
            paths,
        },
    )
}
