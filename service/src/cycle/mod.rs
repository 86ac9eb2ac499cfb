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
//! state (or from the last planned state if the state itself is unusable, or from the
//! origin at rest if there is none).
//!
//! A bad input changes nothing else:
//! - A **rejected cloud** (any [`Planner::validate_cloud`] status, or a failed fit)
//!   is answered once: the next trajectory carries its status and its sequence in
//!   `cloud_sequence` (a fallback). The last good map stays in use, so the trajectory
//!   after that is planned on it again (warm). Before the first good cloud every
//!   state is answered with the last rejection's status (else [`PlanStatus::NoCloud`]).
//! - A **rejected state** (version, non-finite, out of order, [`PlanStatus::InvalidState`])
//!   does not become the planner's reference state and does not touch the warm start.
//!   Only a state that is planned on becomes the reference ("last planned state"):
//!   the state order, the warm start's time shift and the timer's replan use it. So
//!   a state whose timestamp is absurd (far in the future) is answered with
//!   [`PlanStatus::StaleCloud`] and cannot block the states after it.
//!
//! # Time and sequence numbers
//! Timestamps (the vehicle's clock) order the inputs; sequence numbers only identify
//! them (echoed in the answer) and count losses. A publisher that restarts its
//! sequence numbers is served normally.
//! - A state is [`PlanStatus::StateOutOfOrder`] if its timestamp is not newer than the
//!   last planned state's (equal = a duplicate).
//! - A map is usable for a state if `|state ts - cloud ts| <= max_cloud_age` (else
//!   [`PlanStatus::StaleCloud`]): a cloud from the future is as suspect as an old one.
//! - A cloud whose timestamp is not newer than the map's cloud is rejected with
//!   [`PlanStatus::StaleCloud`] (reordered, duplicate or replayed delivery, a stamp
//!   of 0), however old it is, and the map stays in use.
//! - A cloud from the future (a corrupt timestamp, or the vehicle's clock jumped) is
//!   taken: the planner cannot tell the two apart before the next state. States
//!   more than `max_cloud_age` older than it are answered with
//!   [`PlanStatus::StaleCloud`]. Once a state that passed its checks was more than
//!   `max_cloud_age` older than the map, the vehicle's clock says the map's stamp is
//!   the corrupt one: the next cloud is no longer ordered against it
//!   ([`Planner::order_timestamp`]), so a cloud with a sane time replaces it and a
//!   corrupt stamp cannot lock the map. A cloud taken that is more than
//!   `max_cloud_age` older than the last planned state resets the reference state
//!   (and the warm start) for the same reason.
//!
//! # State bounds ([`PlanStatus::InvalidState`])
//! Position inside the map area shrunk by the body length, steering angle inside the
//! steering bounds, `|phi| <= MAX_ABS_YAW`, speed `<= cycle.max_speed`. A speed in
//! `[-SPEED_TOLERANCE, 0)` (estimator noise at standstill) is planned from `v = 0`;
//! a more negative speed is invalid (the car model drives forwards only).

// The fit thread serves the daemon (and the tests); a library build without it keeps
// the code, unused.
#[cfg_attr(not(feature = "daemon"), allow(dead_code))]
pub(crate) mod background;
mod config;
mod fallback;
mod map_fit;
mod motion;
mod solve;

use std::time::Duration;

use riskplan_types::scenario::Area;
use riskplan_types::wire::{
    self, CloudHeader, LabeledPoint, PlanStatus, ReferenceLineStatus, Trajectory, VehicleState,
    WIRE_VERSION, stage,
};

pub use background::{FIT_THREAD_NAME, FIT_THREAD_NICE};
pub use config::{
    CycleConfig, DEFAULT_FIT_YIELD_MS, FitPriority, HorizonConfig, MAX_SPIN_US, MapConfig,
    PlannerConfig, RiskClass, RiskConfig, RiskTable, ServiceConfig, VehicleConfig,
};
pub(crate) use map_fit::{FitOutcome, FittedMap, MapFitter};
pub use motion::CloudMotion;
pub use solve::{CycleWork, SolveReport};

use crate::ocp::{DEFAULT_OFFSET_CAP, ReferenceLine};
use crate::risk_map::{FitResult, MovingRisk, RiskMap, SceneRisk};
use crate::{Error, Result};

/// Largest |yaw| (rad) a state may carry (an unwrapped yaw of ~1600 turns); beyond it
/// the angle's resolution is too coarse to plan on.
pub const MAX_ABS_YAW: f64 = 1e4;

/// Largest |coordinate| (m) of a cloud's area: the points are f32, which resolve
/// 6 cm there.
pub const MAX_ABS_COORDINATE: f64 = 1e6;

/// Negative speeds down to this (m/s) are taken as standstill noise and planned from 0.
pub const SPEED_TOLERANCE: f64 = 0.1;

/// The cloud the map was fitted from.
#[derive(Debug, Clone, Copy, PartialEq)]
struct GoodMap {
    sequence: u64,
    timestamp_ns: u64,
}

/// The newest cloud rejected since the map's cloud.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Rejection {
    status: PlanStatus,
    sequence: u64,
    /// True once a trajectory carried the status.
    reported: bool,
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
    /// The area of the map in use.
    area: Option<Area>,
    /// The inline fitter of [`Planner::on_cloud`].
    map_fitter: MapFitter,
    /// The map a refit is written into (the one it replaced, recycled), so a steady
    /// stream of clouds allocates nothing and the cycle thread only swaps maps.
    spare: Option<Box<RiskMap>>,
    map: Option<RiskMap>,
    /// The moving objects of the map's cloud (none: a static scene).
    moving: Option<MovingRisk>,
    good: Option<GoodMap>,
    rejected: Option<Rejection>,
    solver: solve::Solver,
    /// The last planned state (the reference for order, warm shift and the timer).
    last_state: Option<VehicleState>,
    /// The newest good state answered while there was no map yet (`NoCloud`, or a
    /// rejected first cloud's status): the timer plans it once a map is in use (cleared
    /// when a state is planned).
    waiting_state: Option<VehicleState>,
    /// A state that passed its checks was more than `max_cloud_age` older than the map
    /// in use: the vehicle's clock says the map's stamp is from the future (cleared
    /// when a map is installed).
    map_ahead: bool,
    fits: u64,
    /// Positions, risks and velocities of the cloud whose map is in use.
    motion: CloudMotion,
    /// Points of the reference line in use (0: none).
    line_points: usize,
}

impl std::fmt::Debug for Planner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Planner")
            .field("area", &self.area)
            .field("good", &self.good)
            .field("rejected", &self.rejected)
            .field("fits", &self.fits)
            .finish_non_exhaustive()
    }
}

fn finite_state(s: &VehicleState) -> bool {
    s.as_array().iter().all(|v| v.is_finite()) && s.v_ref.is_finite()
}

impl Planner {
    /// A planner with a validated configuration.
    pub fn new(config: PlannerConfig) -> Result<Self> {
        config.validate()?;
        let solver = solve::Solver::new(&config)?;
        let map_fitter = MapFitter::new(&config);
        Ok(Self {
            config,
            area: None,
            map_fitter,
            spare: None,
            map: None,
            moving: None,
            good: None,
            rejected: None,
            solver,
            last_state: None,
            waiting_state: None,
            map_ahead: false,
            fits: 0,
            motion: CloudMotion::default(),
            line_points: 0,
        })
    }

    /// Applies a reference-line message from the next cycle on: its line, or none for
    /// `count = 0` ([`wire::ReferenceLine::check`], then the line is built). A refused
    /// message changes nothing and returns why. The warm start stays.
    pub fn set_reference_line(&mut self, msg: &wire::ReferenceLine) -> ReferenceLineStatus {
        let status = msg.check();
        match status {
            ReferenceLineStatus::Cleared => {
                self.solver.set_reference_line(None);
                self.line_points = 0;
            }
            ReferenceLineStatus::Accepted => {
                // `check` leaves only a line that turns straight back to refuse
                match ReferenceLine::new(msg.line_points(), DEFAULT_OFFSET_CAP) {
                    Ok(line) => self.solver.set_reference_line(Some(line)),
                    Err(_) => return ReferenceLineStatus::Degenerate,
                }
                self.line_points = msg.line_points().len();
            }
            refused => return refused,
        }
        status
    }

    /// Points of the reference line in use (0: none).
    pub fn reference_line_points(&self) -> usize {
        self.line_points
    }

    /// The configuration in force.
    pub fn config(&self) -> &PlannerConfig {
        &self.config
    }

    /// Number of risk-map fits so far.
    pub fn fits(&self) -> u64 {
        self.fits
    }

    /// The risk map in use (from the last good cloud), if any.
    pub fn map(&self) -> Option<&RiskMap> {
        self.good.and(self.map.as_ref())
    }

    /// Sequence number of the cloud the map in use was fitted from.
    pub fn map_sequence(&self) -> Option<u64> {
        self.good.map(|g| g.sequence)
    }

    /// The last planned state (the reference for the state order and the warm start).
    pub fn last_planned_state(&self) -> Option<&VehicleState> {
        self.last_state.as_ref()
    }

    /// The points of the cloud whose map is in use, with their velocities and risk
    /// values ([`CloudMotion`]); `None` before the first map. Updated with the map
    /// (a rejected cloud changes neither).
    pub fn cloud_motion(&self) -> Option<&CloudMotion> {
        self.good.and(Some(&self.motion))
    }

    /// The desired speed (m/s) of the last planned state: its `v_ref` when given,
    /// else its own speed ([`VehicleState::desired_speed`]); `None` before a state
    /// was planned. Inside a cycle, `state.desired_speed()` of the state being planned
    /// is the same value.
    pub fn desired_speed(&self) -> Option<f64> {
        self.last_state.map(|s| s.desired_speed())
    }

    /// Checks a cloud without copying or allocating, in this order: version
    /// ([`PlanStatus::VersionMismatch`]), newer than the map's cloud
    /// ([`PlanStatus::StaleCloud`], see the module docs), finite area
    /// ([`PlanStatus::NonFinite`]), a non-empty area within [`MAX_ABS_COORDINATE`]
    /// that the configuration allows and whose coefficient count fits
    /// ([`PlanStatus::InvalidArea`]), at least one point
    /// ([`PlanStatus::EmptyCloud`]), at most `max_points` and `num_points` equal to the
    /// slice length ([`PlanStatus::CloudOverCapacity`]), every point finite and inside
    /// the area, boundary included, with a finite velocity of at most
    /// [`riskplan_types::wire::MAX_POINT_SPEED`] ([`PlanStatus::PointsOutsideArea`]), every class id
    /// in the risk table ([`PlanStatus::UnknownClass`]). `reserved` is ignored.
    pub fn validate_cloud(
        &self,
        header: &CloudHeader,
        points: &[LabeledPoint],
    ) -> std::result::Result<Area, PlanStatus> {
        validate_cloud(&self.config, self.order_timestamp(), header, points)
    }

    /// Timestamp (ns) of the cloud the map in use was fitted from.
    pub fn map_timestamp(&self) -> Option<u64> {
        self.good.map(|g| g.timestamp_ns)
    }

    /// The timestamp a new cloud must be newer than: the map's, unless a state said
    /// it is from the future (a state that passed its checks was more than
    /// `max_cloud_age` older than it), i.e. the map's own stamp is corrupt; then
    /// `None`, so that a cloud with a sane stamp replaces it. See the module docs.
    pub fn order_timestamp(&self) -> Option<u64> {
        self.map_timestamp().filter(|_| !self.map_ahead)
    }

    /// Takes a new cloud: validates it ([`Planner::validate_cloud`]) and refits the map
    /// inline, warm from the previous coefficients when the area is unchanged. A
    /// rejected cloud (or a failed fit) leaves the map in use untouched; the next
    /// trajectory reports it (see the module docs). The daemon's fit thread does the
    /// same ([`background`]), and [`Planner::apply_background`] applies its outcome.
    pub fn on_cloud(&mut self, header: &CloudHeader, points: &[LabeledPoint]) -> CloudReport {
        let outcome = self.take_cloud(header, points, || (0, 0));
        self.apply_background(outcome, points)
    }

    /// The inline fit: validates and fits a cloud on this thread, as the fit thread
    /// would (`counters` reads this thread's allocation counters for the zero-copy
    /// check); apply the outcome with [`Planner::apply_background`].
    pub fn take_cloud(
        &mut self,
        header: &CloudHeader,
        points: &[LabeledPoint],
        counters: fn() -> (u64, u64),
    ) -> background::CloudOutcome {
        let spare = std::mem::take(&mut self.spare);
        let map_timestamp = self.order_timestamp();
        background::process_cloud(
            &self.config,
            &mut self.map_fitter,
            *header,
            map_timestamp,
            points,
            spare,
            counters,
        )
    }

    /// Takes the outcome of fitting the cloud of `header` (validated by
    /// [`Planner::validate_cloud`] against this planner, with no other cloud taken
    /// since): installs the map, or records a failed fit as the cloud's rejection.
    pub fn apply_fit(&mut self, header: &CloudHeader, outcome: FitOutcome) -> CloudReport {
        self.fits += u64::from(outcome.fit.is_some());
        let fit_ns = outcome.fit_ns;
        let installed = outcome.map.and_then(|m| self.install_map(outcome.area, m));
        if installed.is_ok() {
            self.moving = outcome.moving;
        }
        if installed.is_err() {
            let mut report = self.reject_cloud(PlanStatus::FitFailed, header.sequence);
            report.fit_ns = fit_ns;
            return report;
        }
        self.good = Some(GoodMap {
            sequence: header.sequence,
            timestamp_ns: header.timestamp_ns,
        });
        self.rejected = None;
        self.map_ahead = false;
        let max_age = self.config.max_cloud_age_ns();
        if self
            .last_state
            .is_some_and(|s| s.timestamp_ns.saturating_sub(header.timestamp_ns) > max_age)
        {
            self.last_state = None;
            self.solver.forget();
        }
        CloudReport {
            rejected: None,
            fit: outcome.fit,
            fit_ns,
        }
    }

    /// Takes what the background fit thread made of a cloud ([`background`]):
    /// installs its map, or records its rejection. `points` are the cloud's points
    /// (still held in place): with the map, their positions, risks and velocities
    /// become [`Planner::cloud_motion`].
    pub fn apply_background(
        &mut self,
        outcome: background::CloudOutcome,
        points: &[LabeledPoint],
    ) -> CloudReport {
        match outcome.fit {
            Ok(fit) => {
                let h = outcome.header;
                let report = self.apply_fit(&h, fit);
                if report.rejected.is_none() {
                    self.motion
                        .fill(points, &self.config.risk, h.sequence, h.timestamp_ns);
                }
                report
            }
            Err(status) => {
                if outcome.spare.is_some() {
                    self.spare = outcome.spare;
                }
                self.reject_cloud(status, outcome.header.sequence)
            }
        }
    }

    /// Records a rejected cloud (answered once by the next trajectory).
    pub fn reject_cloud(&mut self, status: PlanStatus, sequence: u64) -> CloudReport {
        self.rejected = Some(Rejection {
            status,
            sequence,
            reported: false,
        });
        CloudReport {
            rejected: Some(status),
            fit: None,
            fit_ns: 0,
        }
    }

    /// The map a background fit writes its refit into (the map the last refit
    /// replaced, kept by [`Planner::apply_fit`], so a steady stream of clouds allocates
    /// nothing); `None` before the second fit of an area.
    pub fn take_spare(&mut self) -> Option<Box<RiskMap>> {
        self.spare.take()
    }

    /// True when `state` has no map to be planned on (none yet, or too old for it):
    /// the daemon then waits for a fit in flight instead of answering with a fallback.
    pub fn needs_map(&self, state: &VehicleState) -> bool {
        self.good.is_none_or(|g| {
            state.timestamp_ns.abs_diff(g.timestamp_ns) > self.config.max_cloud_age_ns()
        })
    }

    /// Installs a fitted map. A new area gets a new solver (the warm start is lost);
    /// coefficients must be for the area of the map in use.
    fn install_map(&mut self, area: Area, map: FittedMap) -> Result<()> {
        match map {
            FittedMap::Refit(mut new) => match self.map.as_mut() {
                Some(m) if self.area == Some(area) => {
                    // The tables were built on the fit's thread: a swap, and the map it
                    // replaces is the next refit's spare.
                    std::mem::swap(m, &mut *new);
                    self.spare = Some(new);
                    Ok(())
                }
                _ => Err(Error::InvalidInput(
                    "a refit for an area without a map".into(),
                )),
            },
            FittedMap::New(map) => {
                let solver = self.solver.build(area)?;
                self.map = Some(*map);
                self.area = Some(area);
                self.spare = None;
                self.solver.install(solver);
                Ok(())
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

    /// The converged solve of what [`Planner::plan`] would solve now: the same map,
    /// state and warm start, with as many SQP iterations as a cold solve may take, no
    /// time budget and the cold termination tests only (no warm test on the predicted
    /// decrease: `warm_tol_j1 = warm_tol_j2 = 0`), written into `out`. The planner is
    /// left as it was: its next `plan` is unchanged. For benchmarks that judge the default iteration budget
    /// against convergence (`riskplan bench`).
    #[doc(hidden)]
    pub fn plan_converged(&mut self, state: &VehicleState, out: &mut Trajectory) -> SolveReport {
        self.plan_reference(solve::Reference::Converged, state, out)
    }

    /// [`Planner::plan_converged`] that keeps the warm termination tests: the plan
    /// without the warm iteration cap and the time budget.
    #[cfg(test)]
    pub(crate) fn plan_uncapped(
        &mut self,
        state: &VehicleState,
        out: &mut Trajectory,
    ) -> SolveReport {
        self.plan_reference(solve::Reference::Uncapped, state, out)
    }

    fn plan_reference(
        &mut self,
        reference: solve::Reference,
        state: &VehicleState,
        out: &mut Trajectory,
    ) -> SolveReport {
        let kept = (self.last_state, self.waiting_state, self.map_ahead);
        let snap = self.solver.snapshot();
        self.solver.reference = Some(reference);
        let r = self.plan_inner(state, Duration::from_secs(3600), out, true);
        self.solver.reference = None;
        self.solver.restore(snap);
        (self.last_state, self.waiting_state, self.map_ahead) = kept;
        r
    }

    /// Plans again from the last planned state (the fixed-rate timer), or from the
    /// newest state that came before the first map; `None` if there is neither.
    pub fn replan(&mut self, budget: Duration, out: &mut Trajectory) -> Option<SolveReport> {
        let state = self.last_state.or(self.waiting_state)?;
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
        out.cloud_sequence = self.good.map_or(0, |g| g.sequence);
        if let Some(status) = self.check_state(state, check_order) {
            let from = if finite_state(state) && state.version == WIRE_VERSION {
                state.as_array()
            } else {
                self.last_state.map(|s| s.as_array()).unwrap_or([0.0; 5])
            };
            return self.fallback(status, &from, out);
        }
        if self.good.is_some_and(|g| {
            g.timestamp_ns.saturating_sub(state.timestamp_ns) > self.config.max_cloud_age_ns()
        }) {
            self.map_ahead = true;
        }
        let mut x0 = state.as_array();
        x0[3] = x0[3].max(0.0);
        // A cloud rejected since the map's: answered once (always, if there is no map).
        if let Some(r) = self.rejected.as_mut()
            && (!r.reported || self.good.is_none())
        {
            r.reported = true;
            if self.good.is_none() {
                // No map at all yet: the state waits for one, as with `NoCloud`.
                self.waiting_state = Some(*state);
            }
            out.cloud_sequence = r.sequence;
            let status = r.status;
            return self.fallback(status, &x0, out);
        }
        let Some(good) = self.good else {
            self.waiting_state = Some(*state);
            return self.fallback(PlanStatus::NoCloud, &x0, out);
        };
        if state.timestamp_ns.abs_diff(good.timestamp_ns) > self.config.max_cloud_age_ns() {
            return self.fallback(PlanStatus::StaleCloud, &x0, out);
        }
        if !self.solver.accepts(&x0) {
            return self.fallback(PlanStatus::InvalidState, &x0, out);
        }
        let Some(map) = self.map.as_ref() else {
            self.waiting_state = Some(*state);
            return self.fallback(PlanStatus::NoCloud, &x0, out);
        };
        // The state is planned on: it becomes the reference.
        self.waiting_state = None;
        let previous = self.last_state.replace(*state);
        let dt = previous
            .map(|p| state.timestamp_ns.saturating_sub(p.timestamp_ns) as f64 * 1e-9)
            .unwrap_or(0.0);
        // the moving objects are predicted from their cloud's stamp
        let age = (state.timestamp_ns as f64 - good.timestamp_ns as f64) * 1e-9;
        let scene = SceneRisk::new(map, self.moving.as_ref(), age);
        // the drive objective tracks this state's desired speed (validated with the
        // state: finite, 0..max_speed, so the setter cannot refuse it)
        if self.solver.set_v_ref(state.desired_speed()).is_err() {
            return self.fallback(PlanStatus::InvalidState, &x0, out);
        }
        let report = self.solver.solve(&scene, x0, dt, budget, out);
        if !out.is_finite() || !report.status.is_planned() {
            let status = if report.status.is_planned() {
                PlanStatus::SolverFailed
            } else {
                report.status
            };
            tracing::warn!(
                state = ?state.as_array(),
                sequence = state.sequence,
                ?status,
                iterations = ?report.iterations,
                "solve failed: answered with the fallback"
            );
            self.solver.forget();
            let mut r = self.fallback(status, &x0, out);
            // the failed solve's work and start, for the logs and benchmarks
            r.ocp1_ns = report.ocp1_ns;
            r.ocp2_ns = report.ocp2_ns;
            r.iterations = report.iterations;
            r.warm = report.warm;
            r.work = report.work;
            return r;
        }
        report
    }

    /// `Some(status)` if the state cannot be planned on, whatever the map.
    fn check_state(&self, state: &VehicleState, check_order: bool) -> Option<PlanStatus> {
        if state.version != WIRE_VERSION {
            return Some(PlanStatus::VersionMismatch);
        }
        if !finite_state(state) {
            return Some(PlanStatus::NonFinite);
        }
        if let Some(last) = &self.last_state
            && check_order
            && state.timestamp_ns <= last.timestamp_ns
        {
            return Some(PlanStatus::StateOutOfOrder);
        }
        let v = &self.config.vehicle;
        let inside = state.delta >= v.steer_min && state.delta <= v.steer_max;
        if !inside
            || state.v < -SPEED_TOLERANCE
            || state.v > self.config.cycle.max_speed
            || state.phi.abs() > MAX_ABS_YAW
            || state.v_ref > self.config.cycle.max_speed
        {
            return Some(PlanStatus::InvalidState);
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

/// [`Planner::validate_cloud`] for a planner whose clouds must be newer than
/// `map_timestamp_ns` ([`Planner::order_timestamp`]; what the background fit thread
/// runs, with the stamp taken when the cloud was submitted).
pub fn validate_cloud(
    config: &PlannerConfig,
    map_timestamp_ns: Option<u64>,
    header: &CloudHeader,
    points: &[LabeledPoint],
) -> std::result::Result<Area, PlanStatus> {
    if header.version != WIRE_VERSION {
        return Err(PlanStatus::VersionMismatch);
    }
    if map_timestamp_ns.is_some_and(|g| header.timestamp_ns <= g) {
        return Err(PlanStatus::StaleCloud);
    }
    let a = [header.x_min, header.x_max, header.y_min, header.y_max];
    if !a.iter().all(|v| v.is_finite()) {
        return Err(PlanStatus::NonFinite);
    }
    if !(a[0] < a[1] && a[2] < a[3]) || a.iter().any(|v| v.abs() > MAX_ABS_COORDINATE) {
        return Err(PlanStatus::InvalidArea);
    }
    if let Some(fixed) = config.map.area
        && fixed != a
    {
        return Err(PlanStatus::InvalidArea);
    }
    let spacing = config.fit.knot_spacing;
    let n1 = ((a[1] - a[0]) / spacing).ceil() + config.fit.order[0] as f64;
    let n2 = ((a[3] - a[2]) / spacing).ceil() + config.fit.order[1] as f64;
    // An overflow to infinity (a huge area) is refused too.
    if n1 * n2 > config.map.max_coefficients as f64 {
        return Err(PlanStatus::InvalidArea);
    }
    if points.is_empty() {
        return Err(PlanStatus::EmptyCloud);
    }
    if points.len() > config.map.max_points || header.num_points != points.len() as u64 {
        return Err(PlanStatus::CloudOverCapacity);
    }
    // Rounding to f32 is monotonic: a point inside the area in f64 is inside in f32.
    let (x0, x1, y0, y1) = (a[0] as f32, a[1] as f32, a[2] as f32, a[3] as f32);
    let mut unknown = false;
    for p in points {
        if !(p.x >= x0 && p.x <= x1 && p.y >= y0 && p.y <= y1 && p.velocity_is_valid()) {
            // NaN fails every comparison, so it lands here too; so does a velocity
            // that is not finite or faster than `wire::MAX_POINT_SPEED`.
            return Err(PlanStatus::PointsOutsideArea);
        }
        unknown |= config.risk.risk_of(p.class).is_none();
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

/// Zeroes the numeric part of `out` (the arrays past the valid count must be zero).
fn reset(out: &mut Trajectory) {
    let keep = (out.sequence, out.boot_id);
    *out = Trajectory::default();
    (out.sequence, out.boot_id) = keep;
}

#[cfg(test)]
mod tests;
