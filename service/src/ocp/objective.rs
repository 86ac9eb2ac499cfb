//! The second level's objective J2 (paper eq. 20, and the drive objective of issue #22).
//!
//! - [`Objective::Paper`]: `J2 = sum_k h delta_s_k^2`, exact for piecewise-constant
//!   controls; the paper's steering effort, kept bit for bit (its figures and the pinned
//!   paper results are computed with it).
//! - [`Objective::Drive`] (the default): progress and comfort among the risk-minimal
//!   plans,
//!   `J2 = sum_{k=0}^{N-1} h (w_delta delta_s_k^2 + w_a a_k^2)
//!       + sum_{k=1}^{N} h w_v (v_k - v_ref)^2`.
//!   The control terms are exact integrals (controls are constant on each interval).
//!   The speed term is the right-endpoint rectangle rule on the node speeds: `v_0` is
//!   the fixed initial speed (a constant, left out), and the final speed gets a full
//!   weight `h`, which pulls the end of the horizon, where the next cycle starts, to
//!   `v_ref`. It keeps J2 diagonal in `w` (the exact integral of the piecewise-linear
//!   speed would couple neighbouring nodes). Units: v in m/s, delta_s in rad, a in
//!   m/s^2, so `w_v` is in s^2/m^2, `w_a` in s^4/m^2 and `w_delta` in 1/rad^2 (J2
//!   in s).
//! - The drive objective's lateral term, when the problem has a reference line
//!   ([`OcpProblem::set_reference_line`]) and `w_lat > 0`:
//!   `+ sum_{k=1}^{N} h w_lat D(x_k, y_k)^2`, `D` the saturated signed offset of the
//!   rear-axle midpoint from the line ([`super::reference_line`]; `w_lat` in 1/m^2:
//!   at `w_lat = w_v` a 1 m offset costs as much as a 1 m/s speed error). The same
//!   right-endpoint rule as the speed term.
//!
//! Without the lateral term both are separable quadratics in `w`:
//! [`OcpProblem::j2_diagonal`] gives each term's Hessian diagonal and gradient, and
//! both subproblem backends build OCP2's objective from it alone, so they agree entry
//! for entry. The lateral term is not quadratic: it is one more Gauss-Newton residual
//! `sqrt(h w_lat) D` per node, whose model [`OcpProblem::j2_lateral`] gives as a 2x2
//! block on `(x_k, y_k)` (exact gradient, Hessian `J'J`). Without a line (or with
//! `w_lat = 0`, or the paper's J2) it is absent and J2 is today's, bit for bit.

use serde::{Deserialize, Serialize};

use glam::DVec2;

use super::OcpProblem;
use super::reference_line::ReferenceLine;
use crate::model::NU;
use crate::{Error, Result};

/// Default `w_lat` of the lateral term (1/m^2). Measured (`measure_lateral_weight` in
/// the SQP's lateral tests: a line 1 m to the left of the plan, default settings
/// otherwise): on free road at 8 m/s, `w_lat` 0.1 / 0.3 / 1 / 3 leave 0.25 / 0.12 /
/// 0.00 / 0.01 m at the horizon's end with steering commands up to 0.09 / 0.16 / 0.28
/// / 0.40 rad (3 and above: bang at the 0.4 rad bound); on paper case 1 (the budget
/// binding) OCP2 takes 11 / 11 / 17 / 22 iterations. 0.3 closes most of an offset
/// within the horizon (the next cycles do the rest) with moderate steering and no
/// extra iterations, and stays a pull rather than a command.
pub const DEFAULT_LATERAL_WEIGHT: f64 = 0.3;

/// One lateral residual's Gauss-Newton model at node `node`: the 2x2 Hessian
/// `2 h w_lat grad D grad D'` and the gradient `2 h w_lat D grad D` in `(x_k, y_k)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LateralTerm {
    /// Node index k (1..=N).
    pub node: usize,
    /// `[[H_xx, H_xy], [H_xy, H_yy]]`.
    pub hess: [[f64; 2]; 2],
    /// `[g_x, g_y]`.
    pub grad: [f64; 2],
}

/// Which J2 the second level minimises (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// The paper's `J2 = integral delta_s^2`: reproduces the paper's figures and results.
    Paper,
    /// Steering, acceleration and the speed's distance from `v_ref`, weighted.
    #[default]
    Drive,
}

impl Objective {
    /// The name used in TOML and on the command line (`paper`, `drive`).
    pub fn name(self) -> &'static str {
        match self {
            Objective::Paper => "paper",
            Objective::Drive => "drive",
        }
    }
}

impl std::fmt::Display for Objective {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Objective {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "paper" => Ok(Objective::Paper),
            "drive" => Ok(Objective::Drive),
            _ => Err(format!(
                "unknown objective `{s}`: expected `drive` (progress to v_ref, the default) or `paper` (the paper's J2 = integral delta_s^2)"
            )),
        }
    }
}

/// Weights of the drive objective (see the module docs for units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveWeights {
    /// `w_delta`, on the steering command squared (1/rad^2).
    pub delta: f64,
    /// `w_a`, on the acceleration squared (s^4/m^2).
    pub accel: f64,
    /// `w_v`, on the speed error squared (s^2/m^2).
    pub speed: f64,
}

impl DriveWeights {
    /// The defaults. `w_a = w_v = 1`: on free road the speed error then closes like
    /// the linear-quadratic tracker `a = -(v - v_ref) / tau` with `tau = sqrt(w_a /
    /// w_v) = 1 s`, well inside the 2.5 s horizon (a 5 m/s deficit is mostly made up
    /// within the horizon, near the 2 m/s^2 limit at first) without the full-throttle
    /// bang of a speed-only objective. `w_delta = 10`: lateral acceleration is about
    /// `v^2 delta / L`, so this weighs a steering command like the equal longitudinal
    /// acceleration at about 3 m/s (the equivalence grows as `v^4`); steering stays
    /// cheap enough that the risk constraint, not J2, decides where the path goes,
    /// and costly enough to keep the paper's least-steering choice among equal-risk
    /// paths (a 0.1 rad command costs as much as a 0.32 m/s speed error).
    pub const DEFAULT: DriveWeights = DriveWeights {
        delta: 10.0,
        accel: 1.0,
        speed: 1.0,
    };

    /// Each weight finite and >= 0, at least one > 0.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("drive_w_delta", self.delta),
            ("drive_w_a", self.accel),
            ("drive_w_v", self.speed),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::InvalidSetting {
                    name,
                    reason: format!("must be finite and >= 0, got {v}"),
                });
            }
        }
        if self.delta + self.accel + self.speed <= 0.0 {
            return Err(Error::InvalidSetting {
                name: "drive_w_delta/drive_w_a/drive_w_v",
                reason: "at least one drive weight must be > 0".into(),
            });
        }
        Ok(())
    }
}

/// J2 as the OCP evaluates it: the objective with its weights.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum J2Objective {
    /// `sum_k h delta_s_k^2`.
    Paper,
    /// The drive objective with these weights.
    Drive(DriveWeights),
}

impl J2Objective {
    /// J2 of a plan outside an [`OcpProblem`] (the cycle's fallback): interval length
    /// `h`, the piecewise-constant controls `[a, delta_s]` of the N intervals and the
    /// speeds `v_1..v_N` of the nodes after the first; the formula of
    /// [`OcpProblem::j2`].
    pub fn of_plan(
        self,
        h: f64,
        controls: &[[f64; NU]],
        speeds: impl IntoIterator<Item = f64>,
        v_ref: f64,
    ) -> f64 {
        match self {
            J2Objective::Paper => controls.iter().map(|u| h * u[1].powi(2)).sum(),
            J2Objective::Drive(wt) => {
                let c: f64 = controls
                    .iter()
                    .map(|&[a, ds]| h * (wt.delta * ds * ds + wt.accel * a * a))
                    .sum();
                let v: f64 = speeds
                    .into_iter()
                    .map(|v| h * wt.speed * (v - v_ref).powi(2))
                    .sum();
                c + v
            }
        }
    }
}

/// The position `(x_k, y_k)` of node k of `w` (the rear-axle midpoint).
fn node_position(w: &[f64], k: usize) -> DVec2 {
    let i = OcpProblem::xi(k);
    DVec2::new(w[i], w[i + 1])
}

/// One separable term of J2: the variable's index in `w`, the Hessian's diagonal
/// entry and the gradient at `w` (J2's Hessian is diagonal).
pub type J2Term = (usize, f64, f64);

impl OcpProblem {
    /// J2 at `w` (see the module docs).
    pub fn j2(&self, w: &[f64]) -> f64 {
        let h = self.h();
        match self.objective {
            // summed exactly as before the drive objective existed (bit-identical)
            J2Objective::Paper => (0..self.intervals)
                .map(|k| h * w[Self::ui(k) + 1].powi(2))
                .sum(),
            J2Objective::Drive(wt) => {
                let v_ref = self.v_ref();
                let controls: f64 = (0..self.intervals)
                    .map(|k| {
                        let [a, ds] = Self::control(w, k);
                        h * (wt.delta * ds * ds + wt.accel * a * a)
                    })
                    .sum();
                let speed: f64 = (1..=self.intervals)
                    .map(|k| h * wt.speed * (w[Self::xi(k) + 3] - v_ref).powi(2))
                    .sum();
                match self.lateral_line() {
                    None => controls + speed,
                    Some((line, wl)) => {
                        let lateral: f64 = (1..=self.intervals)
                            .map(|k| h * wl * line.offset(node_position(w, k)).0.powi(2))
                            .sum();
                        controls + speed + lateral
                    }
                }
            }
        }
    }

    /// The lateral term's Gauss-Newton blocks at `w`, one per node k = 1..N (none
    /// without the term: see the module docs).
    pub fn j2_lateral<'a>(&'a self, w: &'a [f64]) -> impl Iterator<Item = LateralTerm> + 'a {
        let h = self.h();
        let line = self.lateral_line();
        (1..=self.intervals).filter_map(move |k| {
            let (line, wl) = line?;
            let (d, g) = line.offset(node_position(w, k));
            let c = 2.0 * h * wl;
            Some(LateralTerm {
                node: k,
                hess: [
                    [c * g.x * g.x, c * g.x * g.y],
                    [c * g.x * g.y, c * g.y * g.y],
                ],
                grad: [c * d * g.x, c * d * g.y],
            })
        })
    }

    /// The line and `w_lat` when the lateral term is on (the drive objective, a line,
    /// `w_lat > 0`).
    fn lateral_line(&self) -> Option<(&ReferenceLine, f64)> {
        match self.objective {
            J2Objective::Drive(_) if self.lateral_weight > 0.0 => self
                .reference_line
                .as_ref()
                .map(|l| (l, self.lateral_weight)),
            _ => None,
        }
    }

    /// The reference line of the lateral term, if any.
    pub fn reference_line(&self) -> Option<&ReferenceLine> {
        self.reference_line.as_ref()
    }

    /// Sets the drive objective's reference line (`None`: no lateral term). A
    /// subproblem solver built before keeps its sparsity: give the line before
    /// building the solver (the clarabel backend reserves the `(x_k, y_k)` entries
    /// only for a problem with a line).
    pub fn set_reference_line(&mut self, line: Option<ReferenceLine>) {
        self.reference_line = line;
    }

    /// `w_lat` of the lateral term (1/m^2).
    pub fn lateral_weight(&self) -> f64 {
        self.lateral_weight
    }

    /// Sets `w_lat` (finite and >= 0; 0: the lateral term is off).
    pub fn set_lateral_weight(&mut self, w_lat: f64) -> Result<()> {
        crate::validate::non_negative("drive_w_lat", w_lat)?;
        self.lateral_weight = w_lat;
        Ok(())
    }

    /// J2's terms `(index, d^2 J2 / dw_i^2, dJ2 / dw_i)` at `w`, each index once; every
    /// variable not listed has zero curvature and gradient. The one description of J2's
    /// derivatives both subproblem backends use.
    pub fn j2_diagonal<'a>(&'a self, w: &'a [f64]) -> impl Iterator<Item = J2Term> + 'a {
        let h = self.h();
        let v_ref = self.v_ref();
        let objective = self.objective;
        (0..=self.intervals).flat_map(move |k| {
            let (u, v) = (Self::ui(k), Self::xi(k) + 3);
            let control = k < self.intervals;
            let term = |i: usize, wt: f64, target: f64| {
                let hd = 2.0 * h * wt;
                (i, hd, hd * (w[i] - target))
            };
            let out: [Option<J2Term>; NU + 1] = match objective {
                // 2h and 2h delta_s, in the paper's order of operations
                J2Objective::Paper => [
                    None,
                    control.then(|| (u + 1, 2.0 * h, 2.0 * h * w[u + 1])),
                    None,
                ],
                J2Objective::Drive(wt) => [
                    control.then(|| term(u, wt.accel, 0.0)),
                    control.then(|| term(u + 1, wt.delta, 0.0)),
                    (k >= 1).then(|| term(v, wt.speed, v_ref)),
                ],
            };
            out.into_iter().flatten()
        })
    }

    /// The J2 in use.
    pub fn objective(&self) -> J2Objective {
        self.objective
    }

    /// Sets J2 (weights validated).
    pub fn set_objective(&mut self, objective: J2Objective) -> Result<()> {
        if let J2Objective::Drive(wt) = objective {
            wt.validate()?;
        }
        self.objective = objective;
        Ok(())
    }

    /// The drive objective's reference speed (m/s): the setting, else the scenario's
    /// initial speed.
    pub fn v_ref(&self) -> f64 {
        self.v_ref.unwrap_or(self.x0[3])
    }

    /// The reference speed setting (`None`: the scenario's initial speed).
    pub fn v_ref_setting(&self) -> Option<f64> {
        self.v_ref
    }

    /// Sets the drive objective's reference speed (m/s, finite and >= 0); `None` = the
    /// scenario's initial speed.
    pub fn set_v_ref(&mut self, v_ref: Option<f64>) -> Result<()> {
        if let Some(v) = v_ref
            && !(v.is_finite() && v >= 0.0)
        {
            return Err(Error::InvalidSetting {
                name: "v_ref",
                reason: format!("must be finite and >= 0 (m/s), got {v}"),
            });
        }
        self.v_ref = v_ref;
        Ok(())
    }
}
