//! `riskplan fit`: a B-spline risk map (`risk-map/1`) from a labelled point cloud.

use std::io::BufReader;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use riskplan_service::risk_map::{FitMethod, FitResult, FitSettings, RiskMap, fit_risk_map};
use riskplan_types::cloud::{CsvCloud, read_csv};
use riskplan_types::scenario::Area;

use crate::scenario_arg::ScenarioArg;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Labelled points (CSV `x,y,risk[,class]`).
    #[arg(value_name = "POINTS.csv")]
    pub points: PathBuf,
    /// The map's area `x_min,x_max,y_min,y_max` (m), instead of a scenario's.
    #[arg(long, value_parser = parse_area, conflicts_with_all = ["scenario", "case"])]
    pub area: Option<Area>,
    /// Take the area from this scenario file.
    #[arg(long, value_name = "SCENARIO.json")]
    pub scenario: Option<PathBuf>,
    /// Take the area from a paper case.
    #[arg(long, value_name = "N", conflicts_with = "scenario", value_parser = clap::value_parser!(u8).range(1..=3))]
    pub case: Option<u8>,
    #[command(flatten)]
    pub fit: FitArgs,
    /// Output `risk-map/1` JSON.
    #[arg(long, short)]
    pub out: PathBuf,
}

/// Fit settings shared by every command that fits a map.
#[derive(Debug, Clone, clap::Args)]
pub struct FitArgs {
    /// B-spline orders `k1,k2` (degree + 1); 4,4 is cubic.
    #[arg(long, value_parser = parse_order)]
    pub order: Option<[usize; 2]>,
    /// Knot spacing (m).
    #[arg(long = "spacing")]
    pub knot_spacing: Option<f64>,
    /// Regularisation lambda of eq. (9).
    #[arg(long)]
    pub lambda: Option<f64>,
    /// projected_newton (default), accelerated_gradient, or fixed_point (the paper's eq. 11).
    #[arg(long)]
    pub method: Option<FitMethod>,
    /// Relative KKT tolerance the fit stops at.
    #[arg(long)]
    pub kkt_tolerance: Option<f64>,
}

impl FitArgs {
    /// The library's defaults overridden by the flags given, validated.
    pub fn settings(&self) -> Result<FitSettings> {
        let mut b = FitSettings::builder();
        if let Some(o) = self.order {
            b = b.order(o);
        }
        if let Some(s) = self.knot_spacing {
            b = b.knot_spacing(s);
        }
        if let Some(l) = self.lambda {
            b = b.lambda(l);
        }
        if let Some(m) = self.method {
            b = b.method(m);
        }
        if let Some(t) = self.kkt_tolerance {
            b = b.kkt_tolerance(t);
        }
        Ok(b.build()?)
    }
}

fn parse_area(s: &str) -> std::result::Result<Area, String> {
    let v = parse_floats(s, 4)?;
    let area = Area {
        x_min: v[0],
        x_max: v[1],
        y_min: v[2],
        y_max: v[3],
    };
    if !(area.x_min < area.x_max && area.y_min < area.y_max) {
        return Err(format!(
            "area `{s}` is empty: need x_min < x_max and y_min < y_max"
        ));
    }
    Ok(area)
}

fn parse_order(s: &str) -> std::result::Result<[usize; 2], String> {
    let parts: Vec<&str> = s.split(',').collect();
    let [a, b] = parts.as_slice() else {
        return Err(format!("order `{s}`: expected two integers `k1,k2`"));
    };
    let p = |t: &str| {
        t.trim()
            .parse::<usize>()
            .map_err(|e| format!("order `{s}`: {e}"))
    };
    Ok([p(a)?, p(b)?])
}

fn parse_floats(s: &str, n: usize) -> std::result::Result<Vec<f64>, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>().map_err(|e| format!("`{t}`: {e}")))
        .collect::<std::result::Result<_, _>>()?;
    if v.len() != n || v.iter().any(|x| !x.is_finite()) {
        return Err(format!(
            "`{s}`: expected {n} finite comma-separated numbers"
        ));
    }
    Ok(v)
}

/// Reads a CSV cloud keeping only finite points inside `area`, and says what it skipped.
pub fn read_points(path: &Path, area: &Area) -> Result<CsvCloud> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let csv = read_csv(BufReader::new(file), Some(area)).map_err(|e| e.in_file(path))?;
    if csv.skipped_non_finite + csv.skipped_outside_area > 0 {
        eprintln!(
            "{}: skipped {} rows with NaN/inf and {} points outside the area",
            path.display(),
            csv.skipped_non_finite,
            csv.skipped_outside_area
        );
    }
    if csv.cloud.points.is_empty() {
        bail!("{}: no usable points inside the area", path.display());
    }
    Ok(csv)
}

/// Fits `csv`'s points over `area`; prints one summary line.
pub fn fit_cloud(
    csv: &CsvCloud,
    area: Area,
    settings: &FitSettings,
) -> Result<(RiskMap, FitResult)> {
    let points = csv.cloud.points.iter().map(|p| (p.pos, p.risk));
    let (map, result) = fit_risk_map(area, points, settings)?;
    print_fit(&map, &result);
    Ok((map, result))
}

/// One line that says how a fit ended.
pub fn print_fit(map: &RiskMap, r: &FitResult) {
    let [n1, n2] = map.shape();
    println!(
        "fit: {:?} ({}) after {} iterations, {} points, {}x{} coefficients, objective {:.4e}, KKT residual {:.2e}, assembly {:.2} ms, solve {:.2} ms",
        r.status,
        r.method,
        r.iterations,
        r.points_used,
        n1,
        n2,
        r.objective,
        r.kkt_residual,
        r.assembly_time * 1e3,
        r.solve_time * 1e3
    );
}

pub fn run(args: Args) -> Result<()> {
    let scenario_arg = ScenarioArg {
        scenario: args.scenario.clone(),
        case: args.case,
    };
    let area = match (args.area, scenario_arg.load_opt()?) {
        (Some(a), _) => a,
        (None, Some(s)) => s.area,
        (None, None) => {
            bail!("give the map's area: --area x0,x1,y0,y1, --scenario S.json or --case N")
        }
    };
    let settings = args.fit.settings()?;
    let csv = read_points(&args.points, &area)?;
    let (map, result) = fit_cloud(&csv, area, &settings)?;
    write_map(&args.out, &map, &settings, &result)?;
    println!("-> {}", args.out.display());
    Ok(())
}

/// Writes `map` as `risk-map/1` JSON with the fit's settings and result.
pub fn write_map(
    path: &Path,
    map: &RiskMap,
    settings: &FitSettings,
    result: &FitResult,
) -> Result<()> {
    let file = map.to_file(settings.lambda, Some(result));
    let text = serde_json::to_string_pretty(&file)?;
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}
