//! Vector passes shared by the methods: the eight-lane loop macro, dot products, the
//! objective and the KKT residual.

// Index loops mirror the formulas.
#![allow(clippy::needless_range_loop)]

/// Runs `$body` for every entry `i < $n` in chunks of eight lanes: the inputs
/// `$a = slice` are copied into `[f64; 8]` arrays named `$a`, the in-out arrays
/// `$o = slice` likewise and stored back after the body; `$l` is the lane and `$v`
/// whether it is a real entry (false in the zero-padded tail). All loads come before
/// all stores of a chunk, so the compiler vectorises the body (no aliasing to prove).
macro_rules! lanes8 {
    ($n:expr, [$($a:ident = $as:expr),*], [$($o:ident = $os:expr),*], |$l:ident, $v:ident| $body:block) => {{
        let n: usize = $n;
        let full = n - n % 8;
        let mut i0 = 0;
        while i0 < full {
            $(let $a: [f64; 8] = $as[i0..i0 + 8].try_into().expect("eight");)*
            $(let mut $o: [f64; 8] = $os[i0..i0 + 8].try_into().expect("eight");)*
            for $l in 0..8 {
                let $v = true;
                $body
            }
            $($os[i0..i0 + 8].copy_from_slice(&$o);)*
            i0 += 8;
        }
        if full < n {
            let len = n - full;
            $(let mut $a = [0.0_f64; 8]; $a[..len].copy_from_slice(&$as[full..n]);)*
            $(let mut $o = [0.0_f64; 8]; $o[..len].copy_from_slice(&$os[full..n]);)*
            for $l in 0..8 {
                let $v = $l < len;
                $body
            }
            $($os[full..n].copy_from_slice(&$o[..len]);)*
        }
    }};
}
pub(crate) use lanes8;

/// `a . b` with eight partial sums (vectorisable).
#[inline(always)]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let mut s: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    let mut acc = [0.0; 8];
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    for v in acc {
        s += v;
    }
    s
}

/// Eight numbers from `s` (at least eight long) as an array.
#[inline(always)]
pub(crate) fn arr(s: &[f64]) -> [f64; 8] {
    s[..8].try_into().expect("eight")
}

/// `max(a, b)` as a compare and select (vectorises to `maxpd`; a NaN `b` is ignored).
#[inline(always)]
pub(crate) fn max_of(a: f64, b: f64) -> f64 {
    if b > a { b } else { a }
}

/// J(c) = 1/2 c^T H c - b^T c + 1/2 z^T z.
#[inline(always)]
pub(crate) fn objective(c: &[f64], hc: &[f64], b: &[f64], zz: f64) -> f64 {
    let n = c.len();
    let full = n - n % 8;
    let mut acc = [0.0; 8];
    for i0 in (0..full).step_by(8) {
        for l in 0..8 {
            let i = i0 + l;
            acc[l] += c[i] * (0.5 * hc[i] - b[i]);
        }
    }
    let mut s = 0.0;
    for i in full..n {
        s += c[i] * (0.5 * hc[i] - b[i]);
    }
    for v in acc {
        s += v;
    }
    s + 0.5 * zz
}

/// Max norm of the projected gradient of (9) at c >= 0 (the KKT residual of every
/// method).
#[inline(always)]
pub(crate) fn projected_gradient_norm(c: &[f64], hc: &[f64], b: &[f64]) -> f64 {
    let n = c.len();
    let full = n - n % 8;
    let pg = |i: usize| {
        let g = hc[i] - b[i];
        (if c[i] > 0.0 { g } else { g.min(0.0) }).abs()
    };
    let mut acc = [0.0_f64; 8];
    for i0 in (0..full).step_by(8) {
        for l in 0..8 {
            acc[l] = acc[l].max(pg(i0 + l));
        }
    }
    let mut m = 0.0_f64;
    for i in full..n {
        m = m.max(pg(i));
    }
    acc.iter().fold(m, |m, &v| m.max(v))
}
