//! Potential fields: the formation potential field (FPF) around the virtual
//! agent, the robot-robot and robot-obstacle repulsions, and the virtual
//! agent's goal attraction.
//!
//! Every function here is pure and returns a *force* (the negative gradient of
//! its potential) next to the potential itself, so the two can be checked
//! against each other by finite differences.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// Parameters of the formation potential field
/// `U_v(d) = 1 + tanh^2(s1 d) - kv tanh^2(s2 d)`, scaled by `gain`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FpfParams {
    /// Depth factor `Kv` (must exceed 1).
    pub kv: f64,
    /// Inner spread `sigma_1` (1/m).
    pub s1: f64,
    /// Outer spread `sigma_2` (1/m); `varsigma = s2 / s1` must exceed 1.
    pub s2: f64,
    /// Multiplier on the FPF force (the paper uses 1; 2 keeps robots closer
    /// to the ring while obstacles push them).
    #[serde(default = "one")]
    pub gain: f64,
}

fn one() -> f64 {
    1.0
}

/// Why a set of FPF parameters has no ring of minima, or breaks one of the
/// paper's design conditions.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FpfParamError {
    /// A parameter is NaN or infinite.
    #[error("must be a finite number, got {value}")]
    NotFinite {
        /// Parameter name.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// A spread or gain is not positive.
    #[error("must be > 0, got {value}")]
    NotPositive {
        /// Parameter name.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// `Kv <= 1`: the field at infinity is not below its centre.
    #[error("must be > 1, got {0} (the paper's condition U(inf) = 2 - Kv < U(0) = 1)")]
    KvTooSmall(f64),
    /// `s1^2 >= Kv s2^2`: the centre is not a maximum.
    #[error(
        "s1^2 = {s1sq} must be < kv * s2^2 = {kvs2sq} (otherwise the centre is not a maximum)"
    )]
    CentreNotMaximum {
        /// `s1^2`.
        s1sq: f64,
        /// `Kv s2^2`.
        kvs2sq: f64,
    },
    /// `varsigma = s2/s1 <= 1`: no ring of minima.
    #[error(
        "varsigma = s2/s1 = {0} must be > 1 for a ring of minima to exist (raise s2 or lower s1)"
    )]
    VarsigmaTooSmall(f64),
}

impl FpfParamError {
    /// The scenario field the problem belongs to (`fpf.kv`, `fpf.s1`, ...,
    /// or `fpf` for a condition between several).
    pub fn path(&self) -> String {
        match self {
            FpfParamError::NotFinite { name, .. } | FpfParamError::NotPositive { name, .. } => {
                format!("fpf.{name}")
            }
            FpfParamError::KvTooSmall(_) => "fpf.kv".into(),
            _ => "fpf".into(),
        }
    }
}

impl FpfParams {
    /// The paper's example: `Kv = 2, s1 = 1, s2 = 2.4` (ring at R = 0.805).
    pub const PAPER: FpfParams = FpfParams {
        kv: 2.0,
        s1: 1.0,
        s2: 2.4,
        gain: 1.0,
    };

    /// `varsigma = s2 / s1`.
    pub fn varsigma(&self) -> f64 {
        self.s2 / self.s1
    }

    /// Checks the paper's conditions; the first broken one is returned.
    pub fn validate(&self) -> Result<(), FpfParamError> {
        for (name, value) in [
            ("kv", self.kv),
            ("s1", self.s1),
            ("s2", self.s2),
            ("gain", self.gain),
        ] {
            if !value.is_finite() {
                return Err(FpfParamError::NotFinite { name, value });
            }
        }
        for (name, value) in [("s1", self.s1), ("s2", self.s2), ("gain", self.gain)] {
            if value <= 0.0 {
                return Err(FpfParamError::NotPositive { name, value });
            }
        }
        if self.kv <= 1.0 {
            return Err(FpfParamError::KvTooSmall(self.kv));
        }
        let (s1sq, kvs2sq) = (self.s1 * self.s1, self.kv * self.s2 * self.s2);
        if s1sq >= kvs2sq {
            return Err(FpfParamError::CentreNotMaximum { s1sq, kvs2sq });
        }
        if self.varsigma() <= 1.0 {
            return Err(FpfParamError::VarsigmaTooSmall(self.varsigma()));
        }
        Ok(())
    }

    /// The potential `gain * U_v(d)` at distance `d` from the virtual agent.
    pub fn potential(&self, d: f64) -> f64 {
        let a = libm::tanh(self.s1 * d);
        let b = libm::tanh(self.s2 * d);
        self.gain * (1.0 + a * a - self.kv * b * b)
    }

    /// The radial force `-gain * dU_v/dd` at distance `d` (positive pushes
    /// away from the virtual agent, negative pulls towards it).
    pub fn radial_force(&self, d: f64) -> f64 {
        self.gain
            * (-2.0 * self.s1 * tanh_sech2(self.s1 * d)
                + 2.0 * self.kv * self.s2 * tanh_sech2(self.s2 * d))
    }

    /// The FPF force on a robot at `q` from a virtual agent at `qv`.
    pub fn force(&self, q: Vector2<f64>, qv: Vector2<f64>) -> Vector2<f64> {
        let r = q - qv;
        let d = r.norm();
        if d == 0.0 {
            // The centre is an unstable maximum: the force is zero there.
            return Vector2::zeros();
        }
        r * (self.radial_force(d) / d)
    }

    /// The largest inward pull over `d` in `[0, d_max]` and where it occurs,
    /// sampled on a fine grid (used to report how far the FPF reaches).
    pub fn peak_pull(&self, d_max: f64) -> (f64, f64) {
        let n = 4000;
        let mut best = (0.0, 0.0);
        for k in 1..=n {
            let d = d_max * k as f64 / n as f64;
            let pull = -self.radial_force(d);
            if pull > best.1 {
                best = (d, pull);
            }
        }
        best
    }

    /// Where (m) the inward pull is strongest, by golden-section search
    /// over `[0, 10 / s1]`: the pull is negative inside the ring, rises
    /// from it to one peak and falls beyond. 80 evaluations, not the 4000
    /// of [`FpfParams::peak_pull`]: cheap enough for every robot process.
    pub fn peak_distance(&self) -> f64 {
        let pull = |d: f64| -self.radial_force(d);
        let g = 0.5 * (5f64.sqrt() - 1.0);
        let (mut a, mut b) = (0.0, 10.0 / self.s1);
        let (mut c, mut d) = (b - g * (b - a), a + g * (b - a));
        for _ in 0..80 {
            if pull(c) > pull(d) {
                b = d;
            } else {
                a = c;
            }
            c = b - g * (b - a);
            d = a + g * (b - a);
        }
        0.5 * (a + b)
    }

    /// The distance beyond the ring at which the inward pull has decayed to
    /// `fraction` of its peak: robots starting farther out are effectively
    /// lost (the pull decays like `exp(-2 s1 d)`).
    pub fn reach(&self, fraction: f64) -> f64 {
        let d_max = 60.0 / self.s1;
        let (d_peak, peak) = self.peak_pull(d_max);
        let target = peak * fraction;
        // The pull decreases monotonically beyond its peak: bisect.
        let (mut lo, mut hi) = (d_peak, d_max);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if -self.radial_force(mid) > target {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    }
}

/// `tanh(x) / cosh^2(x)`, evaluated without overflow for large `x`.
pub fn tanh_sech2(x: f64) -> f64 {
    let ax = x.abs();
    if ax < 20.0 {
        let c = libm::cosh(x);
        libm::tanh(x) / (c * c)
    } else {
        // cosh^-2(x) = 4 e^{-2|x|} / (1 + e^{-2|x|})^2, tanh(x) = sign(x)(1-e)/(1+e).
        let e = libm::exp(-2.0 * ax);
        x.signum() * (1.0 - e) / (1.0 + e) * 4.0 * e / ((1.0 + e) * (1.0 + e))
    }
}

/// The shape of a repulsive potential as a function of distance `d`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum RepulsionForm {
    /// `k exp(-s d)` (the paper's obstacle term; the default).
    #[default]
    Exponential,
    /// `k exp(-(s d)^2)`: flatter at contact, shorter reach.
    Gaussian,
    /// `k / (1 + s d)^2`: heavy-tailed, for comparison.
    InverseSquare,
}

/// A repulsive potential `k f(s d)` with an optional cut-off distance beyond
/// which it is treated as zero.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Repulsion {
    /// The potential's shape.
    #[serde(default)]
    pub form: RepulsionForm,
    /// Gain `K`.
    pub k: f64,
    /// Spread `s` (1/m).
    pub s: f64,
    /// Distance beyond which the repulsion is ignored (m); `None` means
    /// never. The largest force ignored is `force(cutoff)`, reported by
    /// [`Repulsion::cutoff_error`].
    #[serde(default)]
    pub cutoff: Option<f64>,
}

impl Repulsion {
    /// The potential at distance `d`.
    pub fn potential(&self, d: f64) -> f64 {
        let x = self.s * d;
        match self.form {
            RepulsionForm::Exponential => self.k * libm::exp(-x),
            RepulsionForm::Gaussian => self.k * libm::exp(-x * x),
            RepulsionForm::InverseSquare => self.k / ((1.0 + x) * (1.0 + x)),
        }
    }

    /// The magnitude of the repulsive force `-dU/dd` at distance `d`
    /// (ignores the cut-off).
    pub fn magnitude(&self, d: f64) -> f64 {
        let x = self.s * d;
        match self.form {
            RepulsionForm::Exponential => self.k * self.s * libm::exp(-x),
            RepulsionForm::Gaussian => 2.0 * self.k * self.s * x * libm::exp(-x * x),
            RepulsionForm::InverseSquare => {
                2.0 * self.k * self.s / ((1.0 + x) * (1.0 + x) * (1.0 + x))
            }
        }
    }

    /// Whether a source at distance `d` is within the cut-off.
    #[inline]
    pub fn in_range(&self, d: f64) -> bool {
        match self.cutoff {
            Some(c) => d <= c,
            None => true,
        }
    }

    /// The largest force magnitude dropped by the cut-off per source.
    pub fn cutoff_error(&self) -> f64 {
        match self.cutoff {
            Some(c) => self.magnitude(c),
            None => 0.0,
        }
    }

    /// Force on a body at `q` pushed away from a source point `p`.
    /// `None` when out of range or exactly coincident (no direction).
    pub fn force_from_point(&self, q: Vector2<f64>, p: Vector2<f64>) -> Vector2<f64> {
        let r = q - p;
        let d = r.norm();
        if d == 0.0 || !self.in_range(d) {
            return Vector2::zeros();
        }
        r * (self.magnitude(d) / d)
    }

    /// Checks gain, spread and cut-off; `path` names the table in errors.
    pub fn validate(&self, path: &str, issues: &mut Vec<crate::issue::Issue>) {
        use crate::issue::Issue;
        if !(self.k.is_finite() && self.k >= 0.0) {
            issues.push(Issue::new(
                format!("{path}.k"),
                format!("must be a finite number >= 0, got {}", self.k),
            ));
        }
        if !(self.s.is_finite() && self.s > 0.0) {
            issues.push(Issue::new(
                format!("{path}.s"),
                format!("must be a finite number > 0, got {}", self.s),
            ));
        }
        if let Some(c) = self.cutoff {
            if !(c.is_finite() && c > 0.0) {
                issues.push(Issue::new(
                    format!("{path}.cutoff"),
                    format!("must be a finite distance > 0, got {c}"),
                ));
            }
        }
    }
}

/// The virtual agent's goal attraction `0.5 lambda |q - goal|^2`.
pub fn goal_potential(lambda: f64, q: Vector2<f64>, goal: Vector2<f64>) -> f64 {
    0.5 * lambda * (q - goal).norm_squared()
}

/// The goal attraction's force `-lambda (q - goal)` (the paper prints an
/// extra unit vector factor: a typo, see paper-notes).
pub fn goal_force(lambda: f64, q: Vector2<f64>, goal: Vector2<f64>) -> Vector2<f64> {
    (goal - q) * lambda
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fd_radial(p: &FpfParams, d: f64) -> f64 {
        let h = 1e-6;
        -(p.potential(d + h) - p.potential(d - h)) / (2.0 * h)
    }

    #[test]
    fn boundary_values() {
        let p = FpfParams::PAPER;
        assert_eq!(p.potential(0.0), 1.0);
        assert!((p.potential(1e3) - (2.0 - p.kv)).abs() < 1e-12);
    }

    #[test]
    fn force_matches_finite_difference() {
        let p = FpfParams::PAPER;
        for k in 1..200 {
            let d = k as f64 * 0.02;
            let (a, b) = (p.radial_force(d), fd_radial(&p, d));
            assert!((a - b).abs() < 1e-7, "d={d} analytic={a} fd={b}");
        }
    }

    #[test]
    fn repulsion_forms_match_finite_difference() {
        for form in [
            RepulsionForm::Exponential,
            RepulsionForm::Gaussian,
            RepulsionForm::InverseSquare,
        ] {
            let r = Repulsion {
                form,
                k: 0.7,
                s: 3.0,
                cutoff: None,
            };
            for k in 1..100 {
                let d = k as f64 * 0.03;
                let h = 1e-6;
                let fd = -(r.potential(d + h) - r.potential(d - h)) / (2.0 * h);
                assert!((r.magnitude(d) - fd).abs() < 1e-7, "{form:?} d={d}");
            }
        }
    }

    #[test]
    fn goal_force_is_negative_gradient() {
        let (q, g, lambda) = (Vector2::new(0.3, -1.2), Vector2::new(2.0, 0.5), 0.8);
        let h = 1e-6;
        let fx = -(goal_potential(lambda, q + Vector2::new(h, 0.0), g)
            - goal_potential(lambda, q - Vector2::new(h, 0.0), g))
            / (2.0 * h);
        let fy = -(goal_potential(lambda, q + Vector2::new(0.0, h), g)
            - goal_potential(lambda, q - Vector2::new(0.0, h), g))
            / (2.0 * h);
        let f = goal_force(lambda, q, g);
        assert!((f.x - fx).abs() < 1e-8 && (f.y - fy).abs() < 1e-8);
    }

    #[test]
    fn invalid_parameters_are_named() {
        let mut p = FpfParams::PAPER;
        p.kv = 0.9;
        assert_eq!(p.validate(), Err(FpfParamError::KvTooSmall(0.9)));
        let mut p = FpfParams::PAPER;
        p.s2 = 0.9;
        assert!(matches!(
            p.validate(),
            Err(FpfParamError::VarsigmaTooSmall(_))
        ));
        let mut p = FpfParams::PAPER;
        p.s1 = f64::NAN;
        let e = p.validate().unwrap_err();
        assert_eq!(e.path(), "fpf.s1");
        assert!(e.to_string().contains("finite"), "{e}");
        let mut p = FpfParams::PAPER;
        p.gain = -3.0;
        let e = p.validate().unwrap_err();
        assert_eq!(
            (e.path(), e.to_string()),
            ("fpf.gain".into(), "must be > 0, got -3".into())
        );
        let p = FpfParams {
            kv: 1.5,
            s1: 3.0,
            s2: 2.5,
            gain: 1.0,
        };
        assert!(matches!(
            p.validate(),
            Err(FpfParamError::VarsigmaTooSmall(_))
        ));
        let p = FpfParams {
            kv: 1.1,
            s1: 2.0,
            s2: 1.9,
            gain: 1.0,
        };
        assert!(matches!(
            p.validate(),
            Err(FpfParamError::CentreNotMaximum { .. })
        ));
    }

    #[test]
    fn tanh_sech2_is_continuous_at_switch() {
        let a = 20.0f64.tanh() / 20.0f64.cosh().powi(2);
        let b = tanh_sech2(20.0 + 1e-12);
        assert!(((a - b) / a).abs() < 1e-9);
    }

    #[test]
    fn peak_pull_and_reach() {
        let p = FpfParams::PAPER;
        let (d, pull) = p.peak_pull(10.0);
        assert!(d > 1.0 && d < 1.4, "peak at {d}");
        // Independently: 2 tanh(d)/cosh^2(d) - 2 Kv s2 tanh(s2 d)/cosh^2(s2 d) at d.
        let by_hand = 2.0 * d.tanh() / d.cosh().powi(2)
            - 2.0 * 2.0 * 2.4 * (2.4 * d).tanh() / (2.4 * d).cosh().powi(2);
        assert!(
            (pull - by_hand).abs() < 1e-12 && pull > 0.38 && pull < 0.40,
            "peak {pull}"
        );
        let reach = p.reach(0.05);
        assert!(reach > 2.0 && reach < 4.0, "reach {reach}");
    }
}
