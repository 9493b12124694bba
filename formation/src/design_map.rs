//! The design map: the scaled formation radius `Rs(Kv, varsigma)`, the
//! positive root of
//! `tanh(Rs)/cosh^2(Rs) - Kv varsigma tanh(varsigma Rs)/cosh^2(varsigma Rs) = 0`,
//! found by bracketing and bisection, with no initial guess.

use crate::field::tanh_sech2;
use serde::Serialize;

/// Why the design equation has no ring of minima for the given parameters.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignMapError {
    /// A parameter is NaN or infinite.
    #[error("{name} = {value} is not a finite number")]
    NotFinite {
        /// Parameter name.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// `varsigma <= 1`.
    #[error("varsigma = {0} must be > 1: no ring of minima exists otherwise")]
    VarsigmaTooSmall(f64),
    /// `Kv varsigma^2 <= 1`.
    #[error(
        "kv * varsigma^2 = {0} must be > 1: the centre is not a maximum, no ring of minima exists"
    )]
    CentreNotMaximum(f64),
    /// `Kv <= 1` (the paper's condition for the field to fall off outside).
    #[error("kv = {0} must be > 1 (U(inf) = 2 - Kv must be below U(0) = 1)")]
    KvTooSmall(f64),
    /// The wanted radius is not a positive finite number.
    #[error("radius = {0} must be a finite number > 0")]
    BadRadius(f64),
    /// The sign change was not found within the search range.
    #[error("no root of the design equation below Rs = {0}: varsigma is too close to 1 (the ring of minima lies beyond the design map)")]
    NoBracket(f64),
    /// The equation is not finite, or already positive, at the smallest
    /// `Rs` searched: the ring of minima is narrower than the map holds.
    #[error("kv = {kv}, varsigma = {varsigma}: the ring of minima lies below Rs = {rs:e} (the design equation {why} there); choose a smaller varsigma or kv")]
    TooLarge {
        /// Kv.
        kv: f64,
        /// varsigma.
        varsigma: f64,
        /// The smallest scaled radius searched.
        rs: f64,
        /// What the equation does there.
        why: &'static str,
    },
}

/// The left-hand side of the design equation, `g(Rs)`.
pub fn design_equation(kv: f64, varsigma: f64, rs: f64) -> f64 {
    tanh_sech2(rs) - kv * varsigma * tanh_sech2(varsigma * rs)
}

/// The tolerance on `Rs` that [`scaled_radius`] guarantees.
pub const RS_TOLERANCE: f64 = 1e-12;

/// Solves the design equation for the scaled radius `Rs = s1 R`.
///
/// Near zero `g(Rs) ~ Rs (1 - Kv varsigma^2) < 0`; for large `Rs`,
/// `g ~ 4 e^{-2 Rs} > 0`. The root is bracketed by doubling from a small
/// `Rs` and refined by bisection to [`RS_TOLERANCE`].
pub fn scaled_radius(kv: f64, varsigma: f64) -> Result<f64, DesignMapError> {
    for (name, value) in [("kv", kv), ("varsigma", varsigma)] {
        if !value.is_finite() {
            return Err(DesignMapError::NotFinite { name, value });
        }
    }
    if kv <= 1.0 {
        return Err(DesignMapError::KvTooSmall(kv));
    }
    if varsigma <= 1.0 {
        return Err(DesignMapError::VarsigmaTooSmall(varsigma));
    }
    if kv * varsigma * varsigma <= 1.0 {
        return Err(DesignMapError::CentreNotMaximum(kv * varsigma * varsigma));
    }
    let g = |r: f64| design_equation(kv, varsigma, r);
    // Walk up in small geometric steps so the first sign change is found.
    let mut lo = 1e-6;
    // kv varsigma^2 > 1 makes g negative near 0 in exact arithmetic: a
    // value that is not, at the smallest Rs searched, means the root lies
    // below it (or the terms overflow).
    let at_lo = g(lo);
    if at_lo.is_nan() || at_lo >= 0.0 {
        let why = if at_lo.is_finite() {
            "is already positive"
        } else {
            "overflows"
        };
        return Err(DesignMapError::TooLarge {
            kv,
            varsigma,
            rs: lo,
            why,
        });
    }
    let limit = 300.0;
    let mut hi = lo;
    loop {
        hi *= 1.05;
        if hi > limit {
            return Err(DesignMapError::NoBracket(limit));
        }
        let at_hi = g(hi);
        if !at_hi.is_finite() {
            return Err(DesignMapError::TooLarge {
                kv,
                varsigma,
                rs: hi,
                why: "overflows",
            });
        }
        if at_hi > 0.0 {
            break;
        }
        lo = hi;
    }
    while hi - lo > RS_TOLERANCE {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if g(mid) > 0.0 {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Ok(0.5 * (lo + hi))
}

/// FPF spreads `(s1, s2)` that put the ring of minima at `radius`.
pub fn spreads_for_radius(
    kv: f64,
    varsigma: f64,
    radius: f64,
) -> Result<(f64, f64), DesignMapError> {
    if !(radius.is_finite() && radius > 0.0) {
        return Err(DesignMapError::BadRadius(radius));
    }
    let rs = scaled_radius(kv, varsigma)?;
    let s1 = rs / radius;
    Ok((s1, varsigma * s1))
}

/// One cell of the design map.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MapPoint {
    /// `Kv`.
    pub kv: f64,
    /// `varsigma`.
    pub varsigma: f64,
    /// The scaled radius, or `None` where no ring of minima exists.
    pub radius_scaled: Option<f64>,
}

/// An inclusive range `start:end:count` of `count` evenly spaced values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    /// First value.
    pub start: f64,
    /// Last value.
    pub end: f64,
    /// Number of values (1 means only `start`).
    pub count: usize,
}

impl Range {
    /// The values of the range.
    pub fn values(&self) -> Vec<f64> {
        if self.count <= 1 {
            return vec![self.start];
        }
        (0..self.count)
            .map(|k| self.start + (self.end - self.start) * k as f64 / (self.count - 1) as f64)
            .collect()
    }
}

/// The design map over a grid; cells without a ring of minima are `None`.
pub fn grid(kv: &Range, varsigma: &Range) -> Vec<MapPoint> {
    let mut out = Vec::with_capacity(kv.count * varsigma.count);
    for &k in &kv.values() {
        for &s in &varsigma.values() {
            out.push(MapPoint {
                kv: k,
                varsigma: s,
                radius_scaled: scaled_radius(k, s).ok(),
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An independent evaluation straight from cosh and tanh, as printed.
    fn paper_lhs(kv: f64, vs: f64, r: f64) -> f64 {
        r.tanh() / r.cosh().powi(2) - kv * vs * (vs * r).tanh() / (vs * r).cosh().powi(2)
    }

    #[test]
    fn paper_example() {
        let rs = scaled_radius(2.0, 2.4).unwrap();
        assert!((rs - 0.8052).abs() < 5e-4, "Rs = {rs}");
        assert!(paper_lhs(2.0, 2.4, rs - 1e-9) < 0.0 && paper_lhs(2.0, 2.4, rs + 1e-9) > 0.0);
    }

    #[test]
    fn root_is_exact_over_grid() {
        for p in grid(
            &Range {
                start: 1.05,
                end: 2.5,
                count: 15,
            },
            &Range {
                start: 1.05,
                end: 2.5,
                count: 15,
            },
        ) {
            let rs = p.radius_scaled.expect("feasible everywhere in this range");
            // The sign changes across +-1e-9 of the root (a 1e-9 accurate root).
            assert!(paper_lhs(p.kv, p.varsigma, rs - 1e-9) < 0.0, "{p:?}");
            assert!(paper_lhs(p.kv, p.varsigma, rs + 1e-9) > 0.0, "{p:?}");
        }
    }

    #[test]
    fn monotone_as_measured() {
        // At fixed varsigma Rs grows with Kv; at fixed Kv it shrinks with varsigma.
        let a = scaled_radius(1.1, 2.0).unwrap();
        let b = scaled_radius(2.5, 2.0).unwrap();
        assert!(
            (a - 0.732).abs() < 1e-3 && (b - 1.023).abs() < 1e-3,
            "{a} {b}"
        );
        assert!(scaled_radius(2.0, 1.5).unwrap() > scaled_radius(2.0, 2.4).unwrap());
    }

    #[test]
    fn infeasible_is_an_error() {
        assert!(matches!(
            scaled_radius(2.0, 1.0),
            Err(DesignMapError::VarsigmaTooSmall(_))
        ));
        assert!(matches!(
            scaled_radius(0.5, 2.0),
            Err(DesignMapError::KvTooSmall(_))
        ));
        assert!(scaled_radius(f64::NAN, 2.0).is_err());
        assert!(spreads_for_radius(2.0, 2.4, -1.0).is_err());
    }

    #[test]
    fn inverse_puts_the_ring_at_the_radius() {
        let (s1, s2) = spreads_for_radius(1.6, 1.8, 1.3).unwrap();
        let p = crate::field::FpfParams {
            kv: 1.6,
            s1,
            s2,
            gain: 1.0,
        };
        assert!(p.radial_force(1.3 - 1e-6) > 0.0 && p.radial_force(1.3 + 1e-6) < 0.0);
    }

    #[test]
    fn a_huge_varsigma_is_called_too_large_not_too_close_to_one() {
        for v in [1e308, 1e200] {
            let e = scaled_radius(2.0, v).unwrap_err();
            assert!(matches!(e, DesignMapError::TooLarge { .. }), "{v}: {e}");
            assert!(e.to_string().contains("smaller varsigma"), "{e}");
        }
        let e = scaled_radius(2.0, 1.0 + 1e-12).unwrap_err();
        assert!(e.to_string().contains("too close to 1"), "{e}");
    }
}
