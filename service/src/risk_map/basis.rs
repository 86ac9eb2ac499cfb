//! B-spline basis functions of order `k` (degree `k - 1`) on a clamped knot vector,
//! the paper's eqs. (4)-(7).
//!
//! Indices are 0-based: basis function `B_i` (i = 0..n) is supported on
//! `[t_i, t_{i+k})`; the knot vector has `n + k` entries, the first `k` equal to the
//! domain's left end and the last `k` equal to its right end (the paper's auxiliary
//! grid `G_N^k` of eq. (4)-(5), `N` spans, `n = N + k - 1` basis functions).
//!
//! Evaluation works on the active span only (Piegl & Tiller, *The NURBS Book*,
//! algorithms A2.1-A2.3) with fixed-size stack arrays: no allocation.

// Index loops mirror the paper's formulas; `!(a > b)` deliberately treats NaN as invalid.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use crate::error::{Error, Result};

/// Largest supported order `k` (degree 7).
pub const MAX_ORDER: usize = 8;

/// Values of the `k` non-zero basis functions on a span, `B_{span-k+1} .. B_span`.
pub type BasisValues = [f64; MAX_ORDER];

/// Values, first and second derivatives of the `k` non-zero basis functions on a span:
/// `ders[d][r]` is the `d`-th derivative of `B_{span-k+1+r}` (units 1/m^d).
pub type BasisDerivatives = [[f64; MAX_ORDER]; 3];

/// A clamped knot vector of a given order.
#[derive(Debug, Clone, PartialEq)]
pub struct KnotVector {
    knots: Vec<f64>,
    order: usize,
    /// `inv[(span * k + j) * k + r] = 1 / (t[span + r + 1] - t[span + 1 - j + r])`,
    /// the reciprocal knot differences of the triangular scheme (no division in
    /// [`KnotVector::basis`]).
    inv: Vec<f64>,
    /// `N / (t_n - t_{k-1})` if the spans are all equal (direct span lookup), else 0.
    uniform_scale: f64,
}

impl KnotVector {
    /// Uniform clamped knots over `[min, max]` (m): `N = ceil((max - min) / spacing)`
    /// spans (a tolerance of 1e-9 spans avoids an extra span from rounding), spread
    /// exactly over `[min, max]`, so the actual spacing is `(max - min) / N <= spacing`.
    pub fn uniform(min: f64, max: f64, spacing: f64, order: usize) -> Result<Self> {
        if !(min.is_finite() && max.is_finite() && min < max) {
            return Err(Error::InvalidInput(format!(
                "knot range [{min}, {max}] must be finite and non-empty"
            )));
        }
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(Error::InvalidSetting {
                name: "knot_spacing",
                reason: format!("must be finite and > 0, got {spacing}"),
            });
        }
        check_order(order)?;
        let ratio = (max - min) / spacing;
        if ratio > 1.0e6 {
            return Err(Error::InvalidSetting {
                name: "knot_spacing",
                reason: format!("{spacing} m gives more than 1e6 spans over [{min}, {max}]"),
            });
        }
        let spans = ((ratio - 1e-9).ceil() as usize).max(1);
        let mut knots = Vec::with_capacity(spans + 2 * order - 1);
        knots.extend(std::iter::repeat_n(min, order));
        for s in 1..spans {
            knots.push(min + (max - min) * (s as f64) / (spans as f64));
        }
        knots.extend(std::iter::repeat_n(max, order));
        Ok(Self::with_reciprocals(knots, order))
    }

    /// General clamped knots (full vector, end knots repeated `order` times), validated:
    /// finite, non-decreasing, clamped at both ends, interior multiplicity `<= order`.
    pub fn new(knots: Vec<f64>, order: usize) -> Result<Self> {
        check_order(order)?;
        let bad = |reason: String| Err(Error::InvalidInput(format!("knot vector: {reason}")));
        let k = order;
        if knots.len() < 2 * k {
            return bad(format!(
                "order {k} needs at least {} knots, got {}",
                2 * k,
                knots.len()
            ));
        }
        if let Some(i) = knots.iter().position(|t| !t.is_finite()) {
            return bad(format!("knot {i} is not finite"));
        }
        if let Some(i) = knots.windows(2).position(|w| w[1] < w[0]) {
            return bad(format!(
                "knots must be non-decreasing (knot {} < knot {i})",
                i + 1
            ));
        }
        let m = knots.len();
        let (lo, hi) = (knots[0], knots[m - 1]);
        if !(lo < hi) {
            return bad("the domain is empty".into());
        }
        if knots[..k].iter().any(|&t| t != lo) || knots[k] == lo {
            return bad(format!(
                "the first {k} knots (exactly) must equal the left end"
            ));
        }
        if knots[m - k..].iter().any(|&t| t != hi) || knots[m - k - 1] == hi {
            return bad(format!(
                "the last {k} knots (exactly) must equal the right end"
            ));
        }
        let mut run = 1;
        for w in knots[k - 1..m - k + 1].windows(2) {
            run = if w[1] == w[0] { run + 1 } else { 1 };
            if run > k && w[0] != lo && w[0] != hi {
                return bad(format!(
                    "interior knot {} repeats {run} > order times",
                    w[0]
                ));
            }
        }
        Ok(Self::with_reciprocals(knots, order))
    }

    fn with_reciprocals(knots: Vec<f64>, order: usize) -> Self {
        let k = order;
        let n = knots.len() - k;
        let mut inv = vec![0.0; n * k * k];
        for span in k - 1..n {
            if knots[span + 1] <= knots[span] {
                continue;
            }
            for j in 1..k {
                for r in 0..j {
                    let d = knots[span + r + 1] - knots[span + 1 - j + r];
                    inv[(span * k + j) * k + r] = 1.0 / d;
                }
            }
        }
        let spans = &knots[k - 1..n + 1];
        let (lo, hi) = (spans[0], spans[spans.len() - 1]);
        let h = (hi - lo) / (spans.len() - 1) as f64;
        let uniform = spans
            .windows(2)
            .all(|w| ((w[1] - w[0]) - h).abs() <= 1e-9 * h);
        let uniform_scale = if uniform { 1.0 / h } else { 0.0 };
        Self {
            knots,
            order,
            inv,
            uniform_scale,
        }
    }

    /// The full knot vector.
    pub fn knots(&self) -> &[f64] {
        &self.knots
    }

    /// Order `k` (degree `k - 1`).
    pub fn order(&self) -> usize {
        self.order
    }

    /// Number of basis functions `n` (= number of coefficients in this direction).
    pub fn num_basis(&self) -> usize {
        self.knots.len() - self.order
    }

    /// The domain `[t_{k-1}, t_n]` (m).
    pub fn domain(&self) -> (f64, f64) {
        (self.knots[0], self.knots[self.knots.len() - 1])
    }

    /// The smallest positive distance between consecutive knots (m).
    pub fn min_spacing(&self) -> f64 {
        self.knots
            .windows(2)
            .map(|w| w[1] - w[0])
            .filter(|&d| d > 0.0)
            .fold(f64::INFINITY, f64::min)
    }

    /// The span index `mu` with `t_mu <= x < t_{mu+1}`, `k - 1 <= mu <= n - 1`, found by
    /// binary search. `x` is clamped to the domain; the right end belongs to the last
    /// span. NaN maps to the first span.
    #[inline(always)]
    pub fn find_span(&self, x: f64) -> usize {
        let k = self.order;
        let n = self.num_basis();
        let t = &self.knots;
        if x.is_nan() || x <= t[k - 1] {
            return k - 1;
        }
        if x >= t[n] {
            return n - 1;
        }
        if self.uniform_scale > 0.0 {
            // Equal spans: guess directly, then correct for rounding.
            let guess = ((x - t[k - 1]) * self.uniform_scale) as usize;
            let mut s = (k - 1 + guess).min(n - 1);
            while s > k - 1 && x < t[s] {
                s -= 1;
            }
            while s < n - 1 && x >= t[s + 1] {
                s += 1;
            }
            return s;
        }
        let (mut lo, mut hi) = (k - 1, n);
        // Invariant: t[lo] <= x < t[hi].
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            if x < t[mid] {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        lo
    }

    /// The `k` non-zero basis values at `x` on `span` (from [`Self::find_span`]), in
    /// `out[..k]`: `out[r] = B_{span-k+1+r}(x)` (Piegl-Tiller A2.2).
    #[inline]
    pub fn basis(&self, x: f64, span: usize, out: &mut BasisValues) {
        let k = self.order;
        let p = k - 1;
        let t = &self.knots;
        let mut left = [0.0; MAX_ORDER];
        let mut right = [0.0; MAX_ORDER];
        out[0] = 1.0;
        for j in 1..=p {
            left[j] = x - t[span + 1 - j];
            right[j] = t[span + j] - x;
            let inv = &self.inv[(span * k + j) * k..(span * k + j) * k + j];
            let mut saved = 0.0;
            for r in 0..j {
                let temp = out[r] * inv[r];
                out[r] = saved + right[r + 1] * temp;
                saved = left[j - r] * temp;
            }
            out[j] = saved;
        }
    }

    /// The spacing `h` (m) of the spans if they are all equal (then the span of `x` is
    /// found by one division), else `None`.
    pub fn uniform_spacing(&self) -> Option<f64> {
        (self.uniform_scale > 0.0).then(|| 1.0 / self.uniform_scale)
    }

    /// The `k` non-zero basis functions on `span` as polynomials in the local coordinate
    /// `u = (x - t_span) / h`: `B_{span-k+1+r}(t_span + h u) = sum_p out[r][p] u^p`.
    /// The same triangular scheme as [`Self::basis`] (Piegl-Tiller A2.2) with
    /// polynomial instead of scalar entries; `h` is any positive length (m), usually the
    /// span's width.
    pub fn span_power_form(&self, span: usize, h: f64) -> [[f64; MAX_ORDER]; MAX_ORDER] {
        let k = self.order;
        let t = &self.knots;
        let mut out = [[0.0; MAX_ORDER]; MAX_ORDER];
        out[0][0] = 1.0;
        for j in 1..k {
            let inv = &self.inv[(span * k + j) * k..(span * k + j) * k + j];
            // saved and the new entries have degree j
            let mut saved = [0.0; MAX_ORDER];
            for r in 0..j {
                let mut temp = [0.0; MAX_ORDER];
                for p in 0..j {
                    temp[p] = out[r][p] * inv[r];
                }
                // right[r + 1] = (t[span + r + 1] - t_span) - h u
                let c_right = t[span + r + 1] - t[span];
                // left[j - r] = (t_span - t[span + 1 - j + r]) + h u
                let c_left = t[span] - t[span + 1 - j + r];
                let mut next = saved;
                for p in 0..j {
                    next[p] += c_right * temp[p];
                    next[p + 1] -= h * temp[p];
                }
                out[r] = next;
                saved = [0.0; MAX_ORDER];
                for p in 0..j {
                    saved[p] += c_left * temp[p];
                    saved[p + 1] += h * temp[p];
                }
            }
            out[j] = saved;
        }
        out
    }

    /// Values, first and second derivatives of the `k` non-zero basis functions at `x`
    /// on `span` (Piegl-Tiller A2.3); derivatives above the degree are zero.
    pub fn basis_derivatives(&self, x: f64, span: usize, ders: &mut BasisDerivatives) {
        self.basis_derivatives_upto(x, span, 2, ders);
    }

    /// As [`Self::basis_derivatives`] up to derivative `n` (1 or 2; rows above `n` are
    /// zero). Rows `0..=n` are bit-identical to those of `basis_derivatives`.
    pub fn basis_derivatives_upto(
        &self,
        x: f64,
        span: usize,
        n: usize,
        ders: &mut BasisDerivatives,
    ) {
        let p = self.order - 1;
        let t = &self.knots;
        let mut ndu = [[0.0; MAX_ORDER]; MAX_ORDER];
        let mut left = [0.0; MAX_ORDER];
        let mut right = [0.0; MAX_ORDER];
        ndu[0][0] = 1.0;
        for j in 1..=p {
            left[j] = x - t[span + 1 - j];
            right[j] = t[span + j] - x;
            let mut saved = 0.0;
            for r in 0..j {
                ndu[j][r] = right[r + 1] + left[j - r];
                let temp = ndu[r][j - 1] / ndu[j][r];
                ndu[r][j] = saved + right[r + 1] * temp;
                saved = left[j - r] * temp;
            }
            ndu[j][j] = saved;
        }
        *ders = [[0.0; MAX_ORDER]; 3];
        for j in 0..=p {
            ders[0][j] = ndu[j][p];
        }
        let nd = p.min(n.min(2));
        let mut a = [[0.0; MAX_ORDER]; 2];
        for r in 0..=p {
            let (mut s1, mut s2) = (0, 1);
            a[0][0] = 1.0;
            for kk in 1..=nd {
                let mut d = 0.0;
                let rk = r as isize - kk as isize;
                let pk = p - kk;
                if r >= kk {
                    let rk = rk as usize;
                    a[s2][0] = a[s1][0] / ndu[pk + 1][rk];
                    d = a[s2][0] * ndu[rk][pk];
                }
                let j1 = if rk >= -1 { 1 } else { (-rk) as usize };
                let j2 = if r <= pk + 1 { kk - 1 } else { p - r };
                for j in j1..=j2 {
                    let idx = (rk + j as isize) as usize;
                    a[s2][j] = (a[s1][j] - a[s1][j - 1]) / ndu[pk + 1][idx];
                    d += a[s2][j] * ndu[idx][pk];
                }
                if r <= pk {
                    a[s2][kk] = -a[s1][kk - 1] / ndu[pk + 1][r];
                    d += a[s2][kk] * ndu[r][pk];
                }
                ders[kk][r] = d;
                std::mem::swap(&mut s1, &mut s2);
            }
        }
        let mut factor = p as f64;
        for (kk, row) in ders.iter_mut().enumerate().take(nd + 1).skip(1) {
            for v in row.iter_mut().take(p + 1) {
                *v *= factor;
            }
            factor *= (p - kk) as f64;
        }
    }
}

fn check_order(order: usize) -> Result<()> {
    if (1..=MAX_ORDER).contains(&order) {
        Ok(())
    } else {
        Err(Error::InvalidSetting {
            name: "order",
            reason: format!("must be in 1..={MAX_ORDER}, got {order}"),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper's recursion (6)-(7), 0-based, with 0/0 = 0; at the right end of the
    /// domain the last function is taken as the limit from the left (value 1).
    fn cox_de_boor(t: &[f64], i: usize, k: usize, x: f64) -> f64 {
        if k == 1 {
            let last = t[t.len() - 1];
            let inside = t[i] <= x && x < t[i + 1];
            let right_end = x == last && t[i] < t[i + 1] && t[i + 1] == last;
            return if inside || right_end { 1.0 } else { 0.0 };
        }
        let mut v = 0.0;
        let d1 = t[i + k - 1] - t[i];
        if d1 > 0.0 {
            v += (x - t[i]) / d1 * cox_de_boor(t, i, k - 1, x);
        }
        let d2 = t[i + k] - t[i + 1];
        if d2 > 0.0 {
            v += (t[i + k] - x) / d2 * cox_de_boor(t, i + 1, k - 1, x);
        }
        v
    }

    fn knot_sets(order: usize) -> Vec<KnotVector> {
        let k = order;
        let mut nonuni = vec![0.0; k];
        if k <= 2 {
            nonuni.extend([0.3, 1.1, 1.2, 2.5, 4.0]);
        } else {
            nonuni.extend([0.3, 1.1, 1.2, 2.5, 2.5, 4.0]);
        }
        nonuni.extend(vec![5.0; k]);
        vec![
            KnotVector::uniform(-2.0, 3.0, 0.7, k).unwrap(),
            KnotVector::new(nonuni, k).unwrap(),
        ]
    }

    fn samples(kv: &KnotVector) -> Vec<f64> {
        let (a, b) = kv.domain();
        let mut xs: Vec<f64> = (0..=97).map(|s| a + (b - a) * s as f64 / 97.0).collect();
        xs.extend(kv.knots().iter().copied());
        xs
    }

    /// All `n` basis values at `x` from the span algorithm.
    fn all_basis(kv: &KnotVector, x: f64) -> Vec<f64> {
        let span = kv.find_span(x);
        let mut b = [0.0; MAX_ORDER];
        kv.basis(x, span, &mut b);
        let mut out = vec![0.0; kv.num_basis()];
        for r in 0..kv.order() {
            out[span + 1 - kv.order() + r] = b[r];
        }
        out
    }

    #[test]
    fn uniform_knots_cover_the_range_exactly() {
        let kv = KnotVector::uniform(-25.0, 35.0, 1.0, 4).unwrap();
        assert_eq!(kv.num_basis(), 63);
        assert_eq!(kv.domain(), (-25.0, 35.0));
        assert!((kv.min_spacing() - 1.0).abs() < 1e-12);
        let kv = KnotVector::uniform(0.0, 1.0, 0.3, 3).unwrap();
        assert_eq!(kv.num_basis(), 4 + 2);
        assert!((kv.min_spacing() - 0.25).abs() < 1e-12);
    }

    #[test]
    fn invalid_knots_are_rejected() {
        assert!(KnotVector::new(vec![0.0, 0.0, 1.0, 1.0], 3).is_err());
        assert!(KnotVector::new(vec![0.0, 0.0, 0.5, 0.4, 1.0, 1.0], 2).is_err());
        assert!(KnotVector::new(vec![0.0, 0.0, 0.5, 0.5, 0.5, 1.0, 1.0], 2).is_err());
        assert!(KnotVector::new(vec![0.0, 0.0, 0.0, 1.0, 1.0], 2).is_err());
        assert!(KnotVector::new(vec![0.0, 0.0, f64::NAN, 1.0, 1.0], 2).is_err());
        assert!(KnotVector::new(vec![0.0, 1.0], 0).is_err());
        assert!(KnotVector::new(vec![0.0; 18], 9).is_err());
        assert!(KnotVector::uniform(0.0, 1.0, 0.0, 4).is_err());
        assert!(KnotVector::uniform(1.0, 1.0, 0.1, 4).is_err());
        assert!(KnotVector::new(vec![0.0, 0.0, 0.5, 1.0, 1.0], 2).is_ok());
    }

    #[test]
    fn span_search_brackets_x() {
        for k in 1..=5 {
            for kv in knot_sets(k) {
                let t = kv.knots();
                for x in samples(&kv) {
                    let s = kv.find_span(x);
                    assert!(s >= k - 1 && s < kv.num_basis());
                    assert!(t[s] <= x && t[s] < t[s + 1]);
                    assert!(x < t[s + 1] || s == kv.num_basis() - 1);
                }
                let (a, b) = kv.domain();
                assert_eq!(kv.find_span(a - 1.0), k - 1);
                assert_eq!(kv.find_span(b + 1.0), kv.num_basis() - 1);
            }
        }
    }

    #[test]
    fn partition_of_unity_non_negativity_and_local_support() {
        for k in 1..=MAX_ORDER {
            for kv in knot_sets(k.min(5))
                .into_iter()
                .chain([KnotVector::uniform(0.0, 9.0, 1.0, k).unwrap()])
            {
                let k = kv.order();
                let t = kv.knots();
                for x in samples(&kv) {
                    let b = all_basis(&kv, x);
                    let sum: f64 = b.iter().sum();
                    assert!((sum - 1.0).abs() < 1e-12, "k={k} x={x} sum={sum}");
                    for (i, &v) in b.iter().enumerate() {
                        assert!(v >= -1e-15, "negative B_{i}({x}) = {v}");
                        let inside = t[i] <= x && x <= t[i + k];
                        assert!(inside || v == 0.0, "B_{i}({x}) = {v} outside support");
                    }
                }
            }
        }
    }

    #[test]
    fn agrees_with_cox_de_boor_recursion_orders_1_to_5() {
        for k in 1..=5 {
            for kv in knot_sets(k) {
                for x in samples(&kv) {
                    let b = all_basis(&kv, x);
                    for (i, &v) in b.iter().enumerate() {
                        let r = cox_de_boor(kv.knots(), i, k, x);
                        assert!((v - r).abs() < 1e-12, "k={k} i={i} x={x}: {v} vs {r}");
                    }
                }
            }
        }
    }

    #[test]
    fn span_power_form_equals_the_basis() {
        for order in 1..=6 {
            for kv in knot_sets(order) {
                let k = kv.order();
                let t = kv.knots();
                for span in k - 1..kv.num_basis() {
                    let h = t[span + 1] - t[span];
                    if h <= 0.0 {
                        continue;
                    }
                    let pf = kv.span_power_form(span, h);
                    for m in 0..=8 {
                        let u = m as f64 / 8.0;
                        let x = t[span] + h * u;
                        let mut b = [0.0; MAX_ORDER];
                        kv.basis(x, span, &mut b);
                        for r in 0..k {
                            let v: f64 = (0..k).rev().fold(0.0, |acc, p| acc * u + pf[r][p]);
                            assert!(
                                (v - b[r]).abs() <= 1e-13,
                                "order {k} span {span} r {r} u {u}: {v} vs {}",
                                b[r]
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn derivatives_match_finite_differences() {
        for k in 1..=6 {
            for kv in knot_sets(k.min(5))
                .into_iter()
                .chain([KnotVector::uniform(0.0, 9.0, 1.0, k).unwrap()])
            {
                let k = kv.order();
                let t = kv.knots().to_vec();
                let h = 1e-4;
                for x in samples(&kv) {
                    let span = kv.find_span(x);
                    // Stay inside the span so the finite difference sees one polynomial.
                    if x - 2.0 * h <= t[span] || x + 2.0 * h >= t[span + 1] {
                        continue;
                    }
                    let mut d = [[0.0; MAX_ORDER]; 3];
                    kv.basis_derivatives(x, span, &mut d);
                    let eval = |x: f64| {
                        let mut b = [0.0; MAX_ORDER];
                        kv.basis(x, span, &mut b);
                        b
                    };
                    let (bm, b0, bp) = (eval(x - h), eval(x), eval(x + h));
                    let (bm1, bp1) = (eval(x - 1e-6), eval(x + 1e-6));
                    for r in 0..k {
                        assert!((d[0][r] - b0[r]).abs() < 1e-14);
                        let fd1 = (bp1[r] - bm1[r]) / 2e-6;
                        let fd2 = (bp[r] - 2.0 * b0[r] + bm[r]) / (h * h);
                        let s1 = 1.0 + d[1][r].abs();
                        let s2 = 1.0 + d[2][r].abs();
                        assert!(
                            (d[1][r] - fd1).abs() < 1e-6 * s1,
                            "k={k} r={r} x={x} d1 {} vs {fd1}",
                            d[1][r]
                        );
                        assert!(
                            (d[2][r] - fd2).abs() < 2e-3 * s2,
                            "k={k} r={r} x={x} d2 {} vs {fd2}",
                            d[2][r]
                        );
                    }
                    let s1: f64 = d[1][..k].iter().sum();
                    let s2: f64 = d[2][..k].iter().sum();
                    assert!(s1.abs() < 1e-9 && s2.abs() < 1e-7);
                }
            }
        }
    }
}
