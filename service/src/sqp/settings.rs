//! [`SqpSettings`]: every knob of the SQP, with a builder and validation.

use serde::{Deserialize, Serialize};

use crate::ocp::{DriveWeights, J2Objective, Objective};
use crate::{Error, Result};

/// Which solver runs the SQP's subproblems.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QpSolverKind {
    /// The structure-exploiting Riccati interior-point method of `sqp::riccati`
    /// (Mehrotra predictor-corrector, Riccati recursion over the 7x7 stage blocks,
    /// OCP2's cone as one quadratic inequality with a rank-one Sherman-Morrison term).
    #[default]
    Riccati,
    /// clarabel 0.11 (general sparse conic interior-point method), patterns built once.
    Clarabel,
}

/// Settings of the two-level SQP. Every field has a default (`#[serde(default)]`), so a
/// TOML table may give only the fields it changes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SqpSettings {
    /// SQP iterations per level and seed in a cold solve.
    pub max_iterations: usize,
    /// SQP iterations per level in a warm solve (real-time-iteration style budget).
    pub warm_max_iterations: usize,
    /// Wall-clock budget of one `solve`/`solve_warm` call (s); `None` = unlimited.
    /// When it runs out the best feasible iterate so far is returned.
    pub max_duration: Option<f64>,
    /// Stationarity tolerance: `||grad L||_inf <= tol_kkt * max(1, ||grad f||_inf)`.
    pub tol_kkt: f64,
    /// Constraint-violation tolerance (defects in m, rad, m/s; risk budget in J1 units).
    pub tol_feas: f64,
    /// OCP1 only: a feasible iterate whose Gauss-Newton step predicts a J1 decrease of at
    /// most `tol_j1_star * eps` (eps of the risk constraint (21) at the current J1) also
    /// counts as converged: J1* enters OCP2 only through the budget J1* + eps, so it is
    /// known well enough. This ends the slow linear Gauss-Newton tail on a flat risk
    /// valley (a fraction of 1e-4 of J1 per iteration).
    pub tol_j1_star: f64,
    /// OCP2 under the drive objective, cold solves: a feasible iterate (budget met)
    /// whose Gauss-Newton step, from an exact subproblem, predicts a J2 decrease of at
    /// most `tol_j2 * max(J2, 1e-6)` also counts as converged. Along the risk budget's
    /// boundary the Gauss-Newton model is stiffer than the problem and OCP2 crawls: the
    /// latency bench's cold solves at an episode start hit the cap of 60 iterations in
    /// 16 of 125 episodes (J2 falling by about 1e-4 of itself per iteration, every full
    /// step taken, the stationarity test out of reach), and so did the CommonRoad
    /// overtaking scene's first plan. With 1e-3 none of them did (at most 48). Warm
    /// solves have the looser `warm_tol_j2`; the paper objective never uses it (the
    /// paper's results stay bit for bit); the bench's converged reference neither.
    /// 0 = off.
    pub tol_j2: f64,
    /// Warm solves only ([`crate::sqp::TwoLevelSolver::solve_warm`]), OCP1: a feasible
    /// iterate counts as converged when the Gauss-Newton model predicts a J1 decrease of
    /// at most `warm_tol_j1 * eps` for the next step, or predicted at most that for the
    /// full step that led to it. A new map moves J1* by several eps per cycle (5 cm of
    /// object wobble: 0.017 -> 0.0095 with eps = 0.001 on paper case 1), so resolving it
    /// to 1 % of eps (`tol_j1_star`) only spends iterations on the Gauss-Newton tail;
    /// the guarantee J1(steering) <= J1* + eps holds for the J1* returned, whatever its
    /// accuracy. 0 = off (warm solves use the cold tests only).
    pub warm_tol_j1: f64,
    /// Warm solves only, OCP1: the Gauss-Newton Hessian's along-track part scaled by
    /// this (the nodes' position along their heading and the heading; the lateral part,
    /// the speed and the controls not), `D J'J D`; the gradient `2 J'r` stays exact, the
    /// line search guards. Along a fixed path J1 is nearly linear in the timing (its
    /// optimum brakes at the acceleration bound), so the curvature `2 J'J` gives a step
    /// that slides the samples along the path is spurious: the warm OCP1 crawled toward
    /// the braking corner (full steps gaining ~2x their prediction) and its warm J1 stop
    /// ended it eps above the optimum. 1 = the plain Gauss-Newton model (cold solves
    /// always use it). Finite and > 0.
    pub warm_ocp1_track_scale: f64,
    /// Warm solves only, OCP2: a feasible iterate (budget J1* + eps met) counts as
    /// converged when the predicted J2 decrease of the next step, or of the full step
    /// that led to it, is at most `warm_tol_j2 * max(J2, 1e-6)` (relative to J2, which
    /// has its own units). 0 = off.
    pub warm_tol_j2: f64,
    /// Warm solves only: the largest distance (m) between the initial state's position
    /// and the shifted plan's first node for which
    /// [`crate::sqp::TwoLevelSolver::solve_warm`] starts from the plan. Farther (a reset
    /// of the car, a relocalisation) it solves cold, with seeding: a plan that does not
    /// pass near the car is no warm start, and one SQP iteration from it (real-time
    /// iteration) leaves the next cycles far from a solution. `f64::INFINITY` = always
    /// warm. Closed loop the gap is 0; open loop (the car not following the plan) about
    /// 0.1 m per 0.1 s cycle.
    pub warm_max_gap: f64,
    /// A step with `||dw||_inf <= tol_step` at a feasible point also counts as converged.
    pub tol_step: f64,
    /// Initial Levenberg-Marquardt regularisation mu (the subproblem adds `mu ||dw||^2`).
    pub regularization: f64,
    /// Lower limit of mu.
    pub regularization_min: f64,
    /// Upper limit of mu; beyond it the solve ends with `NumericalFailure`.
    pub regularization_max: f64,
    /// Armijo constant of the merit line search.
    pub armijo: f64,
    /// Backtracking factor of the line search.
    pub backtrack: f64,
    /// Smallest step length tried before mu is increased.
    pub min_step: f64,
    /// Initial l1 penalty on the defects and the initial-state mismatch.
    pub penalty_init: f64,
    /// Initial penalty on the risk-budget violation `max(0, J1 - J1* - eps)` (OCP2).
    pub risk_penalty_init: f64,
    /// Subproblem tolerance (gap and feasibility; clarabel's, or the Riccati method's relative
    /// stationarity / feasibility / gap tolerance).
    pub qp_tol: f64,
    /// Subproblem tolerance while the SQP is far from a solution (inexact SQP): used from a
    /// new start point until the stationarity measure `||grad L||_inf` drops below
    /// `qp_loose_above * tol_kkt * max(1, ||grad f||_inf)`; convergence is only declared
    /// after a subproblem solved with `qp_tol`. Equal to `qp_tol` = always exact.
    pub qp_tol_loose: f64,
    /// Threshold factor of the loose-tolerance phase (see `qp_tol_loose`), >= 1.
    pub qp_loose_above: f64,
    /// Subproblem (interior-point) iteration limit, both solvers.
    pub qp_max_iter: u32,
    /// The subproblem solver.
    pub qp_solver: QpSolverKind,
    /// Riccati solver only: start each subproblem after the first of an SQP start point
    /// from the previous subproblem's multipliers and slacks (`z = 0`).
    pub qp_warm_start: bool,
    /// Riccati warm start: slacks and multipliers are raised to at least this value
    /// (the cold start uses slacks >= 1 with multipliers 1/slack), in (0, 1].
    pub qp_warm_push: f64,
    /// Riccati solver: start the first subproblem after `TwoLevelSolver::shift` from the
    /// shifted multipliers of the previous cycle's subproblem (pushed by
    /// `qp_warm_push_shift`) instead of cold. Off by default: on a new map the bounds that
    /// become active carry only the push, and the first interior-point steps are blocked
    /// there (closed loop, one SQP iteration per level: OCP1's subproblem took 10.2
    /// interior-point iterations on average, 20 at p90 and up to 37 warm, against 9.5,
    /// 14 and 21 cold). Off, the first subproblems after a shift start cold with the
    /// smaller barrier parameter of a start near a solution (`riccati::Start::Shifted`).
    pub qp_warm_after_shift: bool,
    /// Riccati warm start of the first subproblem after `TwoLevelSolver::shift` if
    /// `qp_warm_after_shift`: the push as in `qp_warm_push`, in (0, 1].
    pub qp_warm_push_shift: f64,
    /// Seed steering commands, as fractions of the steering bounds (-1 = steer_min, 1 = steer_max).
    pub seed_steering: Vec<f64>,
    /// Seed braking levels, as fractions of `accel_min` (0 = coast, 1 = full braking).
    pub seed_braking: Vec<f64>,
    /// When a seed starts to steer, as fractions of the horizon in [0, 1): 0 gives the
    /// constant-control seeds; each later switch adds seeds that keep straight until
    /// then (with their braking) and then steer. A path that goes straight through a
    /// gap and turns after it (paper case 1) starts from no constant-steering seed: on
    /// some clouds of that case the cold solve otherwise converged to a detour across
    /// the shoulder and a tree (J1* 4454 instead of 0.007).
    pub seed_switch: Vec<f64>,
    /// How many of the best-scored seeds OCP1 is solved from.
    pub seeds_to_solve: usize,
    /// SQP iterations per seed before the best seed is chosen and continued.
    pub seed_max_iterations: usize,
    /// OCP2's objective J2: `drive` (the default: steering, acceleration and speed
    /// tracking to `v_ref`) or `paper` (`integral delta_s^2`, the paper's results bit for
    /// bit). See [`crate::ocp::Objective`].
    pub objective: Objective,
    /// Drive objective: weight `w_delta` on the steering command squared (1/rad^2).
    /// Default 10; why: [`DriveWeights::DEFAULT`].
    pub drive_w_delta: f64,
    /// Drive objective: weight `w_a` on the acceleration squared (s^4/m^2). Default 1.
    pub drive_w_a: f64,
    /// Drive objective: weight `w_v` on the speed error `(v - v_ref)^2` at the nodes
    /// k = 1..N (s^2/m^2). Default 1.
    pub drive_w_v: f64,
    /// Drive objective: weight `w_lat` on the squared lateral offset of the rear-axle
    /// midpoint from the problem's reference line, at the nodes k = 1..N (1/m^2; the
    /// offset saturates at 5 m: [`crate::ocp::ReferenceLine`]). 0: off; without a
    /// reference line the term is absent whatever the weight. The two-level solver
    /// gives it to its problem (`OcpProblem::set_lateral_weight`) on `new` and
    /// `set_settings`. Default [`crate::ocp::DEFAULT_LATERAL_WEIGHT`]; why: there.
    pub drive_w_lat: f64,
    /// Drive objective, cold solves: OCP2's Hessian carries the risk budget's
    /// second-order terms (its multiplier times `sum_i 2 r_i Hess r_i`, see
    /// `crate::ocp`'s risk curvature), so OCP2 converges superlinearly (paper case 3's
    /// scene: 14 -> 9 OCP2 iterations). Warm solves keep the Gauss-Newton model: with
    /// the curvature their subproblems took more interior-point iterations (171 vs 117
    /// per cycle) and fewer cycles converged (60 vs 80 of 100) in the moving bench's
    /// closed loop on paper case 3's map (0.05 s steps, 100 cycles). Default on; the
    /// paper objective never uses it (the paper's results stay bit for bit).
    pub ocp2_curvature: bool,
    /// Riccati solver: the first subproblem after `TwoLevelSolver::shift` (a start near a
    /// solution, `riccati::Start::Shifted`) keeps the previous cycle's multipliers,
    /// moved along with the plan, as floors of its start: the box rows that were active
    /// and OCP2's risk-budget multiplier (about 5e4 on paper case 3) start near their
    /// values. Paper case 3's map, warm cycle of 0.05 s: 57 -> 12 interior-point
    /// iterations (OCP2's subproblem 50 -> 5). Off: they start as a cold start with
    /// the smaller barrier parameter. Cold solves are not affected.
    pub qp_shifted_warm: bool,
}

impl Default for SqpSettings {
    fn default() -> Self {
        SqpSettings {
            max_iterations: 60,
            warm_max_iterations: 30,
            max_duration: None,
            tol_kkt: 1e-3,
            tol_feas: 1e-6,
            tol_j1_star: 1e-2,
            tol_j2: 1e-3,
            warm_tol_j1: 0.25,
            warm_ocp1_track_scale: 1.0,
            warm_tol_j2: 1e-2,
            warm_max_gap: 1.0,
            tol_step: 1e-8,
            regularization: 1e-4,
            regularization_min: 1e-8,
            regularization_max: 1e6,
            armijo: 1e-4,
            backtrack: 0.5,
            min_step: 1e-3,
            penalty_init: 10.0,
            risk_penalty_init: 100.0,
            qp_tol: 1e-6,
            qp_tol_loose: 1e-3,
            qp_loose_above: 10.0,
            qp_max_iter: 100,
            qp_solver: QpSolverKind::default(),
            qp_warm_start: true,
            qp_warm_push: 1e-1,
            qp_warm_after_shift: false,
            qp_warm_push_shift: 1e-4,
            seed_steering: vec![-1.0, -0.5, 0.0, 0.5, 1.0],
            seed_braking: vec![0.0, 0.5, 1.0],
            seed_switch: vec![0.0, 0.3],
            seeds_to_solve: 3,
            seed_max_iterations: 4,
            objective: Objective::default(),
            drive_w_delta: DriveWeights::DEFAULT.delta,
            drive_w_a: DriveWeights::DEFAULT.accel,
            drive_w_v: DriveWeights::DEFAULT.speed,
            drive_w_lat: crate::ocp::DEFAULT_LATERAL_WEIGHT,
            ocp2_curvature: true,
            qp_shifted_warm: true,
        }
    }
}

use crate::validate::{fraction as frac, positive as pos};

impl SqpSettings {
    /// A builder starting from the defaults.
    pub fn builder() -> SqpSettingsBuilder {
        SqpSettingsBuilder(SqpSettings::default())
    }

    /// The drive objective's weights.
    pub fn drive_weights(&self) -> DriveWeights {
        DriveWeights {
            delta: self.drive_w_delta,
            accel: self.drive_w_a,
            speed: self.drive_w_v,
        }
    }

    /// J2 as these settings define it, for [`crate::ocp::OcpProblem::set_objective`].
    pub fn j2_objective(&self) -> J2Objective {
        match self.objective {
            Objective::Paper => J2Objective::Paper,
            Objective::Drive => J2Objective::Drive(self.drive_weights()),
        }
    }

    /// Checks every field; the error names the offending one.
    pub fn validate(&self) -> Result<()> {
        // the weights are checked whatever the objective, so a config is valid or not
        // independently of the switch
        self.drive_weights().validate()?;
        crate::validate::non_negative("drive_w_lat", self.drive_w_lat)?;
        if self.max_iterations == 0 {
            return Err(Error::InvalidSetting {
                name: "max_iterations",
                reason: "must be >= 1".into(),
            });
        }
        if self.warm_max_iterations == 0 {
            return Err(Error::InvalidSetting {
                name: "warm_max_iterations",
                reason: "must be >= 1".into(),
            });
        }
        if let Some(d) = self.max_duration {
            pos("max_duration", d)?;
        }
        pos("tol_kkt", self.tol_kkt)?;
        pos("tol_feas", self.tol_feas)?;
        pos("tol_step", self.tol_step)?;
        pos("tol_j1_star", self.tol_j1_star)?;
        pos("warm_ocp1_track_scale", self.warm_ocp1_track_scale)?;
        for (name, v) in [
            ("tol_j2", self.tol_j2),
            ("warm_tol_j1", self.warm_tol_j1),
            ("warm_tol_j2", self.warm_tol_j2),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::InvalidSetting {
                    name,
                    reason: format!("must be finite and >= 0, got {v}"),
                });
            }
        }
        if self.warm_max_gap.is_nan() || self.warm_max_gap <= 0.0 {
            return Err(Error::InvalidSetting {
                name: "warm_max_gap",
                reason: format!(
                    "must be > 0 (m; inf = always warm), got {}",
                    self.warm_max_gap
                ),
            });
        }
        pos("regularization", self.regularization)?;
        pos("regularization_min", self.regularization_min)?;
        pos("regularization_max", self.regularization_max)?;
        if !(self.regularization_min <= self.regularization
            && self.regularization <= self.regularization_max)
        {
            return Err(Error::InvalidSetting {
                name: "regularization",
                reason: "need regularization_min <= regularization <= regularization_max".into(),
            });
        }
        frac("armijo", self.armijo)?;
        frac("backtrack", self.backtrack)?;
        frac("min_step", self.min_step)?;
        pos("penalty_init", self.penalty_init)?;
        pos("risk_penalty_init", self.risk_penalty_init)?;
        pos("qp_tol", self.qp_tol)?;
        pos("qp_tol_loose", self.qp_tol_loose)?;
        if self.qp_tol_loose < self.qp_tol {
            return Err(Error::InvalidSetting {
                name: "qp_tol_loose",
                reason: "must be >= qp_tol".into(),
            });
        }
        if !(self.qp_loose_above >= 1.0 && self.qp_loose_above.is_finite()) {
            return Err(Error::InvalidSetting {
                name: "qp_loose_above",
                reason: "must be finite and >= 1".into(),
            });
        }
        if self.qp_max_iter == 0 {
            return Err(Error::InvalidSetting {
                name: "qp_max_iter",
                reason: "must be >= 1".into(),
            });
        }
        if !(self.qp_warm_push.is_finite() && self.qp_warm_push > 0.0 && self.qp_warm_push <= 1.0) {
            return Err(Error::InvalidSetting {
                name: "qp_warm_push",
                reason: format!("must be in (0, 1], got {}", self.qp_warm_push),
            });
        }
        if !(self.qp_warm_push_shift.is_finite()
            && self.qp_warm_push_shift > 0.0
            && self.qp_warm_push_shift <= 1.0)
        {
            return Err(Error::InvalidSetting {
                name: "qp_warm_push_shift",
                reason: format!("must be in (0, 1], got {}", self.qp_warm_push_shift),
            });
        }
        if self.seed_steering.is_empty() || self.seed_braking.is_empty() {
            return Err(Error::InvalidSetting {
                name: "seed_steering/seed_braking",
                reason: "need at least one value each".into(),
            });
        }
        if let Some(v) = self
            .seed_steering
            .iter()
            .chain(&self.seed_braking)
            .find(|v| !(v.is_finite() && v.abs() <= 1.0))
        {
            return Err(Error::InvalidSetting {
                name: "seed_steering/seed_braking",
                reason: format!("fractions must be in [-1, 1], got {v}"),
            });
        }
        if let Some(v) = self
            .seed_switch
            .iter()
            .find(|v| !(v.is_finite() && (0.0..1.0).contains(*v)))
        {
            return Err(Error::InvalidSetting {
                name: "seed_switch",
                reason: format!("fractions of the horizon must be in [0, 1), got {v}"),
            });
        }
        if self.seed_switch.is_empty() {
            return Err(Error::InvalidSetting {
                name: "seed_switch",
                reason: "need at least one value (0: constant-control seeds)".into(),
            });
        }
        if self.seed_max_iterations == 0 {
            return Err(Error::InvalidSetting {
                name: "seed_max_iterations",
                reason: "must be >= 1".into(),
            });
        }
        if self.seeds_to_solve == 0 {
            return Err(Error::InvalidSetting {
                name: "seeds_to_solve",
                reason: "must be >= 1".into(),
            });
        }
        Ok(())
    }
}

/// Builder of [`SqpSettings`]; `build()` validates.
#[derive(Debug, Clone)]
pub struct SqpSettingsBuilder(SqpSettings);

crate::builder::setters!(SqpSettingsBuilder, SqpSettings {
    max_iterations: usize,
    warm_max_iterations: usize,
    max_duration: Option<f64>,
    tol_kkt: f64,
    tol_feas: f64,
    tol_j1_star: f64,
    tol_j2: f64,
    warm_tol_j1: f64,
    warm_ocp1_track_scale: f64,
    warm_tol_j2: f64,
    warm_max_gap: f64,
    tol_step: f64,
    regularization: f64,
    regularization_min: f64,
    regularization_max: f64,
    armijo: f64,
    backtrack: f64,
    min_step: f64,
    penalty_init: f64,
    risk_penalty_init: f64,
    qp_tol: f64,
    qp_tol_loose: f64,
    qp_loose_above: f64,
    qp_max_iter: u32,
    qp_solver: QpSolverKind,
    qp_warm_start: bool,
    qp_warm_push: f64,
    qp_warm_after_shift: bool,
    qp_warm_push_shift: f64,
    seed_steering: Vec<f64>,
    seed_braking: Vec<f64>,
    seed_switch: Vec<f64>,
    seeds_to_solve: usize,
    seed_max_iterations: usize,
    objective: Objective,
    drive_w_delta: f64,
    drive_w_a: f64,
    drive_w_v: f64,
    drive_w_lat: f64,
    ocp2_curvature: bool,
    qp_shifted_warm: bool,
});

impl SqpSettingsBuilder {
    /// Validated settings.
    pub fn build(self) -> Result<SqpSettings> {
        self.0.validate()?;
        Ok(self.0)
    }
}
