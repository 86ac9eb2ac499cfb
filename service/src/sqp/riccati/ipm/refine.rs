//! The residual of the Newton system and the iterative refinement of a direction.

use super::RiccatiQp;
use crate::model::{NX, NXU};
use crate::sqp::riccati::stage::{KktStage, StageQp};
use crate::sqp::riccati::{dot, max_abs};

impl RiccatiQp {
    /// Residual of the Newton system at `(dz, dpi)`: writes `res_q = -qlin - K_zz dz -
    /// E'dpi`, `res_c = -re - E dz` (their largest entries into `kkt_max`); returns its
    /// largest entry.
    #[inline(always)]
    pub(in crate::sqp::riccati) fn kkt_residual(&mut self, data: &StageQp) -> f64 {
        let n = self.n;
        let adz = if data.quad {
            self.rho * dot(&self.ag, &self.dz)
        } else {
            0.0
        };
        let (dz, dpi, qlin, re, ag) = (
            &self.dz[..],
            &self.dpi[..],
            &self.qlin[..],
            &self.re[..],
            &self.ag[..],
        );
        let (res_q, res_c) = (&mut self.res_q[..], &mut self.res_c[..]);
        for i in 0..NX {
            res_c[i] = -re[i] - dz[i];
        }
        for k in 0..=n {
            let o = NXU * k;
            let q = &self.fac.qm[k];
            let pik: &[f64; NX] = dpi[NX * k..].first_chunk().expect("5N + 5");
            if k == n {
                let zk: &[f64; NX] = dz[o..].first_chunk().expect("7N + 5");
                for a in 0..NX {
                    let mut v = 0.0;
                    for b in 0..NX {
                        v += q[a][b] * zk[b];
                    }
                    v += pik[a];
                    if data.quad {
                        v += adz * ag[o + a];
                    }
                    res_q[o + a] = -qlin[o + a] - v;
                }
                break;
            }
            let zk: &[f64; NXU + NX] = dz[o..].first_chunk().expect("7N + 5");
            let pin: &[f64; NX] = dpi[NX * (k + 1)..].first_chunk().expect("5N + 5");
            let stage = KktStage {
                q,
                d: &data.dynamics[k],
                dt: &self.tr.dynamics[k],
                zk,
                pik,
                pin,
                qlin: qlin[o..].first_chunk().expect("7N + 5"),
                ag: ag[o..].first_chunk().expect("7N + 5"),
                re: re[NX * (k + 1)..].first_chunk().expect("5N + 5"),
            };
            let rq = res_q[o..].first_chunk_mut().expect("7N + 5");
            let rc = res_c[NX * (k + 1)..].first_chunk_mut().expect("5N + 5");
            match (data.quad, self.tr.hess_symmetric) {
                (true, true) => stage.residual::<true, true>(adz, rq, rc),
                (true, false) => stage.residual::<true, false>(adz, rq, rc),
                (false, true) => stage.residual::<false, true>(adz, rq, rc),
                (false, false) => stage.residual::<false, false>(adz, rq, rc),
            }
        }
        let (mq, mc) = (max_abs(res_q), max_abs(res_c));
        self.kkt_max = [mq, mc];
        mq.max(mc)
    }

    /// Whether the last `kkt_residual` is below `REFINE_FRAC` of the termination test's
    /// tolerances (stationarity against `gscale`, the equalities against `bscale`).
    /// For a QP the step's new stationarity and equality residuals are `(1 - alpha)`
    /// the old ones plus `alpha` the Newton system's residual (its other rows, `ds` and
    /// `dlam`, are solved exactly), so a residual that far below what the test accepts
    /// cannot change whether or when it passes: refining it costs solves for nothing.
    #[inline(always)]
    pub(in crate::sqp::riccati) fn newton_residual_small(&self) -> bool {
        let t = self.refine_frac * self.settings.tol;
        self.kkt_max[0] <= t * self.gscale && self.kkt_max[1] <= t * self.bscale
    }

    /// One refinement step: solves `K (ez, epi) = (res_q, res_c)` and adds it.
    #[inline(always)]
    pub(super) fn refine(&mut self, data: &StageQp) {
        std::mem::swap(&mut self.dz, &mut self.ez);
        std::mem::swap(&mut self.dpi, &mut self.epi);
        std::mem::swap(&mut self.qlin, &mut self.res_q);
        std::mem::swap(&mut self.re, &mut self.res_c);
        // now qlin = res_q, re = res_c: K (dz, dpi) = (-(-1) res_q, 1 res_c)
        self.full_solve(data, -1.0, 1.0);
        std::mem::swap(&mut self.qlin, &mut self.res_q);
        std::mem::swap(&mut self.re, &mut self.res_c);
        for (e, d) in self.ez.iter().zip(self.dz.iter_mut()) {
            *d += e;
        }
        for (e, d) in self.epi.iter().zip(self.dpi.iter_mut()) {
            *d += e;
        }
    }
}
