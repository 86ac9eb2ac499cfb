//! One planning cycle, without IPC: validate the inputs, refit the risk map when the
//! cloud changed (warm from the previous coefficients), shift the previous solution
//! as the SQP's start, solve OCP1 then OCP2 under the cycle budget, and write the
//! answer into a wire [`Trajectory`].
//!
//! The [`Planner`] owns everything that persists between cycles: the risk-map fitter
//! (its banded normal matrix and work vectors), the warm coefficients, the risk map,
//! the two-level solver and the last solution. The daemon feeds it slices that live
//! in shared memory, so a cloud is read in place.
//!
//! # Answers to bad inputs
//! Every state gets a trajectory. A bad input gives a status code
//! ([`PlanStatus`]) and the *fallback*: brake at `accel_min` (limited so the speed
//! stays >= 0) and hold the steering angle, integrated with the car model from the
//! state (or from the last good state if the state itself is unusable, or from the
//! origin at rest if there is none). A bad cloud makes the map unusable until a good
//! cloud arrives.

pub mod config;
mod fallback;
mod solve;

use std::time::{Duration, Instant};

use glam::DVec2;
use riskplan_types::scenario::Area;
use riskplan_types::wire::{
    CloudHeader, LabeledPoint, PlanStatus, Trajectory, VehicleState, WIRE_VERSION, stage,
};

pub use config::PlannerConfig;
pub use solve::SolveReport;

use crate::risk_map::{FitResult, FitStatus, RiskMap, RiskMapFitter};
use crate::{Error, Result};

/// Why the map cannot be used, or which cloud made it.
#[derive(Debug, Clone, Copy, PartialEq)]
enum MapState {
    /// No cloud yet.
    None,
    /// The last cloud was rejected with this status.
    Bad { status: PlanStatus, sequence: u64 },
    /// The map was fitted from this cloud.
    Good { sequence: u64, timestamp_ns: u64 },
}

/// What [`Planner::on_cloud`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct CloudReport {
    /// `None` if the cloud was accepted; else why it was rejected.
    pub rejected: Option<PlanStatus>,
    /// The fit's result, if a fit ran.
    pub fit: Option<FitResult>,
    /// Time of the fit (ns).
    pub fit_ns: u64,
}

/// The planning cycle's state; see the module docs.
pub struct Planner {
    config: PlannerConfig,
    area: Option<Area>,
    fitter: Option<RiskMapFitter>,
    coeffs: Vec<f64>,
    map: Option<RiskMap>,
    map_state: MapState,
    solver: solve::Solver,
    last_state: Option<VehicleState>,
    fits: u64,
}

impl std::fmt::Debug for Planner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Planner")
            .field("area", &self.area)
            .field("map_state", &self.map_state)
            .field("fits", &self.fits)
            .finish_non_exhaustive()
    }
}

fn finite_state(s: &VehicleState) -> bool {
    s.as_array().iter().all(|v| v.is_finite())
}

impl Planner {
    /// A planner with a validated configuration.
    pub fn new(config: PlannerConfig) -> Result<Self> {
        config.validate()?;
        let solver = solve::Solver::new(&config)?;
        Ok(Self {
            config,
            area: None,
            fitter: None,
            coeffs: Vec::new(),
            map: None,
            map_state: MapState::None,
            solver,
            last_state: None,
            fits: 0,
        })
    }

    /// The configuration in force.
    pub fn config(&self) -> &PlannerConfig {
        &self.config
    }

    /// Number of risk-map fits so far.
    pub fn fits(&self) -> u64 {
        self.fits
    }

    /// The current risk map, if the last cloud was good.
    pub fn map(&self) -> Option<&RiskMap> {
        match self.map_state {
            MapState::Good { .. } => self.map.as_ref(),
            _ => None,
        }
    }

    /// Checks a cloud without copying or allocating: version, finite area, the area
    /// the configuration demands, size limits, every point finite, inside the area and
    /// of a known class.
    pub fn validate_cloud(
        &self,
        header: &CloudHeader,
        points: &[LabeledPoint],
    ) -> std::result::Result<Area, PlanStatus> {
        if header.version != WIRE_VERSION {
            return Err(PlanStatus::VersionMismatch);
        }
        let a = [header.x_min, header.x_max, header.y_min, header.y_max];
        if !a.iter().all(|v| v.is_finite()) {
            return Err(PlanStatus::NonFinite);
        }
        if !(a[0] < a[1] && a[2] < a[3]) {
            return Err(PlanStatus::InvalidArea);
        }
        if let Some(fixed) = self.config.map.area
            && fixed != a
        {
            return Err(PlanStatus::InvalidArea);
        }
        let spacing = self.config.fit.knot_spacing;
        let n1 = ((a[1] - a[0]) / spacing).ceil() + self.config.fit.order[0] as f64;
        let n2 = ((a[3] - a[2]) / spacing).ceil() + self.config.fit.order[1] as f64;
        let too_many = (n1 * n2).partial_cmp(&(self.config.map.max_coefficients as f64));
        if too_many != Some(std::cmp::Ordering::Less) && too_many != Some(std::cmp::Ordering::Equal)
        {
            return Err(PlanStatus::InvalidArea);
        }
        if points.is_empty() {
            return Err(PlanStatus::EmptyCloud);
        }
        if points.len() > self.config.map.max_points || header.num_points != points.len() as u64 {
            return Err(PlanStatus::CloudOverCapacity);
        }
        let (x0, x1, y0, y1) = (a[0] as f32, a[1] as f32, a[2] as f32, a[3] as f32);
        let mut unknown = false;
        for p in points {
            if !(p.x >= x0 && p.x <= x1 && p.y >= y0 && p.y <= y1) {
                // NaN fails every comparison, so it lands here too.
                return Err(PlanStatus::PointsOutsideArea);
            }
            unknown |= self.config.risk.risk_of(p.class).is_none();
        }
        if unknown {
            return Err(PlanStatus::UnknownClass);
        }
        Ok(Area {
            x_min: a[0],
            x_max: a[1],
            y_min: a[2],
            y_max: a[3],
        })
    }

    /// Takes a new cloud: validates it ([`Planner::validate_cloud`]) and refits the map,
    /// warm from the previous coefficients when the area is unchanged. A rejected
    /// cloud makes the map unusable until a good one arrives.
    pub fn on_cloud(&mut self, header: &CloudHeader, points: &[LabeledPoint]) -> CloudReport {
        let area = match self.validate_cloud(header, points) {
            Ok(a) => a,
            Err(status) => {
                self.map_state = MapState::Bad {
                    status,
                    sequence: header.sequence,
                };
                return CloudReport {
                    rejected: Some(status),
                    fit: None,
                    fit_ns: 0,
                };
            }
        };
        let start = Instant::now();
        let result = self.fit(area, points);
        let fit_ns = start.elapsed().as_nanos() as u64;
        match result {
            Ok(fit) => {
                self.map_state = MapState::Good {
                    sequence: header.sequence,
                    timestamp_ns: header.timestamp_ns,
                };
                CloudReport {
                    rejected: None,
                    fit: Some(fit),
                    fit_ns,
                }
            }
            Err(_) => {
                self.map_state = MapState::Bad {
                    status: PlanStatus::FitFailed,
                    sequence: header.sequence,
                };
                CloudReport {
                    rejected: Some(PlanStatus::FitFailed),
                    fit: None,
                    fit_ns,
                }
            }
        }
    }

    fn fit(&mut self, area: Area, points: &[LabeledPoint]) -> Result<FitResult> {
        if self.area != Some(area) || self.fitter.is_none() {
            let fitter = RiskMapFitter::for_area(area, self.config.fit.clone())?;
            self.coeffs = vec![0.0; fitter.num_coefficients()];
            self.map = Some(fitter.to_map(&self.coeffs)?);
            self.fitter = Some(fitter);
            self.area = Some(area);
            self.solver.set_area(area)?;
        }
        let (Some(fitter), Some(map)) = (self.fitter.as_mut(), self.map.as_mut()) else {
            return Err(Error::InvalidInput("no fitter".into()));
        };
        let risk = &self.config.risk;
        let iter = points.iter().map(|p| {
            (
                DVec2::new(p.x as f64, p.y as f64),
                risk.risk_of(p.class).unwrap_or(0.0),
            )
        });
        let result = fitter.fit(iter, &mut self.coeffs);
        self.fits += 1;
        match result.status {
            FitStatus::Converged
            | FitStatus::MaxIterations
            | FitStatus::TimeLimit
            | FitStatus::NoData => {
                if !self.coeffs.iter().all(|c| c.is_finite()) {
                    self.coeffs.fill(0.0);
                    return Err(Error::InvalidInput("non-finite coefficients".into()));
                }
                map.set_coefficients(&self.coeffs)?;
                Ok(result)
            }
            FitStatus::NumericalError | FitStatus::InvalidInput => {
                self.coeffs.fill(0.0);
                Err(Error::InvalidInput(format!(
                    "fit ended with {:?}",
                    result.status
                )))
            }
        }
    }

    /// Plans for `state` and writes the answer into `out` (status, stage, costs, nodes,
    /// the state's sequence and timestamp, the cloud's sequence, iterations and the
    /// fit/OCP timings). Never panics on input, never writes NaN. The daemon fills the
    /// remaining fields (trajectory sequence, boot id, counters, receive and cycle time).
    pub fn plan(
        &mut self,
        state: &VehicleState,
        budget: Duration,
        out: &mut Trajectory,
    ) -> SolveReport {
        self.plan_inner(state, budget, out, true)
    }

    /// Plans again from the last good state (the fixed-rate timer); `None` if there is
    /// none yet.
    pub fn replan(&mut self, budget: Duration, out: &mut Trajectory) -> Option<SolveReport> {
        let state = self.last_state?;
        Some(self.plan_inner(&state, budget, out, false))
    }

    fn plan_inner(
        &mut self,
        state: &VehicleState,
        budget: Duration,
        out: &mut Trajectory,
        check_order: bool,
    ) -> SolveReport {
        reset(out);
        out.state_sequence = state.sequence;
        out.state_timestamp_ns = state.timestamp_ns;
        out.cloud_sequence = match self.map_state {
            MapState::Good { sequence, .. } | MapState::Bad { sequence, .. } => sequence,
            MapState::None => 0,
        };
        let status = self.check_state(state, check_order);
        if let Some(status) = status {
            let from = if finite_state(state) && state.version == WIRE_VERSION {
                state.as_array()
            } else {
                self.last_state.map(|s| s.as_array()).unwrap_or([0.0; 5])
            };
            return self.fallback(status, &from, out);
        }
        // The state is good and newer than the last one: it becomes the last state.
        let previous = self.last_state.replace(*state);
        let dt = previous
            .map(|p| state.timestamp_ns.saturating_sub(p.timestamp_ns) as f64 * 1e-9)
            .unwrap_or(0.0);
        let x0 = state.as_array();
        let map_status = match self.map_state {
            MapState::None => Some(PlanStatus::NoCloud),
            MapState::Bad { status, .. } => Some(status),
            MapState::Good { timestamp_ns, .. } => {
                let age = state.timestamp_ns.saturating_sub(timestamp_ns);
                (age > self.config.max_cloud_age_ns()).then_some(PlanStatus::StaleCloud)
            }
        };
        if let Some(status) = map_status {
            self.solver.forget();
            return self.fallback(status, &x0, out);
        }
        if !self.solver.accepts(&x0) {
            self.solver.forget();
            return self.fallback(PlanStatus::InvalidState, &x0, out);
        }
        let Some(map) = self.map.as_ref() else {
            return self.fallback(PlanStatus::NoCloud, &x0, out);
        };
        let report = self.solver.solve(map, x0, dt, budget, out);
        if !out.is_finite() || !report.status.is_planned() {
            let status = if report.status.is_planned() {
                PlanStatus::SolverFailed
            } else {
                report.status
            };
            self.solver.forget();
            let mut r = self.fallback(status, &x0, out);
            r.ocp1_ns = report.ocp1_ns;
            r.ocp2_ns = report.ocp2_ns;
            r.iterations = report.iterations;
            return r;
        }
        report
    }

    /// `Some(status)` if the state cannot be planned on.
    fn check_state(&self, state: &VehicleState, check_order: bool) -> Option<PlanStatus> {
        if state.version != WIRE_VERSION {
            return Some(PlanStatus::VersionMismatch);
        }
        if !finite_state(state) {
            return Some(PlanStatus::NonFinite);
        }
        if let Some(last) = &self.last_state
            && check_order
            && (state.sequence <= last.sequence || state.timestamp_ns <= last.timestamp_ns)
        {
            return Some(PlanStatus::StateOutOfOrder);
        }
        None
    }

    fn fallback(&self, status: PlanStatus, x0: &[f64; 5], out: &mut Trajectory) -> SolveReport {
        fallback::write(&self.config, x0, out);
        out.status = status.code();
        out.stage = stage::FALLBACK;
        SolveReport {
            status,
            ..SolveReport::default()
        }
    }
}

/// Zeroes the numeric part of `out` (the arrays past the valid count must be zero).
fn reset(out: &mut Trajectory) {
    let keep = (out.sequence, out.boot_id);
    *out = Trajectory::default();
    (out.sequence, out.boot_id) = keep;
}

#[cfg(test)]
mod tests;
