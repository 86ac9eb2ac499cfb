//! `riskplan points`: the labelled cloud a perception stack would deliver.

use std::io::BufWriter;
use std::path::PathBuf;

use anyhow::{Context, Result};
use riskplan_types::cloud::{PointSettings, generate_points, write_csv};

use crate::scenario_arg::ScenarioArg;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub scenario: ScenarioArg,
    /// Output CSV (`x,y,risk,class,vx,vy`; velocities in m/s at t = 0).
    #[arg(long, short)]
    pub out: PathBuf,
    #[command(flatten)]
    pub cloud: CloudArgs,
}

/// Point-cloud generation settings shared by every command that makes points.
#[derive(Debug, Clone, clap::Args)]
pub struct CloudArgs {
    /// Grid spacing of the points (m).
    #[arg(long = "point-spacing", alias = "spacing", default_value_t = 0.25)]
    pub spacing: f64,
    /// Uniform jitter of each grid point, as a fraction of the spacing.
    #[arg(long, default_value_t = 0.5)]
    pub jitter: f64,
    /// Gaussian position noise, standard deviation (m).
    #[arg(long, default_value_t = 0.0)]
    pub noise: f64,
    /// Random seed; the cloud is deterministic for a seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Grow object shapes by this margin (m); default half the ego's width.
    #[arg(long)]
    pub inflate: Option<f64>,
}

impl CloudArgs {
    /// The generator's settings; `--inflate` defaults to half the ego width.
    pub fn settings(&self, ego_width: f64) -> PointSettings {
        PointSettings {
            spacing: self.spacing,
            jitter: self.jitter,
            noise: self.noise,
            seed: self.seed,
            inflate: self.inflate.unwrap_or(0.5 * ego_width),
            ..PointSettings::default()
        }
    }
}

pub fn run(args: Args) -> Result<()> {
    let scenario = args.scenario.load()?;
    let settings = args.cloud.settings(scenario.vehicle.width);
    let cloud = generate_points(&scenario, &settings)?;
    let file = std::fs::File::create(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    write_csv(BufWriter::new(file), &cloud)?;
    println!(
        "{}: {} points ({} classes, spacing {} m, inflate {} m) -> {}",
        scenario.name,
        cloud.points.len(),
        cloud.classes.len(),
        settings.spacing,
        settings.inflate,
        args.out.display()
    );
    Ok(())
}
