//! Cold OCP1: the seed grid of constant-control rollouts, a few iterations from each
//! promising seed, the best continued to convergence.

use super::{Call, Ocp1, Saved, SeedInfo, TwoLevelSolver, Work, better, with_costs};
use crate::ocp::OcpProblem;
use crate::risk_map::RiskField;
use crate::sqp::SolveStatus;
use crate::sqp::level::LevelReport;

impl TwoLevelSolver {
    /// The seed grid: (index, steering command, acceleration, switch interval): for
    /// each switch time, steering-major; a later switch skips the straight seeds (they
    /// equal the constant ones).
    pub(super) fn seed_grid(&self) -> Vec<(usize, f64, f64, usize)> {
        let v = &self.problem.vehicle;
        let n = self.problem.intervals();
        let mut out = Vec::new();
        for fw in &self.settings.seed_switch {
            let switch = (fw * n as f64).round() as usize;
            for fs in &self.settings.seed_steering {
                if switch > 0 && *fs == 0.0 {
                    continue;
                }
                let ds = if *fs >= 0.0 {
                    fs * v.steer_max
                } else {
                    -fs * v.steer_min
                };
                for fb in &self.settings.seed_braking {
                    let a = (fb * v.accel_min).clamp(v.accel_min, v.accel_max);
                    out.push((out.len(), ds.clamp(v.steer_min, v.steer_max), a, switch));
                }
            }
        }
        out
    }

    /// Whether all node positions of `w` (k >= 1) are inside the bounds.
    fn inside(&self, w: &[f64]) -> bool {
        let b = self.problem.bounds();
        (1..=self.problem.intervals()).all(|k| {
            let x = OcpProblem::state(w, k);
            x[0] >= b.x[0] && x[0] <= b.x[1] && x[1] >= b.y[0] && x[1] <= b.y[1]
        })
    }

    /// Cold OCP1: scores the rollouts, runs a few iterations from each promising seed,
    /// continues the best to convergence (None if no seed was solved).
    pub(super) fn seeded_ocp1<M: RiskField>(
        &mut self,
        call: &Call<'_, M>,
        work: &mut Work,
    ) -> Option<Ocp1> {
        let (p, map, x0) = (&self.problem, call.map, &call.x0);
        let h = p.h();
        let mut scored: Vec<(f64, usize, f64, f64, usize, Vec<f64>)> = self
            .seed_grid()
            .into_iter()
            .map(|(i, ds, a, switch)| {
                let w = p.rollout_switched(x0, [a, 0.0], [a, ds], switch);
                let j1 = p.evaluate(&w, map).j1;
                let score = if self.inside(&w) { j1 } else { f64::INFINITY };
                (score, i, ds, a, switch, w)
            })
            .collect();
        scored.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let keep = self.settings.seeds_to_solve.min(scored.len());
        // phase 1: a few iterations from each promising seed
        let mut best: Option<(LevelReport, Saved, SeedInfo)> = None;
        let mut seeds_solved = 0;
        let max_iter = self.settings.max_iterations;
        let phase1 = self.settings.seed_max_iterations.min(max_iter);
        for (score, i, ds, a, switch, w) in scored.into_iter().take(keep) {
            if seeds_solved > 0 && call.out_of_time() {
                break;
            }
            self.risk.reset(&self.settings);
            self.risk.w = w;
            let rep = self
                .risk
                .solve(&call.level(&self.problem, &self.settings, 0.0, phase1));
            seeds_solved += 1;
            work.add(&rep);
            let rep = with_costs(&self.problem, rep, &self.risk.w, map);
            let seed = SeedInfo {
                index: i,
                steering: ds,
                accel: a,
                switch_time: switch as f64 * h,
                rollout_j1: score,
                warm: false,
            };
            if best.as_ref().is_none_or(|b| better(&rep, &b.0)) {
                best = Some((rep, Saved::of(&self.risk), seed));
            }
            if let Some(b) = &best
                && b.0.status.is_converged()
                && b.0.j1 <= 1e-12
            {
                break; // a zero-risk path cannot be beaten in J1
            }
        }
        let (mut rep1, saved, seed) = best?;
        saved.restore(&mut self.risk);
        // phase 2: continue the winner to convergence
        if rep1.status == SolveStatus::MaxIterations && rep1.iterations < max_iter {
            let more = max_iter - rep1.iterations;
            let rep = self
                .risk
                .solve(&call.level(&self.problem, &self.settings, 0.0, more));
            work.add(&rep);
            let ev = with_costs(&self.problem, rep, &self.risk.w, map);
            rep1 = rep1.continued_by(&ev);
        }
        Some(Ocp1 {
            report: rep1,
            seed: Some(seed),
            seeds_solved,
        })
    }
}
