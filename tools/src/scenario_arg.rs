//! How commands name a scenario: a `risk-scenario/1` file or an embedded paper case.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use riskplan_types::scenario::{Scenario, paper_case};

/// A scenario given as a file or as `--case N` (the paper's cases 1-3, embedded).
#[derive(Debug, Clone, clap::Args)]
pub struct ScenarioArg {
    /// Scenario file (`risk-scenario/1` JSON).
    #[arg(value_name = "SCENARIO.json")]
    pub scenario: Option<PathBuf>,
    /// One of the paper's embedded intersection cases instead of a file.
    #[arg(long, value_name = "N", conflicts_with = "scenario", value_parser = clap::value_parser!(u8).range(1..=3))]
    pub case: Option<u8>,
}

impl ScenarioArg {
    /// Loads and validates the scenario; `None` when neither was given.
    pub fn load_opt(&self) -> Result<Option<Scenario>> {
        let scenario = match (&self.scenario, self.case) {
            (Some(path), _) => Scenario::from_path(path)?,
            (None, Some(n)) => paper_case(n).with_context(|| format!("no paper case {n}"))?,
            (None, None) => return Ok(None),
        };
        scenario
            .validate()
            .with_context(|| format!("scenario `{}`", scenario.name))?;
        Ok(Some(scenario))
    }

    /// Loads and validates the scenario, which must be given.
    pub fn load(&self) -> Result<Scenario> {
        match self.load_opt()? {
            Some(s) => Ok(s),
            None => bail!("give a scenario file or --case N (1, 2 or 3)"),
        }
    }
}
