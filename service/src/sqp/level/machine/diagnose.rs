//! A trace of OCP2's full step against its models (issue #19): why the line search
//! shortens a step; and of OCP1's step (why the warm OCP1 stops short). Only when `riskplan_service::sqp::level` traces; it re-evaluates
//! the full step twice (with and without re-simulating the states), so it changes no
//! iterate and no count (the solve's work figures leave it out).
//!
//! Each line: the iterate's J1, the budget, J1 at `w + dw` by the cone's Gauss-Newton
//! model (`j1_model`), by the risk map at the QP's (linearised) states (`j1_lin`) and
//! at the re-simulated states the line search tries (`j1_sim`); J2 likewise (`j2_pred`:
//! the subproblem's quadratic model without the regularisation, which with the
//! budget's curvature also carries that term); the simulated trial's position / speed
//! bound excess `pe` (l1-penalised by `rho`), and the merit change against Armijo's
//! bound. `alpha` is the step length the line search ended with; `wstop` whether the
//! warm termination test applies (false in the bench's converged references).

use super::{Costs, Level, Point, Search};
use crate::model::{NX, NXU};
use crate::ocp::{OcpProblem, Stage};
use crate::risk_map::RiskField;
use crate::sqp::subproblem::StepModel;

impl<M: RiskField> Level<'_, '_, M> {
    /// Traces the full step of the last line search (OCP2 only; see the module docs).
    pub(super) fn trace_full_step(
        &self,
        cur: &Point,
        model: &StepModel,
        search: &Search,
        dir: f64,
    ) {
        if self.stage != Stage::Steering || !tracing::enabled!(tracing::Level::TRACE) {
            return;
        }
        let (st, p, map) = (&*self.st, self.call.problem, self.call.map);
        let dw = st.subproblem.step();
        let wp: Vec<f64> = st.w.iter().zip(dw).map(|(a, b)| a + b).collect();
        let lin = p.evaluate(&wp, map);
        let mut ws = wp.clone();
        let Some(sim) = p.simulate_evaluate_below(self.call.x0, &mut ws, map, f64::INFINITY) else {
            return;
        };
        let dw2: f64 = dw.iter().map(|v| v * v).sum();
        let j2_pred = cur.j2 + model.q_dw + 0.5 * model.dw_p_dw - st.regularization * dw2;
        let costs = Costs {
            j1: sim.j1,
            j2: sim.j2,
            defect_l1: 0.0,
            defect_inf: 0.0,
        };
        let tp = self.point(&costs, &ws);
        tracing::trace!(
            "OCP2 full step: it {} wstop {} curv {} alpha {:.3e} step {:.2e} budget {:.6e} j1 {:.6e} j1_model {:.6e} j1_lin {:.6e} j1_sim {:.6e} j2 {:.6e} j2_pred {:.6e} j2_lin {:.6e} j2_sim {:.6e} pe {:.3e} rho {:.3e} rho_r {:.3e} dmerit {:.3e} armijo {:.3e} mu {:.2e}",
            self.it,
            self.warm_threshold(cur.j1, cur.j2).is_some(),
            self.curvature_used,
            search.alpha,
            model.step,
            self.call.budget,
            cur.j1,
            self.model_j1(dw),
            lin.j1,
            sim.j1,
            cur.j2,
            j2_pred,
            lin.j2,
            sim.j2,
            p.position_excess(&ws),
            st.penalty,
            st.risk_penalty,
            tp.merit - cur.merit,
            self.call.settings.armijo * dir,
            st.regularization,
        );
    }

    /// Traces OCP1's step (issue #19: why the warm OCP1 stops short): the predicted
    /// decrease, with and without the regularisation's `mu ||dw||^2`, the first-order
    /// decrease `-q'dw`, and J1's gain at the full step by the Gauss-Newton model and
    /// at the re-simulated trial. Only when `riskplan_service::sqp::level` traces.
    pub(super) fn trace_risk_step(&self, cur: &Point, model: &StepModel, search: &Search) {
        if self.stage != Stage::Risk || !tracing::enabled!(tracing::Level::TRACE) {
            return;
        }
        let (st, p, map) = (&*self.st, self.call.problem, self.call.map);
        let dw = st.subproblem.step();
        let mut ws: Vec<f64> = st.w.iter().zip(dw).map(|(a, b)| a + b).collect();
        let Some(sim) = p.simulate_evaluate_below(self.call.x0, &mut ws, map, f64::INFINITY) else {
            return;
        };
        let dw2: f64 = dw.iter().map(|v| v * v).sum();
        let pred = model.predicted_decrease();
        self.trace_risk_step_parts(dw);
        tracing::trace!(
            "OCP1 step: it {} wstop {} j1 {:.9e} eps {:.3e} pred {:.3e} pred_nomu {:.3e} lin_dec {:.3e} gn_gain {:.3e} sim_gain {:.3e} alpha {:.3e} mu {:.2e} stat {:.2e}",
            self.it,
            self.warm_threshold(cur.j1, cur.j2).is_some(),
            cur.j1,
            p.epsilon_for(cur.j1),
            pred,
            pred + st.regularization * dw2,
            -model.q_dw,
            cur.j1 - self.model_j1(dw),
            cur.j1 - sim.j1,
            search.alpha,
            st.regularization,
            model.stationarity,
        );
    }

    /// Traces how OCP1's step `dw` changes the residuals by part of each block's
    /// variables (session 23: where the Gauss-Newton curvature `||J dw||^2` comes from):
    /// `||J_k dw_part||^2` summed over the blocks for the position along the heading
    /// (`track`) and across it (`normal`), the heading, speed, steering, acceleration,
    /// steering rate, and `total` = `||J dw||^2` (parts that cancel sum to more).
    fn trace_risk_step_parts(&self, dw: &[f64]) {
        let (st, p) = (&*self.st, self.call.problem);
        let (lin, n) = (&st.lin, p.intervals());
        let per_sample = lin.residuals_per_sample();
        let mut parts = [0.0f64; 8];
        for k in 0..=n {
            let (base, width) = (OcpProblem::xi(k), if k < n { NXU } else { NX });
            let lo = k * per_sample * p.substeps();
            let hi = if k < n {
                lo + per_sample * p.substeps()
            } else {
                lo + per_sample
            };
            let (sn, cs) = st.w[base + 2].sin_cos();
            let (tr, nr) = (
                cs * dw[base] + sn * dw[base + 1],
                -sn * dw[base] + cs * dw[base + 1],
            );
            let mut vecs = [[0.0f64; NXU]; NXU];
            vecs[0][..2].copy_from_slice(&[tr * cs, tr * sn]);
            vecs[1][..2].copy_from_slice(&[-nr * sn, nr * cs]);
            for (j, v) in vecs.iter_mut().enumerate().take(width).skip(2) {
                v[j] = dw[base + j];
            }
            for row in &lin.jr[lo..hi] {
                let mut tot = 0.0;
                for (part, v) in parts.iter_mut().zip(&vecs) {
                    let d: f64 = row[..width].iter().zip(v).map(|(a, b)| a * b).sum();
                    *part += d * d;
                    tot += d;
                }
                parts[NXU] += tot * tot;
            }
        }
        tracing::trace!(
            "OCP1 parts: it {} track {:.3e} normal {:.3e} phi {:.3e} v {:.3e} delta {:.3e} a {:.3e} ds {:.3e} total {:.3e}",
            self.it,
            parts[0],
            parts[1],
            parts[2],
            parts[3],
            parts[4],
            parts[5],
            parts[6],
            parts[7]
        );
    }

    /// Traces OCP1's iterate (issue #19, session 21: how far the warm start is from the
    /// optimum, in speed or in path), at the level's start and where it converges:
    /// `a`, `delta_s` per interval, `v`, `x`, `y` per node.
    pub(super) fn trace_risk_point(&self, what: &str) {
        if self.stage != Stage::Risk || !tracing::enabled!(tracing::Level::TRACE) {
            return;
        }
        let (w, n) = (&self.st.w, self.call.problem.intervals());
        let list = |f: &dyn Fn(usize) -> f64, m: usize| {
            (0..m)
                .map(|k| format!("{:.5e}", f(k)))
                .collect::<Vec<_>>()
                .join(",")
        };
        tracing::trace!(
            "OCP1 point {what}: it {} a {} d {} v {} x {} y {}",
            self.it,
            list(&|k| w[OcpProblem::ui(k)], n),
            list(&|k| w[OcpProblem::ui(k) + 1], n),
            list(&|k| w[OcpProblem::xi(k) + 3], n + 1),
            list(&|k| w[OcpProblem::xi(k)], n + 1),
            list(&|k| w[OcpProblem::xi(k) + 1], n + 1),
        );
    }

    /// J1's Gauss-Newton model `||r + J dw||^2` at the iterate's linearisation.
    fn model_j1(&self, dw: &[f64]) -> f64 {
        let (lin, p) = (&self.st.lin, self.call.problem);
        let (n, s, q) = (p.intervals(), p.substeps(), lin.residuals_per_sample());
        let mut j1 = 0.0;
        for k in 0..=n {
            let width = if k < n { NXU } else { NX };
            let lo = k * s * q;
            let hi = if k < n { lo + s * q } else { lo + q };
            let o = OcpProblem::xi(k);
            for (row, &r) in lin.jr[lo..hi].iter().zip(&lin.r[lo..hi]) {
                let v = r + (0..width).map(|a| row[a] * dw[o + a]).sum::<f64>();
                j1 += v * v;
            }
        }
        j1
    }
}
