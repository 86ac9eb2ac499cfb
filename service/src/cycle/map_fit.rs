//! The cloud side of a cycle: fitting the risk map of a validated cloud, warm from the
//! previous coefficients when the area is unchanged. A [`MapFitter`] knows nothing of
//! the planner's state; the [`super::Planner`] decides what a fit's [`FitOutcome`]
//! changes. The daemon runs it on a background thread ([`super::background`]); the
//! in-process [`super::Planner::on_cloud`] runs it inline.

use std::time::Instant;

use glam::DVec2;
use riskplan_types::scenario::Area;
use riskplan_types::wire::LabeledPoint;

use super::config::{PlannerConfig, RiskConfig};
use crate::risk_map::{
    FitResult, FitSettings, FitStatus, MovingRisk, MovingRiskSettings, RiskMap, RiskMapFitter,
    static_points,
};
use crate::{Error, Result};

/// A fitted map, as it leaves the fitter: a whole [`RiskMap`], its evaluation tables
/// built on the fitter's thread, so installing it is a pointer swap.
#[derive(Debug, Clone)]
pub enum FittedMap {
    /// The refitted map of the same area (written into the caller's spare map when one
    /// was given).
    Refit(Box<RiskMap>),
    /// The first map of a new area (knots and coefficients).
    New(Box<RiskMap>),
}

/// What one fit produced.
#[derive(Debug)]
pub struct FitOutcome {
    /// The area the cloud was validated for.
    pub area: Area,
    /// The map, or why the fit failed (the previous map stays in use).
    pub map: std::result::Result<FittedMap, Error>,
    /// The fit's result (status, iterations, KKT residual, times), if it ran.
    pub fit: Option<FitResult>,
    /// Wall time of the fit, assembly included (ns).
    pub fit_ns: u64,
    /// The cloud's moving objects (`None` when it has none: a static scene).
    pub moving: Option<MovingRisk>,
}

/// The risk-map fitter of the current area and its warm coefficients.
#[derive(Debug)]
pub struct MapFitter {
    settings: FitSettings,
    moving: MovingRiskSettings,
    /// `class id -> risk` of the configuration.
    risk: RiskConfig,
    area: Option<Area>,
    fitter: Option<RiskMapFitter>,
    coeffs: Vec<f64>,
}

impl MapFitter {
    /// A fitter for the configuration's fit settings and risk table (nothing is
    /// allocated before the first fit).
    pub fn new(config: &PlannerConfig) -> Self {
        Self {
            settings: config.fit.clone(),
            moving: config.moving.clone(),
            risk: config.risk.clone(),
            area: None,
            fitter: None,
            coeffs: Vec::new(),
        }
    }

    /// Fits the map of a cloud already validated for `area`. A new area gets a new
    /// fitter, which replaces the old one only if the fit succeeds. `spare` is a map of
    /// the same area the refit is written into (its coefficients and evaluation tables
    /// refilled, no allocation); without one (or with one of another shape) a new map
    /// is built.
    pub fn fit(
        &mut self,
        area: Area,
        points: &[LabeledPoint],
        spare: Option<Box<RiskMap>>,
    ) -> FitOutcome {
        let start = Instant::now();
        let (map, fit, moving) = self.fit_inner(area, points, spare);
        FitOutcome {
            area,
            map,
            fit,
            fit_ns: start.elapsed().as_nanos() as u64,
            moving,
        }
    }

    fn fit_inner(
        &mut self,
        area: Area,
        points: &[LabeledPoint],
        spare: Option<Box<RiskMap>>,
    ) -> (Result<FittedMap>, Option<FitResult>, Option<MovingRisk>) {
        let risk = &self.risk;
        let labelled = points.iter().map(|p| {
            (
                DVec2::new(p.x as f64, p.y as f64),
                risk.risk_of(p.class).unwrap_or(0.0),
                point_velocity(p),
            )
        });
        // Moving objects leave the static map (their points are free road for the fit);
        // without velocities this is the identity and allocates nothing.
        let moving =
            Some(MovingRisk::from_points(labelled.clone(), &self.moving)).filter(|m| !m.is_empty());
        let iter = static_points(labelled, &self.moving);
        let warm = Warm {
            area: &mut self.area,
            fitter: &mut self.fitter,
            coeffs: &mut self.coeffs,
        };
        let (map, fit) = fit_static(&self.settings, warm, area, iter, spare);
        (map, fit, moving)
    }
}

/// The fitter's state a fit updates (borrowed apart from the risk table the points'
/// iterator reads).
struct Warm<'a> {
    area: &'a mut Option<Area>,
    fitter: &'a mut Option<RiskMapFitter>,
    coeffs: &'a mut Vec<f64>,
}

/// The paper's fit of the static points, warm from `warm` when the area is unchanged.
fn fit_static(
    settings: &FitSettings,
    warm: Warm<'_>,
    area: Area,
    iter: impl Iterator<Item = (DVec2, f64)>,
    spare: Option<Box<RiskMap>>,
) -> (Result<FittedMap>, Option<FitResult>) {
    if *warm.area == Some(area)
        && let Some(fitter) = warm.fitter.as_mut()
    {
        let result = fitter.fit(iter, warm.coeffs);
        let map = check_fit(&result, warm.coeffs)
            .and_then(|()| refill(spare, fitter, warm.coeffs))
            .map(FittedMap::Refit);
        return (map, Some(result));
    }
    let mut fitter = match RiskMapFitter::for_area(area, settings.clone()) {
        Ok(f) => f,
        Err(e) => return (Err(e), None),
    };
    let mut coeffs = vec![0.0; fitter.num_coefficients()];
    let result = fitter.fit(iter, &mut coeffs);
    let map = check_fit(&result, &mut coeffs)
        .and_then(|()| fitter.to_map(&coeffs))
        .map(|m| {
            *warm.coeffs = coeffs;
            *warm.fitter = Some(fitter);
            *warm.area = Some(area);
            FittedMap::New(Box::new(m))
        });
    (map, Some(result))
}

/// The velocity of a wire point (m/s, world frame; validated finite and bounded when
/// the cloud was received). Points at rest give the paper's static map.
fn point_velocity(p: &LabeledPoint) -> DVec2 {
    DVec2::new(f64::from(p.vx), f64::from(p.vy))
}

/// The refitted map: `spare` with the new coefficients (and its evaluation tables
/// refilled), or a new map if there is no spare of this shape.
fn refill(
    spare: Option<Box<RiskMap>>,
    fitter: &RiskMapFitter,
    coeffs: &[f64],
) -> Result<Box<RiskMap>> {
    let (kx, ky) = fitter.knots();
    if let Some(mut map) = spare
        && map.knots_x() == kx
        && map.knots_y() == ky
        && map.set_coefficients(coeffs).is_ok()
    {
        return Ok(map);
    }
    fitter.to_map(coeffs).map(Box::new)
}

/// Ok if a fit's result can be used; else zeroes the coefficients (the next fit is cold).
fn check_fit(result: &FitResult, coeffs: &mut [f64]) -> Result<()> {
    let usable = matches!(
        result.status,
        FitStatus::Converged | FitStatus::MaxIterations | FitStatus::TimeLimit | FitStatus::NoData
    );
    if usable && coeffs.iter().all(|c| c.is_finite()) {
        return Ok(());
    }
    coeffs.fill(0.0);
    Err(Error::InvalidInput(format!(
        "fit ended with {:?}",
        result.status
    )))
}
