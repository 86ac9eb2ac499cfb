//! The two-level optimal control problem of the paper (Sec. III-B), discretised by
//! direct multiple shooting.
//!
//! # Discretisation
//! `[0, t_final]` is split into `N` shooting intervals of length `h = t_final / N`;
//! the controls `u_k = (a_k, delta_s_k)` are constant on interval `k`. The decision
//! vector is `w = (x_0, u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N)` (length `7N + 5`);
//! node `k`'s state starts at index `7k`, its control at `7k + 5`. The end state of
//! interval `k` is `F(x_k, u_k)`, `S` RK4 substeps of length `h_s = h / S`
//! ([`crate::model`]); the defects `F(x_k, u_k) - x_{k+1}` must vanish.
//!
//! # Quadrature of J1 (eq. 17)
//! `J1 = int (v risk)^2 dt` is sampled at every RK substep point `t_k + j h_s`
//! (`j = 0..S-1` on interval `k`, plus the final node) and summed with the weights of
//! the composite trapezoidal rule on that uniform grid (`h_s / 2` at `t = 0` and at
//! `t_final`, `h_s` elsewhere). The number of substeps is chosen so that the samples
//! are never further apart than `max_sample_spacing` (default 0.25 m, half the 0.5 m
//! knot spacing of the default risk map, [`crate::risk_map::DEFAULT_KNOT_SPACING`]) at the design top speed
//! `v_top = v_0 + max(a_max, 0) t_final`:
//! `S = max(2, ceil(v_top h / max_sample_spacing))`.
//!
//! # The ego's body
//! The running cost is the mean of `(v risk(p_b))^2` over `body_points` points
//! `p_b = (x, y) + s_b (cos phi, sin phi)` evenly spaced on the body's centre line
//! from the rear axle (`s = 0`) to the front bumper (`s = length - rear_overhang`).
//! With the objects of the map inflated by half the ego's width this keeps the whole
//! footprint out of objects (the footprint test of the SQP module judges). Each
//! (sample, body point) pair is one residual `r = sqrt(w_j / n_b) v risk(p_b)`, so
//! `J1 = r^T r`.
//!
//! # Moving objects (issue #22)
//! When the map has moving objects ([`crate::risk_map::RiskField::moving`]), every
//! (sample, body point) pair gets a second residual
//! `sqrt(w_j / n_b) (v + v_e) risk_m(p_b, t_j)` right after the sample's static ones
//! (so a sample has `2 n_b` rows), with `t_j = k h + j h_s` the sample's time and `v_e`
//! the exposure speed ([`crate::risk_map::MovingRiskSettings::exposure_speed`]): a
//! standing ego in a moving object's predicted path pays, while static risk keeps the
//! paper's `v risk`. Without moving objects nothing is evaluated or allocated for
//! them, and J1, its residuals and their order are the paper's, bit for bit.
//!
//! # Outside the area
//! The risk map clamps its argument to its area (constant continuation). In addition
//! the nodes' positions are bounded to the area shrunk by `position_margin` (default
//! the body length), so planned paths stay inside the map.
//!
//! # J2
//! The paper's `J2 = sum_k h delta_s_k^2` (exact for piecewise-constant controls, eq.
//! 20) or the drive objective with speed tracking and, given a reference line, a
//! lateral offset: see [`objective`] and [`reference_line`].

use glam::DVec2;
use riskplan_types::scenario::{Area, Scenario, Vehicle};

use crate::model::{CarModel, Control, NU, NX, NXU, Sens, State, sens_identity};
use crate::risk_map::RiskField;
use crate::{Error, Result};
#[cfg(test)]
use moving::{BodyDisc, body_near};
use moving::{MovingPass, moving_cost, moving_residuals};

mod curvature;
mod moving;
mod objective;
mod reference_line;
mod trajectory;
mod trial;
pub(crate) use curvature::Block as CurvatureBlock;
pub use objective::{
    DEFAULT_LATERAL_WEIGHT, DriveWeights, J2Objective, J2Term, LateralTerm, Objective,
};
pub use reference_line::{DEFAULT_OFFSET_CAP, ReferenceLine};
pub use trajectory::{Stage, Trajectory};

/// Box bounds of the OCP (eq. 18, `v >= 0`, and the shrunk area for positions).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    /// Acceleration `[min, max]` (m/s^2).
    pub accel: [f64; 2],
    /// Steering command `[min, max]` (rad).
    pub steer: [f64; 2],
    /// Node x position `[min, max]` (m).
    pub x: [f64; 2],
    /// Node y position `[min, max]` (m).
    pub y: [f64; 2],
    /// Lower speed bound (m/s), 0.
    pub v_min: f64,
}

impl Bounds {
    /// How far (m) position `(x, y)` lies outside the node position bounds; negative
    /// inside, by the distance to the nearest bound.
    pub fn position_excess_at(&self, x: f64, y: f64) -> f64 {
        (self.x[0] - x)
            .max(x - self.x[1])
            .max(self.y[0] - y)
            .max(y - self.y[1])
    }
}

/// The discretised two-level OCP of one scenario: model, bounds, horizon, quadrature.
#[derive(Debug, Clone, PartialEq)]
pub struct OcpProblem {
    /// Scenario name (for output files).
    pub name: String,
    /// The car.
    pub model: CarModel,
    /// Vehicle data (body size, overhang, control bounds).
    pub vehicle: Vehicle,
    /// The risk map's area.
    pub area: Area,
    /// The scenario's initial state.
    pub x0: State,
    t_final: f64,
    intervals: usize,
    epsilon: Option<f64>,
    body_points: usize,
    max_sample_spacing: f64,
    position_margin: f64,
    /// J2 (see [`objective`]).
    objective: J2Objective,
    /// The drive objective's reference speed (m/s); `None` = `x0`'s speed.
    v_ref: Option<f64>,
    /// The drive objective's reference line (`None`: no lateral term).
    reference_line: Option<ReferenceLine>,
    /// `w_lat` of the lateral term (1/m^2).
    lateral_weight: f64,
}

/// One sample of the J1 quadrature: which interval, which substep, its weight (s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Interval index `k` (`N` for the final node).
    pub interval: usize,
    /// Substep index `j` within the interval (0 = the node itself).
    pub substep: usize,
    /// Quadrature weight (s).
    pub weight: f64,
}

/// Everything the SQP needs from one point `w`: defects with their sensitivities and
/// the J1 residuals with their Jacobian rows.
#[derive(Debug, Clone, Default)]
pub struct Linearization {
    /// `F(x_k, u_k) - x_{k+1}`, 5 per interval.
    pub defects: Vec<f64>,
    /// `d F(x_k, u_k) / d (x_k, u_k)` per interval.
    pub sens: Vec<Sens>,
    /// J1 residuals (`J1 = r^T r`).
    pub r: Vec<f64>,
    /// Jacobian row of each residual w.r.t. its interval's `(x_k, u_k)` (for the final
    /// node: w.r.t. `x_N`, last two entries 0).
    pub jr: Vec<[f64; NXU]>,
    /// J1 at `w`.
    pub j1: f64,
    /// J2 at `w`.
    pub j2: f64,
    /// Residuals per sample: the body points, twice that with moving objects (see the
    /// module docs); the rows of sample `i` are `i q .. (i + 1) q`.
    per_sample: usize,
    /// Seconds spent integrating with sensitivities.
    pub sens_time: f64,
    /// Seconds spent evaluating the risk map.
    pub risk_time: f64,
    /// Scratch: state, sensitivity and `(sin phi, cos phi)` at each substep point of
    /// one interval.
    path: Vec<(State, Sens, (f64, f64))>,
    /// Scratch of [`OcpProblem::simulate_linearize`]: the simulated node states.
    nodes: Vec<State>,
}

impl Linearization {
    /// J1 residuals per sample (the body points; twice that with moving objects): the
    /// rows of sample `i` are `i q .. (i + 1) q`.
    pub fn residuals_per_sample(&self) -> usize {
        self.per_sample
    }
}

/// J1, J2 and the defects' norms at a point (no derivatives).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Evaluation {
    /// J1 (eq. 17, by the quadrature above).
    pub j1: f64,
    /// J2 (eq. 20).
    pub j2: f64,
    /// Sum of absolute defects (m, rad, m/s).
    pub defect_l1: f64,
    /// Largest absolute defect.
    pub defect_inf: f64,
}

use crate::validate::positive as finite_pos;

impl OcpProblem {
    /// The OCP of a scenario: its vehicle, area, ego state, reference line and horizon.
    /// Fails with a clear error for N = 0, t_final <= 0, inverted bounds, an initial
    /// state outside the bounds, an area too small for the car, or an unusable
    /// reference line.
    pub fn from_scenario(s: &Scenario) -> Result<Self> {
        let e = &s.ego;
        let mut p = OcpProblem {
            name: s.name.clone(),
            model: CarModel {
                wheelbase: s.vehicle.wheelbase,
                steer_latency: s.vehicle.steer_latency,
            },
            vehicle: s.vehicle,
            area: s.area,
            x0: [e.x, e.y, e.phi, e.v, e.delta],
            t_final: s.horizon.t_final,
            intervals: s.horizon.intervals,
            epsilon: None,
            body_points: 4,
            max_sample_spacing: 0.5 * crate::risk_map::DEFAULT_KNOT_SPACING,
            position_margin: s.vehicle.length,
            objective: J2Objective::Drive(DriveWeights::DEFAULT),
            v_ref: None,
            reference_line: None,
            lateral_weight: DEFAULT_LATERAL_WEIGHT,
        };
        p.set_v_ref(e.v_ref)?;
        if let Some(points) = &s.reference_line {
            p.set_reference_line(Some(ReferenceLine::new(points, DEFAULT_OFFSET_CAP)?));
        }
        p.validate()?;
        Ok(p)
    }

    /// Checks every parameter; see [`OcpProblem::from_scenario`].
    pub fn validate(&self) -> Result<()> {
        if self.intervals == 0 {
            return Err(Error::InvalidSetting {
                name: "intervals",
                reason: "the number of shooting intervals N must be >= 1".into(),
            });
        }
        if self.intervals > 100_000 {
            return Err(Error::InvalidSetting {
                name: "intervals",
                reason: format!("N = {} is unreasonably large", self.intervals),
            });
        }
        finite_pos("t_final", self.t_final)?;
        finite_pos("vehicle.wheelbase", self.model.wheelbase)?;
        finite_pos("vehicle.steer_latency", self.model.steer_latency)?;
        finite_pos("vehicle.length", self.vehicle.length)?;
        finite_pos("vehicle.width", self.vehicle.width)?;
        finite_pos("max_sample_spacing", self.max_sample_spacing)?;
        if !(self.position_margin.is_finite() && self.position_margin >= 0.0) {
            return Err(Error::InvalidSetting {
                name: "position_margin",
                reason: format!("must be finite and >= 0, got {}", self.position_margin),
            });
        }
        if self.body_points == 0 || self.body_points > 64 {
            return Err(Error::InvalidSetting {
                name: "body_points",
                reason: format!("must be in 1..=64, got {}", self.body_points),
            });
        }
        if let Some(eps) = self.epsilon
            && !(eps.is_finite() && eps >= 0.0)
        {
            return Err(Error::InvalidSetting {
                name: "epsilon",
                reason: format!("must be finite and >= 0, got {eps}"),
            });
        }
        let ro = self.vehicle.rear_overhang();
        if !(ro.is_finite() && ro >= 0.0 && ro < self.vehicle.length) {
            return Err(Error::InvalidInput(format!(
                "vehicle.rear_overhang {ro} must be in [0, length)"
            )));
        }
        let b = self.bounds();
        for (name, [lo, hi]) in [
            ("accel_min/accel_max", b.accel),
            ("steer_min/steer_max", b.steer),
            ("area x (shrunk by the position margin)", b.x),
            ("area y (shrunk by the position margin)", b.y),
        ] {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(Error::InvalidInput(format!(
                    "bounds {name} are inverted or not finite: [{lo}, {hi}]"
                )));
            }
        }
        if !(b.accel[0] <= 0.0 && b.accel[1] >= 0.0) {
            return Err(Error::InvalidInput(format!(
                "acceleration bounds [{}, {}] must contain 0",
                b.accel[0], b.accel[1]
            )));
        }
        self.check_initial_state(&self.x0)
    }

    /// Checks that an initial state is finite and inside the bounds (v >= 0, delta within
    /// the steering bounds, position inside the shrunk area).
    pub fn check_initial_state(&self, x0: &State) -> Result<()> {
        if x0.iter().any(|v| !v.is_finite()) {
            return Err(Error::InvalidInput(format!(
                "initial state {x0:?} is not finite"
            )));
        }
        let b = self.bounds();
        let inside = |v: f64, [lo, hi]: [f64; 2]| v >= lo && v <= hi;
        if !inside(x0[0], b.x) || !inside(x0[1], b.y) {
            return Err(Error::InvalidInput(format!(
                "initial position ({}, {}) is outside the area shrunk by {} m: x in {:?}, y in {:?}",
                x0[0], x0[1], self.position_margin, b.x, b.y
            )));
        }
        if x0[3] < b.v_min {
            return Err(Error::InvalidInput(format!(
                "initial speed {} is below {}",
                x0[3], b.v_min
            )));
        }
        if !inside(x0[4], b.steer) {
            return Err(Error::InvalidInput(format!(
                "initial steering angle {} is outside the steering bounds {:?}",
                x0[4], b.steer
            )));
        }
        Ok(())
    }

    /// Sets the number of shooting intervals N (>= 1).
    pub fn set_intervals(&mut self, n: usize) -> Result<()> {
        let old = self.intervals;
        self.intervals = n;
        self.validate().inspect_err(|_| self.intervals = old)
    }

    /// Sets the horizon t_final (s, > 0).
    pub fn set_t_final(&mut self, t_final: f64) -> Result<()> {
        let old = self.t_final;
        self.t_final = t_final;
        self.validate().inspect_err(|_| self.t_final = old)
    }

    /// Sets eps of the risk constraint (21); `None` = `1e-3 max(J1*, 1)`.
    pub fn set_epsilon(&mut self, epsilon: Option<f64>) -> Result<()> {
        let old = self.epsilon;
        self.epsilon = epsilon;
        self.validate().inspect_err(|_| self.epsilon = old)
    }

    /// Sets the number of body points of the running cost (1..=64).
    pub fn set_body_points(&mut self, n: usize) -> Result<()> {
        let old = self.body_points;
        self.body_points = n;
        self.validate().inspect_err(|_| self.body_points = old)
    }

    /// Sets the largest distance between J1 samples at the design top speed (m).
    pub fn set_max_sample_spacing(&mut self, d: f64) -> Result<()> {
        let old = self.max_sample_spacing;
        self.max_sample_spacing = d;
        self.validate()
            .inspect_err(|_| self.max_sample_spacing = old)
    }

    /// Sets the scenario's initial state (validated).
    pub fn set_initial_state(&mut self, x0: State) -> Result<()> {
        self.check_initial_state(&x0)?;
        self.x0 = x0;
        Ok(())
    }

    /// Number of shooting intervals N.
    pub fn intervals(&self) -> usize {
        self.intervals
    }
    /// Horizon t_final (s).
    pub fn t_final(&self) -> f64 {
        self.t_final
    }
    /// Shooting interval length h (s).
    pub fn h(&self) -> f64 {
        self.t_final / self.intervals as f64
    }
    /// The fixed eps, if set.
    pub fn epsilon_setting(&self) -> Option<f64> {
        self.epsilon
    }
    /// eps for a given J1*: the setting, or `1e-3 max(J1*, 1)`.
    pub fn epsilon_for(&self, j1_star: f64) -> f64 {
        self.epsilon.unwrap_or(1e-3 * j1_star.max(1.0))
    }
    /// Number of body points.
    pub fn body_points(&self) -> usize {
        self.body_points
    }
    /// Distances of the body points ahead of the rear axle (m).
    pub fn body_offsets(&self) -> Vec<f64> {
        let front = self.vehicle.length - self.vehicle.rear_overhang();
        let n = self.body_points;
        if n == 1 {
            return vec![0.0];
        }
        (0..n).map(|i| front * i as f64 / (n - 1) as f64).collect()
    }
    /// Design top speed used by the sampling rule (m/s).
    pub fn design_speed(&self) -> f64 {
        self.x0[3].max(1.0) + self.vehicle.accel_max.max(0.0) * self.t_final
    }
    /// RK4 substeps per interval (= J1 samples per interval), see the module docs.
    pub fn substeps(&self) -> usize {
        let s = (self.design_speed() * self.h() / self.max_sample_spacing).ceil();
        (s as usize).clamp(2, 1000)
    }
    /// The OCP's box bounds.
    pub fn bounds(&self) -> Bounds {
        let m = self.position_margin;
        Bounds {
            accel: [self.vehicle.accel_min, self.vehicle.accel_max],
            steer: [self.vehicle.steer_min, self.vehicle.steer_max],
            x: [self.area.x_min + m, self.area.x_max - m],
            y: [self.area.y_min + m, self.area.y_max - m],
            v_min: 0.0,
        }
    }
    /// Length of the decision vector, `7N + 5`.
    pub fn nw(&self) -> usize {
        NXU * self.intervals + NX
    }
    /// Index of node k's state in `w`.
    pub fn xi(k: usize) -> usize {
        NXU * k
    }
    /// Index of interval k's control in `w`.
    pub fn ui(k: usize) -> usize {
        NXU * k + NX
    }
    /// The J1 quadrature samples in order (see the module docs).
    pub fn samples(&self) -> Vec<Sample> {
        let s = self.substeps();
        let hs = self.h() / s as f64;
        let mut out = Vec::with_capacity(self.intervals * s + 1);
        for k in 0..self.intervals {
            for j in 0..s {
                let weight = if k == 0 && j == 0 { 0.5 * hs } else { hs };
                out.push(Sample {
                    interval: k,
                    substep: j,
                    weight,
                });
            }
        }
        out.push(Sample {
            interval: self.intervals,
            substep: 0,
            weight: 0.5 * hs,
        });
        out
    }
    /// Number of J1 residuals of a static scene (samples x body points).
    pub fn n_residuals(&self) -> usize {
        (self.intervals * self.substeps() + 1) * self.body_points
    }
    /// Number of J1 residuals on `map`: twice [`OcpProblem::n_residuals`] when it has
    /// moving objects (a static and a moving residual per sample and body point).
    pub fn n_residuals_on(&self, map: &impl RiskField) -> usize {
        self.n_residuals() * residual_kinds(map)
    }
    /// Node times `t_k = k h` (s).
    pub fn node_times(&self) -> Vec<f64> {
        let h = self.h();
        (0..=self.intervals).map(|k| k as f64 * h).collect()
    }

    /// Node state k of `w`.
    pub fn state(w: &[f64], k: usize) -> State {
        let i = Self::xi(k);
        [w[i], w[i + 1], w[i + 2], w[i + 3], w[i + 4]]
    }
    /// Control k of `w`.
    pub fn control(w: &[f64], k: usize) -> Control {
        let i = Self::ui(k);
        [w[i], w[i + 1]]
    }

    /// Sum over body points of `(v risk(p_b))^2 / n_b` at one state (the running cost
    /// of a static scene; [`OcpProblem::running_cost_at`] adds the moving objects).
    pub fn running_cost(&self, map: &impl RiskField, x: &State, offsets: &[f64]) -> f64 {
        self.running_cost_sc(map, x, x[2].sin_cos(), offsets)
    }

    /// The running cost at OCP time `t` (s): [`OcpProblem::running_cost`] plus, with
    /// moving objects, `((v + v_e) risk_m(p_b, t))^2 / n_b` summed over body points.
    pub fn running_cost_at(&self, map: &impl RiskField, x: &State, t: f64, offsets: &[f64]) -> f64 {
        let sc = x[2].sin_cos();
        let moving = MovingPass::of(map.moving(), offsets);
        self.running_cost_sc(map, x, sc, offsets) + moving_cost(moving, x, sc, t, offsets)
    }

    /// [`OcpProblem::running_cost`] with `(sin phi, cos phi)` of `x` given (shared with
    /// the RK4 step that starts at `x`); bit-identical.
    #[inline]
    fn running_cost_sc(
        &self,
        map: &impl RiskField,
        x: &State,
        (s, c): (f64, f64),
        offsets: &[f64],
    ) -> f64 {
        let mut acc = 0.0;
        // the body points in groups (one map call per group: a sample's points at once)
        let (mut pts, mut rs) = ([DVec2::ZERO; BODY_GROUP], [0.0; BODY_GROUP]);
        for group in offsets.chunks(BODY_GROUP) {
            let m = group.len();
            for (p, &d) in pts.iter_mut().zip(group) {
                *p = DVec2::new(x[0] + d * c, x[1] + d * s);
            }
            map.risk_many(&pts[..m], &mut rs[..m]);
            for &r in &rs[..m] {
                let r = if r.is_finite() { r } else { 0.0 };
                acc += (x[3] * r).powi(2);
            }
        }
        acc / offsets.len() as f64
    }

    /// J1, J2 and defects at `w` (no derivatives), for the line search and seeding.
    pub fn evaluate(&self, w: &[f64], map: &impl RiskField) -> Evaluation {
        let s = self.substeps();
        let h = self.h();
        let hs = h / s as f64;
        let offsets = self.body_offsets();
        let moving = MovingPass::of(map.moving(), &offsets);
        let mut ev = Evaluation {
            j2: self.j2(w),
            ..Default::default()
        };
        for k in 0..self.intervals {
            let u = Self::control(w, k);
            let mut x = Self::state(w, k);
            for j in 0..s {
                let wt = if k == 0 && j == 0 { 0.5 * hs } else { hs };
                let sc = x[2].sin_cos();
                ev.j1 += wt * self.running_cost_sc(map, &x, sc, &offsets);
                if moving.is_some() {
                    let t = k as f64 * h + j as f64 * hs;
                    ev.j1 += wt * moving_cost(moving, &x, sc, t, &offsets);
                }
                x = self.model.rk4_step_sc(&x, sc, &u, hs);
            }
            let xn = Self::state(w, k + 1);
            for i in 0..NX {
                let d = (x[i] - xn[i]).abs();
                ev.defect_l1 += d;
                ev.defect_inf = ev.defect_inf.max(d);
            }
        }
        let xn = Self::state(w, self.intervals);
        ev.j1 += 0.5 * hs * self.running_cost(map, &xn, &offsets);
        if moving.is_some() {
            let t = self.intervals as f64 * h;
            ev.j1 += 0.5 * hs * moving_cost(moving, &xn, xn[2].sin_cos(), t, &offsets);
        }
        ev
    }

    /// [`OcpProblem::simulate`] followed by [`OcpProblem::evaluate`] in one pass: the
    /// node states of `w` become the forward simulation of its controls from `x0`, and
    /// J1 and J2 are evaluated on the same RK4 substep states (so the defects are 0).
    /// Bit-identical to the two calls, at half the integration work.
    pub fn simulate_evaluate(&self, x0: &State, w: &mut [f64], map: &impl RiskField) -> Evaluation {
        // (no limit: never None)
        self.simulate_evaluate_below(x0, w, map, f64::INFINITY)
            .unwrap_or_default()
    }

    /// [`OcpProblem::simulate_evaluate`] that gives up as soon as the J1 summed so far
    /// (after an interval, and at the end) exceeds `limit`: `None` then (exactly when
    /// J1 > limit: J1 is a sum of non-negative terms), with `w`'s node states partly
    /// written; otherwise the result of `simulate_evaluate`, bit for bit.
    pub fn simulate_evaluate_below(
        &self,
        x0: &State,
        w: &mut [f64],
        map: &impl RiskField,
        limit: f64,
    ) -> Option<Evaluation> {
        let s = self.substeps();
        let h = self.h();
        let hs = h / s as f64;
        let offsets = self.body_offsets();
        let moving = MovingPass::of(map.moving(), &offsets);
        let mut j1 = 0.0;
        let mut x = *x0;
        for k in 0..self.intervals {
            w[Self::xi(k)..Self::xi(k) + NX].copy_from_slice(&x);
            let u = Self::control(w, k);
            let pass = trial::TrialPass {
                moving,
                offsets: &offsets,
                k,
                s,
                h,
            };
            self.trial_interval(map, &pass, &u, &mut x, &mut j1);
            if j1 > limit {
                return None;
            }
        }
        let n = self.intervals;
        w[Self::xi(n)..Self::xi(n) + NX].copy_from_slice(&x);
        j1 += 0.5 * hs * self.running_cost(map, &x, &offsets);
        if moving.is_some() {
            j1 += 0.5 * hs * moving_cost(moving, &x, x[2].sin_cos(), n as f64 * h, &offsets);
        }
        if j1 > limit {
            return None;
        }
        Some(Evaluation {
            j1,
            j2: self.j2(w),
            defect_l1: 0.0,
            defect_inf: 0.0,
        })
    }

    /// Defects, sensitivities, residuals and their Jacobian at `w` into `lin`
    /// (its vectors are resized on first use and reused afterwards).
    pub fn linearize(&self, w: &[f64], map: &impl RiskField, lin: &mut Linearization) {
        self.linearize_impl(w, None, map, lin, f64::INFINITY);
    }

    /// [`OcpProblem::simulate`] followed by [`OcpProblem::linearize`] in one pass: the
    /// node states of `w` become the forward simulation of its controls from `x0` (the
    /// RK4 substeps with sensitivities carry the state from one interval to the next),
    /// so the defects are 0. Bit-identical to the two calls, without the separate
    /// simulation.
    pub fn simulate_linearize(
        &self,
        x0: &State,
        w: &mut [f64],
        map: &impl RiskField,
        lin: &mut Linearization,
    ) {
        self.simulate_linearize_below(x0, w, map, lin, f64::INFINITY);
    }

    /// [`OcpProblem::simulate_linearize`] that gives up as soon as the J1 summed so far
    /// exceeds `limit` (J1 is a sum of non-negative terms, so the whole J1 would too):
    /// returns false then, with `w` unchanged and `lin` partly written (not usable).
    /// Otherwise true, with the results of `simulate_linearize`, bit for bit.
    pub fn simulate_linearize_below(
        &self,
        x0: &State,
        w: &mut [f64],
        map: &impl RiskField,
        lin: &mut Linearization,
        limit: f64,
    ) -> bool {
        if !self.linearize_impl(w, Some(x0), map, lin, limit) {
            return false;
        }
        for (k, x) in lin.nodes.iter().enumerate() {
            w[Self::xi(k)..Self::xi(k) + NX].copy_from_slice(x);
        }
        // the drive J2 depends on the node speeds: J2 of the simulated nodes (the
        // paper's J2, of the controls only, is unchanged bit for bit)
        lin.j2 = self.j2(w);
        true
    }

    /// [`OcpProblem::linearize`]; with `x0`, each interval starts where the previous one
    /// ended (from `x0`) instead of at `w`'s node, and the nodes go to `lin.nodes`.
    /// Stops and returns false once the partial J1 exceeds `limit` (after an interval),
    /// else true.
    fn linearize_impl(
        &self,
        w: &[f64],
        x0: Option<&State>,
        map: &impl RiskField,
        lin: &mut Linearization,
        limit: f64,
    ) -> bool {
        let n = self.intervals;
        let s = self.substeps();
        let h = self.h();
        let hs = h / s as f64;
        let offsets = self.body_offsets();
        let moving = MovingPass::of(map.moving(), &offsets);
        // residuals per sample: the static ones, then the moving ones
        let q = offsets.len() * residual_kinds(map);
        let nr = self.n_residuals_on(map);
        lin.per_sample = q;
        lin.defects.resize(NX * n, 0.0);
        lin.sens.resize(n, [[0.0; NXU]; NX]);
        lin.r.resize(nr, 0.0);
        lin.jr.resize(nr, [0.0; NXU]);
        lin.sens_time = 0.0;
        lin.risk_time = 0.0;
        let mut ri = 0;
        let mut j1 = 0.0;
        // per interval: integrate with sensitivities through the substeps (kept in
        // `lin.path`), then the residuals at the substep points (two clock reads per
        // interval, not per substep: one phase's end is the next one's start)
        lin.path.resize(s, ([0.0; NX], sens_identity(), (0.0, 1.0)));
        lin.nodes.clear();
        // simulating: the state carried from the previous interval's end
        let mut carried = x0.copied();
        let mut t0 = std::time::Instant::now();
        for k in 0..n {
            let u = Self::control(w, k);
            let mut x = carried.unwrap_or_else(|| Self::state(w, k));
            if carried.is_some() {
                lin.nodes.push(x);
            }
            let (mut sx, mut structured) = (sens_identity(), true);
            for j in 0..s {
                let sc = x[2].sin_cos();
                lin.path[j] = (x, sx, sc);
                self.model
                    .rk4_step_sens_interval(&mut x, sc, &mut sx, &u, hs, &mut structured);
            }
            let t1 = std::time::Instant::now();
            lin.sens_time += (t1 - t0).as_secs_f64();
            for j in 0..s {
                let wt = if k == 0 && j == 0 { 0.5 * hs } else { hs };
                let (xj, sj, sc) = &lin.path[j];
                let at = Sampled {
                    x: xj,
                    sc: *sc,
                    sx: sj,
                    wt,
                    t: k as f64 * h + j as f64 * hs,
                };
                j1 += self.residuals_at(
                    map,
                    moving,
                    &at,
                    &offsets,
                    &mut lin.r[ri..ri + q],
                    &mut lin.jr[ri..ri + q],
                );
                ri += q;
            }
            let t2 = std::time::Instant::now();
            lin.risk_time += (t2 - t1).as_secs_f64();
            t0 = t2;
            let xn = if carried.is_some() {
                carried = Some(x);
                x
            } else {
                Self::state(w, k + 1)
            };
            for i in 0..NX {
                lin.defects[NX * k + i] = x[i] - xn[i];
            }
            lin.sens[k] = sx;
            if j1 > limit {
                return false;
            }
        }
        let xn = carried.unwrap_or_else(|| Self::state(w, n));
        if carried.is_some() {
            lin.nodes.push(xn);
        }
        let at = Sampled {
            x: &xn,
            sc: xn[2].sin_cos(),
            sx: &sens_identity(),
            wt: 0.5 * hs,
            t: n as f64 * h,
        };
        j1 += self.residuals_at(
            map,
            moving,
            &at,
            &offsets,
            &mut lin.r[ri..ri + q],
            &mut lin.jr[ri..ri + q],
        );
        lin.risk_time += t0.elapsed().as_secs_f64();
        lin.j1 = j1;
        lin.j2 = self.j2(w);
        true
    }

    /// Residuals `sqrt(wt / nb) v risk(p_b)` at state `x` (with sensitivity `sx`) and
    /// their Jacobian rows, then with `moving` the moving ones
    /// `sqrt(wt / nb) (v + v_e) risk_m(p_b, t)` ([`moving_residuals`]); returns their
    /// sum of squares. Compiled for AVX2 where the CPU has it (bit-identical, see
    /// [`crate::model::avx2`]).
    fn residuals_at(
        &self,
        map: &impl RiskField,
        moving: Option<MovingPass<'_>>,
        at: &Sampled<'_>,
        offsets: &[f64],
        r: &mut [f64],
        jr: &mut [[f64; NXU]],
    ) -> f64 {
        #[cfg(target_arch = "x86_64")]
        if crate::model::avx2() {
            // SAFETY: the CPU has AVX2.
            return unsafe { self.residuals_at_avx2(map, moving, at, offsets, r, jr) };
        }
        self.residuals_at_kernel(map, moving, at, offsets, r, jr)
    }

    /// [`OcpProblem::residuals_at_kernel`] compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn residuals_at_avx2(
        &self,
        map: &impl RiskField,
        moving: Option<MovingPass<'_>>,
        at: &Sampled<'_>,
        offsets: &[f64],
        r: &mut [f64],
        jr: &mut [[f64; NXU]],
    ) -> f64 {
        self.residuals_at_kernel(map, moving, at, offsets, r, jr)
    }

    /// The body of [`OcpProblem::residuals_at`].
    #[inline(always)]
    fn residuals_at_kernel(
        &self,
        map: &impl RiskField,
        moving: Option<MovingPass<'_>>,
        at: &Sampled<'_>,
        offsets: &[f64],
        r: &mut [f64],
        jr: &mut [[f64; NXU]],
    ) -> f64 {
        let Sampled {
            x,
            sc: (sn, cs),
            sx,
            wt,
            t,
        } = *at;
        let c = (wt / offsets.len() as f64).sqrt();
        let v = x[3];
        let mut acc = 0.0;
        let mut pts = [DVec2::ZERO; BODY_GROUP];
        let mut vg = [(0.0, DVec2::ZERO); BODY_GROUP];
        for (b, &d) in offsets.iter().enumerate() {
            // the body points in groups, as in `running_cost_sc`
            let l = b % BODY_GROUP;
            if l == 0 {
                let group = &offsets[b..offsets.len().min(b + BODY_GROUP)];
                for (p, &d) in pts.iter_mut().zip(group) {
                    *p = DVec2::new(x[0] + d * cs, x[1] + d * sn);
                }
                map.value_gradient_many(&pts[..group.len()], &mut vg[..group.len()]);
            }
            let (value, grad) = vg[l];
            let (risk, g) = sanitize(value, grad);
            r[b] = c * v * risk;
            acc += r[b] * r[b];
            // d r / d state
            // d r / d delta = 0: the fifth state row of `sx` does not enter
            let ds = [
                c * v * g.x,
                c * v * g.y,
                c * v * d * (-sn * g.x + cs * g.y),
                c * risk,
            ];
            jr[b] = jacobian_row(&ds, sx);
        }
        if let Some(mp) = moving {
            let nb = offsets.len();
            let (r, jr) = (&mut r[nb..], &mut jr[nb..]);
            acc += moving_residuals(mp, x, (sn, cs), sx, c, t, offsets, r, jr);
        }
        acc
    }

    /// Overwrites the node states of `w` by a forward simulation of its controls from
    /// `x0` (the same RK4 substeps as the shooting intervals), so all defects vanish.
    pub fn simulate(&self, x0: &State, w: &mut [f64]) {
        let s = self.substeps();
        let h = self.h();
        let mut x = *x0;
        for k in 0..self.intervals {
            w[Self::xi(k)..Self::xi(k) + NX].copy_from_slice(&x);
            let u = Self::control(w, k);
            x = self.model.integrate(&x, &u, h, s);
        }
        let n = self.intervals;
        w[Self::xi(n)..Self::xi(n) + NX].copy_from_slice(&x);
    }

    /// Largest excess of the node positions over their bounds (m), 0 inside.
    pub fn position_excess(&self, w: &[f64]) -> f64 {
        let b = self.bounds();
        let mut e: f64 = 0.0;
        for k in 1..=self.intervals {
            let x = Self::state(w, k);
            e = e.max(b.position_excess_at(x[0], x[1])).max(b.v_min - x[3]);
        }
        e.max(0.0)
    }

    /// The initial-state rollout with constant control `u` (acceleration limited so that
    /// v stays >= 0 at the nodes), as a decision vector `w`.
    pub fn rollout(&self, x0: &State, u: Control) -> Vec<f64> {
        self.rollout_switched(x0, u, u, 0)
    }

    /// The rollout with control `before` on the first `switch` intervals and `u` after
    /// (as [`OcpProblem::rollout`] otherwise).
    pub fn rollout_switched(
        &self,
        x0: &State,
        before: Control,
        u: Control,
        switch: usize,
    ) -> Vec<f64> {
        let n = self.intervals;
        let s = self.substeps();
        let h = self.h();
        let mut w = vec![0.0; self.nw()];
        let mut x = *x0;
        for k in 0..n {
            w[Self::xi(k)..Self::xi(k) + NX].copy_from_slice(&x);
            let mut uk = if k < switch { before } else { u };
            if x[3] + h * uk[0] < 0.0 {
                uk[0] = (-x[3] / h).max(self.vehicle.accel_min).min(0.0);
            }
            w[Self::ui(k)..Self::ui(k) + NU].copy_from_slice(&uk);
            x = self.model.integrate(&x, &uk, h, s);
            x[3] = x[3].max(0.0);
        }
        w[Self::xi(n)..Self::xi(n) + NX].copy_from_slice(&x);
        w
    }
}

/// One J1 sample in [`OcpProblem::residuals_at`]: state, `(sin phi, cos phi)`, the
/// state's sensitivity, quadrature weight (s) and OCP time (s).
struct Sampled<'a> {
    x: &'a State,
    sc: (f64, f64),
    sx: &'a Sens,
    wt: f64,
    t: f64,
}

/// Body points per [`RiskField::risk_many`] call (two AVX2 groups of the map's).
const BODY_GROUP: usize = 8;

/// 2 if `map` has moving objects (a second residual per sample and body point), else 1.
fn residual_kinds(map: &impl RiskField) -> usize {
    if map.moving().is_some() { 2 } else { 1 }
}

/// Replaces a non-finite risk or gradient by 0 (no NaN may enter the solver).
fn sanitize(v: f64, g: DVec2) -> (f64, DVec2) {
    let v = if v.is_finite() { v } else { 0.0 };
    let g = if g.is_finite() { g } else { DVec2::ZERO };
    (v, g)
}

/// A residual's Jacobian row w.r.t. its interval's `(x_k, u_k)`: its derivatives `ds`
/// w.r.t. the state's first four entries (x, y, phi, v) times the sensitivity `sx`,
/// summed in that order (the static and the moving residuals alike).
#[inline(always)]
fn jacobian_row(ds: &[f64; 4], sx: &Sens) -> [f64; NXU] {
    let mut row = [0.0; NXU];
    for (col, out) in row.iter_mut().enumerate() {
        let mut a = 0.0;
        for (m, dsm) in ds.iter().enumerate() {
            a += dsm * sx[m][col];
        }
        *out = a;
    }
    row
}

#[cfg(test)]
pub(crate) mod test_field;

#[cfg(test)]
mod lateral_tests;
#[cfg(test)]
mod moving_tests;
#[cfg(test)]
mod tests;
