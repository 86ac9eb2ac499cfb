//! The reach bound of [`super::MovingRisk::near`] over the objects in lanes of four
//! (structure of arrays), so that one call tests four objects per vector operation
//! instead of walking the objects one by one: the J1 sample loop asks this once per
//! sample and pass, and at 10 objects the scalar walk cost more than the static map.

use glam::DVec2;

use super::MovingObject;

/// Objects per lane group.
const LANES: usize = 4;
/// Objects the bound covers (one bit each in [`super::Near`]).
pub(super) const CULLED: usize = 64;

/// Four objects' predicted-centre data and reach radii (padding lanes are masked off).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct Lane {
    cx: [f64; LANES],
    cy: [f64; LANES],
    vx: [f64; LANES],
    vy: [f64; LANES],
    reach: [f64; LANES],
}

/// The lanes of the first [`CULLED`] objects with their reach radii.
#[derive(Debug, Clone, PartialEq, Default)]
pub(super) struct Lanes {
    lanes: Vec<Lane>,
    /// One bit per object in the lanes.
    mask: u64,
}

impl Lanes {
    pub(super) fn new(objects: &[MovingObject], reach: impl Iterator<Item = f64>) -> Self {
        let n = objects.len().min(CULLED);
        let mut lanes = vec![Lane::default(); n.div_ceil(LANES)];
        for (i, (o, r)) in objects.iter().zip(reach).take(n).enumerate() {
            let (l, k) = (&mut lanes[i / LANES], i % LANES);
            l.cx[k] = o.centre.x;
            l.cy[k] = o.centre.y;
            l.vx[k] = o.velocity.x;
            l.vy[k] = o.velocity.y;
            l.reach[k] = r;
        }
        let mask = if n == CULLED {
            u64::MAX
        } else {
            (1u64 << n) - 1
        };
        Self { lanes, mask }
    }

    /// Bit `i` set for object `i` if `|centre - (c_i + v_i t)| < reach_i + grow` or the
    /// distance is not finite: the same arithmetic as one object at a time (glam's
    /// `(centre - (c + v * t)).length_squared()`), so the same bits.
    #[inline]
    pub(super) fn bits(&self, centre: DVec2, grow: f64, t: f64) -> u64 {
        #[cfg(target_arch = "x86_64")]
        if crate::model::avx2() {
            // SAFETY: the CPU has AVX2.
            return unsafe { self.bits_avx2(centre, grow, t) };
        }
        self.bits_kernel(centre, grow, t)
    }

    /// [`Lanes::bits_kernel`] in AVX2 intrinsics: the same operations (multiply, add,
    /// subtract, compare; no FMA) on four objects at once, so the same bits.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn bits_avx2(&self, centre: DVec2, grow: f64, t: f64) -> u64 {
        use std::arch::x86_64::*;
        let (px, py) = (_mm256_set1_pd(centre.x), _mm256_set1_pd(centre.y));
        let (tt, gg) = (_mm256_set1_pd(t), _mm256_set1_pd(grow));
        let inf = _mm256_set1_pd(f64::INFINITY);
        let abs = _mm256_castsi256_pd(_mm256_set1_epi64x(i64::MAX));
        let mut bits = 0u64;
        for (g, l) in self.lanes.iter().enumerate() {
            // SAFETY: each array is four f64; unaligned loads.
            let (cx, cy, vx, vy, reach) = unsafe {
                (
                    _mm256_loadu_pd(l.cx.as_ptr()),
                    _mm256_loadu_pd(l.cy.as_ptr()),
                    _mm256_loadu_pd(l.vx.as_ptr()),
                    _mm256_loadu_pd(l.vy.as_ptr()),
                    _mm256_loadu_pd(l.reach.as_ptr()),
                )
            };
            let dx = _mm256_sub_pd(px, _mm256_add_pd(cx, _mm256_mul_pd(vx, tt)));
            let dy = _mm256_sub_pd(py, _mm256_add_pd(cy, _mm256_mul_pd(vy, tt)));
            let d2 = _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy));
            let r = _mm256_add_pd(reach, gg);
            let inside = _mm256_cmp_pd::<_CMP_LT_OQ>(d2, _mm256_mul_pd(r, r));
            // not finite: |d2| not below infinity, or NaN (unordered)
            let odd = _mm256_cmp_pd::<_CMP_NLT_UQ>(_mm256_and_pd(d2, abs), inf);
            let m = _mm256_movemask_pd(_mm256_or_pd(inside, odd)) as u64;
            bits |= m << (LANES * g);
        }
        bits & self.mask
    }

    #[inline(always)]
    fn bits_kernel(&self, centre: DVec2, grow: f64, t: f64) -> u64 {
        let mut bits = 0u64;
        for (g, l) in self.lanes.iter().enumerate() {
            let mut m = 0u64;
            for k in 0..LANES {
                let dx = centre.x - (l.cx[k] + l.vx[k] * t);
                let dy = centre.y - (l.cy[k] + l.vy[k] * t);
                let d2 = dx * dx + dy * dy;
                let r = l.reach[k] + grow;
                m |= u64::from(d2 < r * r || !d2.is_finite()) << k;
            }
            bits |= m << (LANES * g);
        }
        bits & self.mask
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bound one object at a time, as `MovingRisk::near` computed it before lanes.
    fn reference(objects: &[MovingObject], reach: &[f64], centre: DVec2, grow: f64, t: f64) -> u64 {
        let mut bits = 0u64;
        for (i, (o, r)) in objects.iter().zip(reach).take(CULLED).enumerate() {
            let d2 = (centre - (o.centre + o.velocity * t)).length_squared();
            let reach = r + grow;
            if d2 < reach * reach || !d2.is_finite() {
                bits |= 1 << i;
            }
        }
        bits
    }

    fn uniform(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (*state >> 11) as f64 / (1u64 << 53) as f64
    }

    fn object(centre: DVec2, velocity: DVec2) -> MovingObject {
        MovingObject {
            centre,
            velocity,
            direction: velocity.normalize_or(DVec2::X),
            half_length: 2.0,
            half_width: 1.0,
            risk: 1.0,
            points: 1,
        }
    }

    /// Both paths (the AVX2 one where the CPU has it, and the portable kernel) give the
    /// one-at-a-time bits, for every object count up to past 64.
    fn check(objects: &[MovingObject], reach: &[f64], centre: DVec2, grow: f64, t: f64) {
        let lanes = Lanes::new(objects, reach.iter().copied());
        let want = reference(objects, reach, centre, grow, t);
        assert_eq!(lanes.bits(centre, grow, t), want, "{centre} {grow} {t}");
        assert_eq!(
            lanes.bits_kernel(centre, grow, t),
            want,
            "{centre} {grow} {t}"
        );
    }

    #[test]
    fn lanes_give_the_bits_of_one_object_at_a_time() {
        let mut rng = 3u64;
        for n in [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 31, 63, 64, 65, 70] {
            let objects: Vec<MovingObject> = (0..n)
                .map(|_| {
                    let c = DVec2::new(uniform(&mut rng), uniform(&mut rng)) * 60.0 - 30.0;
                    let v = DVec2::from_angle(uniform(&mut rng) * 6.3) * 15.0 * uniform(&mut rng);
                    object(c, v)
                })
                .collect();
            let reach: Vec<f64> = (0..n).map(|_| 1.0 + 4.0 * uniform(&mut rng)).collect();
            for _ in 0..500 {
                let centre = DVec2::new(uniform(&mut rng), uniform(&mut rng)) * 80.0 - 40.0;
                let t = -0.5 + 3.5 * uniform(&mut rng);
                check(&objects, &reach, centre, 5.0 * uniform(&mut rng), t);
            }
        }
    }

    #[test]
    fn lanes_keep_the_edge_and_non_finite_cases_as_before() {
        // at distance exactly 5 (3-4-5) from an object's centre: kept only strictly inside
        let objects = [object(DVec2::new(1.0, 2.0), DVec2::new(2.0, 0.0)); 5];
        let reach = [4.0, 4.5, 5.0 - 0.25, 5.5, 1.0];
        for (grow, t) in [(1.0, 0.0), (0.5, 0.0), (0.25, 0.0), (0.0, 0.0), (1.0, 0.5)] {
            let at = DVec2::new(1.0 + 2.0 * t + 3.0, 2.0 + 4.0);
            check(&objects, &reach, at, grow, t);
        }
        // reach + grow = 5 (not kept), 5.5, 5.75, 6.5 (kept), 2 (not kept)
        let lanes = Lanes::new(&objects, reach.iter().copied());
        assert_eq!(lanes.bits(DVec2::new(4.0, 6.0), 1.0, 0.0), 0b01110);
        // NaN or infinite distances are kept (the evaluation then sanitises to 0)
        let odd = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e200, -1e200];
        for &v in &odd {
            check(&objects, &reach, DVec2::new(v, 0.0), 1.0, 0.5);
            check(&objects, &reach, DVec2::new(0.0, 0.0), v, 0.5);
            check(&objects, &reach, DVec2::new(0.0, 0.0), 1.0, v);
            let far = [object(DVec2::new(v, 1.0), DVec2::new(1.0, v)); 3];
            check(&far, &reach[..3], DVec2::new(0.0, 0.0), 1.0, 0.5);
            check(&objects, &[v; 5], DVec2::new(2.0, 2.0), 1.0, 0.5);
        }
        let kept = Lanes::new(&objects, reach.iter().copied()).bits(DVec2::NAN, 1.0, 0.0);
        assert_eq!(kept, 0b11111);
    }
}
