//! The reference line of the drive objective's lateral term (issue #22, item 4): a
//! polyline (m) with its corners rounded, and the smooth, saturated signed offset of a
//! point from it.
//!
//! # Why rounded corners (and not a spline)
//! The lateral term enters OCP2's Gauss-Newton model as a residual, so its gradient must
//! be continuous along the path. The signed distance to a polyline is not (its
//! gradient, the normal at the foot point, turns abruptly at each vertex). Each interior
//! vertex is replaced by a circular arc tangent to both segments: the curve is then C1
//! (the tangent is continuous, the curvature jumps from 0 to `1/r`), so the offset's
//! gradient, the unit normal at the foot point, is continuous wherever the foot point
//! is unique (closer to the line than the inside radius of its bends). The foot point
//! on a segment or an arc is closed form: no Newton iteration whose start (the previous
//! projection) would make the offset depend on the path taken, and the curve keeps to
//! the inside of the polyline's corners (a cubic spline through the points overshoots
//! between unevenly spaced points). The first and the last segments continue as rays,
//! so the offset is lateral before the start and past the end too.
//!
//! # Saturation
//! The residual uses `D = cap tanh(d / cap)`: `D ~ d` near the line (`tanh(0.2) =
//! 0.197`), `|D| <= cap` everywhere and `dD/dd = 1 - tanh^2` fades to 0 far away, so
//! a wrong or distant line costs at most `w_lat cap^2` per second and cannot dominate
//! the plan's choice among the risk-minimal ones.

use glam::DVec2;

use crate::{Error, Result};

/// Default saturation `cap` of the offset (m): a lane width and a half; beyond it the
/// line is not the lane the ego drives in.
pub const DEFAULT_OFFSET_CAP: f64 = 5.0;

/// Largest radius of a rounded corner (m); an arc also takes at most half of each of
/// its segments. A sparse polyline's sharp corner gets a radius a car can drive (10 m:
/// 3 m/s^2 lateral at 5.5 m/s) instead of a cut through the corner that grows with the
/// segments' length; a dense centre line (a point every metre, a few degrees per
/// point) stays within millimetres of the polyline (the test's 20 m quarter circle:
/// < 7 mm).
const MAX_CORNER_RADIUS: f64 = 10.0;

/// Points closer than this (m) are one point.
const SAME_POINT: f64 = 1e-9;

/// One piece of the rounded polyline.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Piece {
    /// `a + s t` for `s` in `[lo, hi]` (`lo = -inf` for the first, `hi = inf` for the
    /// last piece), `t` a unit vector.
    Line {
        a: DVec2,
        t: DVec2,
        lo: f64,
        hi: f64,
    },
    /// The arc of radius `r` about `c` from `c + r u0` to `c + r u1`, turning left
    /// (`turn = 1`: `c` is on the left) or right (`turn = -1`); sweep below pi.
    Arc {
        c: DVec2,
        r: f64,
        u0: DVec2,
        u1: DVec2,
        turn: f64,
    },
}

/// The foot of a point on one piece: distance, signed offset (left of the line's
/// direction positive) and the offset's gradient; `inside` if the foot lies within
/// the piece (else the piece's nearer end was taken).
#[derive(Debug, Clone, Copy)]
struct Foot {
    dist: f64,
    offset: f64,
    grad: DVec2,
    inside: bool,
}

impl Piece {
    fn foot(&self, p: DVec2) -> Foot {
        match *self {
            Piece::Line { a, t, lo, hi } => {
                let rel = p - a;
                let s = rel.dot(t);
                let n = t.perp();
                let offset = rel.dot(n);
                if s >= lo && s <= hi {
                    return Foot {
                        dist: offset.abs(),
                        offset,
                        grad: n,
                        inside: true,
                    };
                }
                let q = a + s.clamp(lo, hi) * t;
                let dist = (p - q).length();
                Foot {
                    dist,
                    offset: offset.signum() * dist,
                    grad: n,
                    inside: false,
                }
            }
            Piece::Arc { c, r, u0, u1, turn } => {
                let v = p - c;
                let len = v.length();
                // within the sweep (< pi, a convex cone) by two cross products
                let within = turn * u0.perp_dot(v) >= 0.0 && turn * v.perp_dot(u1) >= 0.0;
                if within && len > 0.0 {
                    // left of a left turn is towards the centre
                    return Foot {
                        dist: (len - r).abs(),
                        offset: turn * (r - len),
                        grad: -turn * v / len,
                        inside: true,
                    };
                }
                let (d0, d1) = ((p - (c + r * u0)).length(), (p - (c + r * u1)).length());
                let dist = d0.min(d1);
                Foot {
                    dist,
                    offset: turn * (r - len).signum() * dist,
                    grad: if len > 0.0 { -turn * v / len } else { u0 },
                    inside: false,
                }
            }
        }
    }
}

/// A reference line: a polyline of at least two distinct points with rounded corners
/// (see the module docs), and the offset's saturation.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceLine {
    pieces: Vec<Piece>,
    cap: f64,
}

impl ReferenceLine {
    /// The line through `points` (m, in order; repeated consecutive points are one),
    /// with the offset saturated at `cap` (m, finite and > 0). Fails with a clear error
    /// for a non-finite point, fewer than two distinct points, or a line that turns
    /// straight back on itself at a point.
    pub fn new(points: &[[f64; 2]], cap: f64) -> Result<Self> {
        crate::validate::positive("reference_line cap", cap)?;
        let mut pts: Vec<DVec2> = Vec::with_capacity(points.len());
        for (i, &[x, y]) in points.iter().enumerate() {
            if !(x.is_finite() && y.is_finite()) {
                return Err(Error::InvalidInput(format!(
                    "reference line point {i} [{x}, {y}] is not finite"
                )));
            }
            let p = DVec2::new(x, y);
            if pts.last().is_none_or(|q| (p - *q).length() > SAME_POINT) {
                pts.push(p);
            }
        }
        if pts.len() < 2 {
            return Err(Error::InvalidInput(format!(
                "a reference line needs at least 2 distinct points, got {}",
                pts.len()
            )));
        }
        let seg: Vec<(DVec2, f64)> = pts
            .windows(2)
            .map(|w| {
                let d = w[1] - w[0];
                (d / d.length(), d.length())
            })
            .collect();
        // tangent length cut from each end of every segment by its corners' arcs
        let mut cut = vec![[0.0f64; 2]; seg.len()];
        let mut arcs = Vec::with_capacity(seg.len());
        for i in 1..seg.len() {
            let ((t_in, l_in), (t_out, l_out)) = (seg[i - 1], seg[i]);
            let theta = t_in.perp_dot(t_out).atan2(t_in.dot(t_out));
            if theta.abs() < 1e-12 {
                arcs.push(None);
                continue;
            }
            if std::f64::consts::PI - theta.abs() < 1e-6 {
                return Err(Error::InvalidInput(format!(
                    "the reference line turns straight back at point {i} ({}, {})",
                    pts[i].x, pts[i].y
                )));
            }
            let tan_half = (0.5 * theta.abs()).tan();
            // half of each segment at most, so that neighbouring arcs never overlap
            let cut_len = (MAX_CORNER_RADIUS * tan_half)
                .min(0.5 * l_in)
                .min(0.5 * l_out);
            cut[i - 1][1] = cut_len;
            cut[i][0] = cut_len;
            let r = cut_len / tan_half;
            let turn = theta.signum();
            let start = pts[i] - cut_len * t_in;
            let c = start + turn * r * t_in.perp();
            let end = pts[i] + cut_len * t_out;
            arcs.push(Some(Piece::Arc {
                c,
                r,
                u0: (start - c) / r,
                u1: (end - c) / r,
                turn,
            }));
        }
        let last = seg.len() - 1;
        let mut pieces = Vec::with_capacity(2 * seg.len());
        for (i, &(t, l)) in seg.iter().enumerate() {
            let lo = if i == 0 { f64::NEG_INFINITY } else { cut[i][0] };
            let hi = if i == last {
                f64::INFINITY
            } else {
                l - cut[i][1]
            };
            pieces.push(Piece::Line {
                a: pts[i],
                t,
                lo,
                hi,
            });
            if let Some(Some(arc)) = arcs.get(i) {
                pieces.push(*arc);
            }
        }
        Ok(ReferenceLine { pieces, cap })
    }

    /// The offset's saturation (m).
    pub fn cap(&self) -> f64 {
        self.cap
    }

    /// The signed distance `d` of `p` from the rounded line (m, positive on the left of
    /// its direction) and its gradient (the unit normal at the foot point): the nearest
    /// foot point that lies within its piece (one always exists: the curve is C1 and
    /// unbounded at both ends; rounding at a joint falls back to the nearest end).
    pub fn signed_distance(&self, p: DVec2) -> (f64, DVec2) {
        let mut best: Option<Foot> = None;
        let mut any: Option<Foot> = None;
        for piece in &self.pieces {
            let f = piece.foot(p);
            if f.inside && best.is_none_or(|b| f.dist < b.dist) {
                best = Some(f);
            }
            if any.is_none_or(|b| f.dist < b.dist) {
                any = Some(f);
            }
        }
        // `pieces` is never empty (a line has at least one segment)
        let f = best.or(any).expect("a reference line has pieces");
        (f.offset, f.grad)
    }

    /// The saturated offset `D = cap tanh(d / cap)` of `p` (m) and its gradient (see the
    /// module docs); never NaN for finite `p`.
    pub fn offset(&self, p: DVec2) -> (f64, DVec2) {
        let (d, g) = self.signed_distance(p);
        let th = (d / self.cap).tanh();
        let (value, grad) = (self.cap * th, (1.0 - th * th) * g);
        if value.is_finite() && grad.is_finite() {
            (value, grad)
        } else {
            (0.0, DVec2::ZERO)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Central differences of `f` at `p` (step `h`).
    fn fd(f: impl Fn(DVec2) -> f64, p: DVec2, h: f64) -> DVec2 {
        DVec2::new(
            (f(p + DVec2::X * h) - f(p - DVec2::X * h)) / (2.0 * h),
            (f(p + DVec2::Y * h) - f(p - DVec2::Y * h)) / (2.0 * h),
        )
    }

    /// The offset's gradient against finite differences of the offset, and the
    /// gradient's continuity: its finite differences stay bounded (no jump) at `p`.
    fn check_at(line: &ReferenceLine, p: DVec2) {
        let (value, grad) = line.offset(p);
        assert!(value.is_finite() && grad.is_finite());
        let num = fd(|q| line.offset(q).0, p, 1e-6);
        assert!(
            (num - grad).length() <= 1e-6,
            "at {p}: gradient {grad} vs finite differences {num}"
        );
        // a jump of the gradient (a kink of the offset) would make these ~1/h
        for axis in [DVec2::X, DVec2::Y] {
            let h = 1e-5;
            let jump = (line.offset(p + axis * h).1 - line.offset(p - axis * h).1).length();
            assert!(jump <= 1e-3, "at {p}: gradient jumps by {jump}");
        }
    }

    #[test]
    fn straight_line_offset_is_signed_and_saturates() {
        let line = ReferenceLine::new(&[[0.0, 0.0], [10.0, 0.0]], 5.0).unwrap();
        let (d, g) = line.signed_distance(DVec2::new(3.0, 1.5));
        assert!((d - 1.5).abs() < 1e-15 && (g - DVec2::Y).length() < 1e-15);
        assert!(line.signed_distance(DVec2::new(3.0, -2.0)).0 + 2.0 < 1e-15);
        // beyond both ends the line continues as rays
        assert!((line.signed_distance(DVec2::new(-20.0, 0.7)).0 - 0.7).abs() < 1e-15);
        assert!((line.signed_distance(DVec2::new(40.0, -0.7)).0 + 0.7).abs() < 1e-15);
        // saturation: near the line nearly d, far away at most the cap, gradient fading
        let (near, _) = line.offset(DVec2::new(1.0, 0.1));
        assert!((near - 0.1).abs() < 1e-4);
        let (far, gf) = line.offset(DVec2::new(1.0, 1e3));
        assert!(far <= 5.0 && far > 4.99 && gf.length() < 1e-6);
        for p in [(3.0, 1.5), (-4.0, -0.3), (12.0, 4.0), (5.0, -7.0)] {
            check_at(&line, DVec2::new(p.0, p.1));
        }
    }

    #[test]
    fn curved_line_offset_matches_finite_differences() {
        // a quarter circle of radius 20 m as a dense polyline (a lane's centre line)
        let pts: Vec<[f64; 2]> = (0..=30)
            .map(|i| {
                let a = std::f64::consts::FRAC_PI_2 * i as f64 / 30.0;
                [20.0 * a.sin(), 20.0 - 20.0 * a.cos()]
            })
            .collect();
        let line = ReferenceLine::new(&pts, 5.0).unwrap();
        // the rounded line stays within millimetres of the circle (left turn: the
        // centre (0, 20) is on the left, inside points have positive offsets)
        for i in 0..60 {
            let a = std::f64::consts::FRAC_PI_2 * (i as f64 + 0.37) / 60.0;
            for rad in [17.0, 20.0, 22.5] {
                let p = DVec2::new(rad * a.sin(), 20.0 - rad * a.cos());
                let (d, _) = line.signed_distance(p);
                assert!((d - (20.0 - rad)).abs() < 0.02, "{p}: {d}");
                check_at(&line, p);
            }
        }
    }

    #[test]
    fn near_a_corner_the_offset_is_smooth() {
        // a right-angle left turn at (10, 0): an arc of radius 5 m (half the 10 m legs)
        let line = ReferenceLine::new(&[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]], 5.0).unwrap();
        // the arc starts at (5, 0) and ends at (10, 5), centre (5, 5)
        for p in [
            (5.0, 0.3),
            (5.0 + 1e-7, -0.4),
            (5.0 - 1e-7, 1.0),
            (7.0, 0.5),
            (10.2, 5.0),
            (9.0, 5.0 + 1e-7),
            (11.0, 1.0),
            (12.0, -2.0),
            (4.0, -3.0),
        ] {
            check_at(&line, DVec2::new(p.0, p.1));
        }
        // on the arc the offset is the distance to its centre's circle
        let p = DVec2::new(9.0, 1.0);
        let (d, _) = line.signed_distance(p);
        assert!((d - (5.0 - (p - DVec2::new(5.0, 5.0)).length())).abs() < 1e-12);
        // the corner is rounded inside the polyline: the vertex is outside (right of) it
        assert!(line.signed_distance(DVec2::new(10.0, 0.0)).0 < -1.0);
    }

    #[test]
    fn bad_lines_are_refused_with_a_clear_error() {
        let err = |pts: &[[f64; 2]]| ReferenceLine::new(pts, 5.0).unwrap_err().to_string();
        assert!(err(&[[0.0, 0.0]]).contains("at least 2 distinct points"));
        assert!(err(&[[1.0, 1.0], [1.0, 1.0]]).contains("at least 2 distinct points"));
        assert!(err(&[[0.0, 0.0], [f64::NAN, 1.0]]).contains("not finite"));
        assert!(err(&[[0.0, 0.0], [5.0, 0.0], [1.0, 0.0]]).contains("turns straight back"));
        assert!(ReferenceLine::new(&[[0.0, 0.0], [1.0, 0.0]], 0.0).is_err());
        // repeated points are one: the same line as without them
        let a = ReferenceLine::new(&[[0.0, 0.0], [0.0, 0.0], [4.0, 3.0]], 5.0).unwrap();
        let b = ReferenceLine::new(&[[0.0, 0.0], [4.0, 3.0]], 5.0).unwrap();
        assert_eq!(a, b);
    }
}
