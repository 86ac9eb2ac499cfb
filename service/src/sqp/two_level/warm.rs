//! The warm start: the stored solutions shifted by the time step, OCP1 from the better
//! shifted plan, OCP2 from its own shifted plan where that meets the new risk budget.

use std::time::Instant;

use super::shift::shift_plan;
use super::{
    Call, Ocp1, SeedInfo, TwoLevelResult, TwoLevelSolver, Work, sanitize_state, with_costs,
};
use crate::model::{NX, State};
use crate::risk_map::RiskField;

/// The blends of OCP2's shifted plan toward OCP1's solution tried as OCP2's warm
/// start (see `TwoLevelSolver::blended_steering_start`).
pub(super) const WARM_BLEND: &[f64] = &[0.25, 0.5, 0.75];

impl TwoLevelSolver {
    /// Warm two-level solve from the stored (shifted) solution; falls back to a cold
    /// solve if there is none or the warm OCP1 subproblem fails.
    pub fn solve_warm(&mut self, map: &impl RiskField, x0: [f64; 5]) -> TwoLevelResult {
        if !self.have_solution {
            return self.solve(map, x0);
        }
        let start = Instant::now();
        if let Some(r) = self.reject_input(map, &x0, start) {
            return r;
        }
        let x0 = sanitize_state(x0);
        // a plan that does not pass near the car is no warm start
        let gap = {
            let w = &self.steering.w;
            (w[0] - x0[0]).hypot(w[1] - x0[1])
        };
        if gap.is_nan() || gap > self.settings.warm_max_gap {
            tracing::debug!(
                "warm start: the shifted plan starts {gap:.3} m from x0 (> warm_max_gap {}): cold solve",
                self.settings.warm_max_gap
            );
            let mut r = self.solve(map, x0);
            r.result.total_time = start.elapsed().as_secs_f64();
            return r;
        }
        let call = Call {
            map,
            x0,
            start,
            deadline: self.deadline(start),
            warm: true,
            iters: self.settings.warm_max_iterations,
        };
        let mut work = Work::default();
        let Some(ocp1) = self.warm_ocp1(&call, &mut work) else {
            let mut r = self.solve(map, x0);
            r.result.total_time = start.elapsed().as_secs_f64();
            r.result.total_iterations += work.counts.iterations;
            return r;
        };
        self.finish(&call, ocp1, work)
    }

    /// Warm OCP1 from the better shifted plan, and OCP2's start point; None if OCP1
    /// ended unusably (the caller solves cold).
    pub(super) fn warm_ocp1<M: RiskField>(
        &mut self,
        call: &Call<'_, M>,
        work: &mut Work,
    ) -> Option<Ocp1> {
        let (map, x0) = (call.map, call.x0);
        // a warm start is near a solution: exact subproblems from the first one
        self.new_epoch();
        self.risk.far = false;
        self.steering.far = false;
        self.risk.warm = true;
        self.steering.warm = true;
        let j1_steering_start = self.choose_warm_risk_start(map, &x0, work);
        self.risk.steering_start_j1 = Some(j1_steering_start);
        self.risk.regularization = self.settings.regularization;
        let rep1 = self
            .risk
            .solve(&call.level(&self.problem, &self.settings, 0.0, call.iters));
        work.add(&rep1);
        if !rep1.status.is_usable() {
            tracing::debug!("warm OCP1 {:?}: cold solve", rep1.status);
            return None;
        }
        let rep1 = with_costs(&self.problem, rep1, &self.risk.w, map);
        // OCP2 starts from the shifted OCP2 plan if it meets the new risk budget; if the
        // map or x0 moved J1* so that it does not, from the new OCP1 solution, which
        // meets it by construction (the elastic budget would only halve the excess per
        // iteration when the Gauss-Newton cone cannot reach the budget in one step)
        let budget = rep1.j1 + self.problem.epsilon_for(rep1.j1);
        let misses = j1_steering_start > budget || !j1_steering_start.is_finite();
        if misses && let Some((theta, j1)) = self.blended_steering_start(map, &x0, budget, work) {
            tracing::debug!(
                "warm OCP2 start: shifted OCP2 J1 {j1_steering_start:.4e} > budget {budget:.4e}, blend theta {theta} J1 {j1:.4e}"
            );
        } else if misses {
            tracing::debug!(
                "warm OCP2 start: shifted OCP2 J1 {j1_steering_start:.4e} > budget {budget:.4e}, from OCP1"
            );
            self.steering.start_from(&self.risk);
            self.steering.reset(&self.settings);
            self.steering.far = false;
            // a warm cycle's OCP1 solution is near OCP2's solution too
            self.steering.subproblem.shifted_next();
        }
        // the shifted OCP2 plan simulated from x0, or the OCP1 solution (whose iterates
        // are all simulations from x0)
        self.steering.simulated_from = Some(x0);
        self.steering.regularization = self.settings.regularization;
        let seed = SeedInfo {
            index: usize::MAX,
            steering: f64::NAN,
            accel: f64::NAN,
            switch_time: f64::NAN,
            rollout_j1: f64::NAN,
            warm: true,
        };
        Some(Ocp1 {
            report: rep1,
            seed: Some(seed),
            seeds_solved: 0,
        })
    }

    /// OCP2's start where its shifted plan misses the new budget or leaves the area:
    /// the first blend `w2 + theta (w1 - w2)` of it (`w2`, simulated from x0) and
    /// OCP1's new solution (`w1`), theta in [`WARM_BLEND`], whose simulation from x0
    /// is inside the area and within the budget. Returns theta and its J1, or None
    /// (the steering iterate is then unchanged).
    ///
    /// Why: OCP1's solution meets the budget but is far from OCP2's optimum in J2 (a
    /// J2 of 4-5 times it in the latency bench's closed loop), and OCP2 needed its
    /// whole warm iteration cap from there; the shifted plan misses the budget often
    /// only by its last node leaving the area or by the map's change of J1*.
    pub(super) fn blended_steering_start(
        &mut self,
        map: &impl RiskField,
        x0: &State,
        budget: f64,
        work: &mut Work,
    ) -> Option<(f64, f64)> {
        let p = &self.problem;
        let tol = self.settings.tol_feas;
        let t0 = Instant::now();
        let mut found = None;
        for &theta in WARM_BLEND {
            for ((b, &w2), &w1) in self
                .blend
                .iter_mut()
                .zip(&self.steering.w)
                .zip(&self.risk.w)
            {
                *b = w2 + theta * (w1 - w2);
            }
            let j1 = p.simulate_evaluate(x0, &mut self.blend, map).j1;
            if j1 <= budget && p.position_excess(&self.blend) <= tol {
                found = Some((theta, j1));
                break;
            }
        }
        work.times.risk += t0.elapsed().as_secs_f64();
        if found.is_some() {
            std::mem::swap(&mut self.steering.w, &mut self.blend);
        }
        found
    }

    /// Sets OCP1's warm start: the shifted OCP1 solution or the shifted OCP2 solution,
    /// whichever has the lower J1 when its controls are simulated from `x0`, and leaves
    /// the shifted OCP2 solution simulated from `x0` as OCP2's start. Returns the J1 of
    /// the shifted OCP2 solution from `x0` (+inf if it leaves the area).
    ///
    /// The car drives the *steering* plan, so `x0` lies on the shifted OCP2 trajectory,
    /// not on the OCP1 one. Re-simulating OCP1's controls from it makes the path drift
    /// (a few cm of lateral offset and heading at 0.1 s grow over the horizon); on a
    /// tight risk valley such as paper case 3's pedestrian gap the drifted path has a
    /// J1 of 3-40 times J1* and the warm OCP1 needs 10+ iterations back. The OCP2 plan
    /// from `x0` is within eps of J1* (its budget) by construction.
    ///
    /// Work: the OCP2 plan is simulated and evaluated first; the OCP1 plan is simulated
    /// and linearised in one pass (it is OCP1's start in most cycles, 60 % in the
    /// latency bench's closed loop, and OCP1's first iteration reuses the
    /// linearisation), abandoned as soon as its partial J1 exceeds the OCP2 plan's. If
    /// the OCP2 plan wins, it is linearised once for both levels: OCP1 starts there, and
    /// OCP2 reuses it if it keeps its own start. `work` counts every linearisation,
    /// abandoned ones included.
    pub(super) fn choose_warm_risk_start(
        &mut self,
        map: &impl RiskField,
        x0: &State,
        work: &mut Work,
    ) -> f64 {
        let p = &self.problem;
        // The shifted OCP2 plan, simulated from x0 in place (it is OCP2's start either way).
        let tracing = tracing::enabled!(tracing::Level::TRACE);
        let gap: [f64; NX] = if tracing {
            std::array::from_fn(|i| x0[i] - self.steering.w[i])
        } else {
            [0.0; NX]
        };
        self.steering.w[..NX].copy_from_slice(x0);
        let j_steer = p.simulate_evaluate(x0, &mut self.steering.w, map).j1;
        let tol = self.settings.tol_feas;
        let score = |j: f64, w: &[f64]| {
            if p.position_excess(w) <= tol && j.is_finite() {
                j
            } else {
                f64::INFINITY
            }
        };
        let s_steer = score(j_steer, &self.steering.w);
        if tracing {
            let r = super::diagnose::part_risk(p, map, &self.steering.w);
            tracing::trace!(
                "warm shifted OCP2 risk by part {} (x0 - its node 0: {})",
                super::diagnose::list(&r),
                super::diagnose::list(&gap)
            );
        }
        // The shifted OCP1 plan: a partial J1 above s_steer loses whatever follows
        self.risk.w[..NX].copy_from_slice(x0);
        let (j_risk, sens, risk) = self.risk.simulate_linearize_below(p, x0, map, s_steer);
        work.add_linearization(sens, risk);
        let use_steering = j_risk.is_none_or(|j| s_steer < score(j, &self.risk.w));
        tracing::debug!(
            "warm OCP1 start: shifted OCP1 J1 {}, shifted OCP2 J1 {j_steer:.4e} -> {}",
            j_risk.map_or_else(|| format!("> {s_steer:.4e}"), |j| format!("{j:.4e}")),
            if use_steering { "OCP2" } else { "OCP1" }
        );
        if use_steering {
            let (sens, risk) = self.steering.linearize(p, map);
            work.add_linearization(sens, risk);
            self.risk.start_from(&self.steering);
        }
        // both start points are now simulations from x0
        self.risk.simulated_from = Some(*x0);
        s_steer
    }

    /// Moves both stored solutions forward by `dt` seconds ([`shift_plan`]: by
    /// re-simulation on the old controls, the tail extended by holding the last
    /// control, and braked back inside the area where that extension leaves it). A
    /// non-finite or negative `dt` is ignored.
    pub fn shift(&mut self, dt: f64) {
        if !dt.is_finite() || dt <= 0.0 || !self.have_solution {
            return;
        }
        let tol = self.settings.tol_feas;
        self.risk.w = shift_plan(&self.problem, &self.risk.w, dt, tol, &mut self.blend);
        self.steering.w = shift_plan(&self.problem, &self.steering.w, dt, tol, &mut self.blend);
        // the subproblem multipliers move with the plan (interpolated for a fraction of
        // an interval); the next subproblems start from them with
        // `qp_warm_after_shift` if dt is a whole number of intervals, otherwise (and by
        // default) from the start for a point near a solution (`riccati::Start::Shifted`,
        // which keeps them as floors with `qp_shifted_warm`)
        let j = dt / self.problem.h();
        for st in [&mut self.risk, &mut self.steering] {
            if (j - j.round()).abs() <= 1e-6 {
                st.subproblem.shift_warm(j.round() as usize);
            } else if j < self.problem.intervals() as f64 {
                st.subproblem.shift_fraction(j);
            } else {
                st.subproblem.cold_next();
            }
        }
    }
}
