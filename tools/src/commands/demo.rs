//! `riskplan demo`: the README's first command. Runs an embedded paper case end to end
//! (points -> fit -> OCP1 -> OCP2) and writes its figures.

use std::path::PathBuf;

use anyhow::{Context, Result};
use riskplan_types::scenario::paper_case;

use super::plan::{PlanOptions, plan, print_summary, write_outputs};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Which embedded paper case (1, 2 or 3).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u8).range(1..=3))]
    pub case: u8,
    /// Output directory for the figures and files.
    #[arg(long, short, default_value = "riskplan-demo")]
    pub out: PathBuf,
    #[command(flatten)]
    pub options: PlanOptions,
}

pub fn run(args: Args) -> Result<()> {
    let scenario = paper_case(args.case).context("embedded paper case missing")?;
    println!(
        "riskplan demo: {} — {}",
        scenario.name, scenario.description
    );
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let out = plan(scenario, &args.options, None, None)?;
    print_summary(&out);
    write_outputs(&out, &args.out, true)
}
