//! The photo-quality discount factors of Sec. IV-A: perspective distortion
//! `gamma_d` (eq. 2) and scale `gamma_s` (eq. 3), with the logistic utility
//! `U(x, q) = q1 + q2 / (1 + exp(q3 (x + q4)))` of Sec. V.
//!
//! Both are computed from the rays that end on the target:
//!
//! * `gamma_s`: along image axis `i`, `phi_i_min` and `phi_i_max` are the
//!   smallest and largest angle `phi_i` of a target-hitting ray, so
//!   `(phi_i_max - phi_i_min) / Phi_i` is the fraction of the field of view
//!   the target spans along that axis.
//! * `gamma_d`: along image axis `i`, the two extreme target hits are the
//!   rays with the smallest and largest `phi_i` (ties broken towards the
//!   frame's centre line, `|phi_other|` smallest). `l_i1`, `l_i2` are their
//!   distances from the optical centre and `l_iT` the length of target
//!   between them (the distance between the two hit points), so
//!   `|l_i2 - l_i1| / l_iT` is 0 for a frontal view and tends to 1 for a
//!   grazing one (triangle inequality).
//!
//! A view with no target hit scores `gamma_d = gamma_s = 0`.

use serde::Deserialize;

use crate::error::CoreError;
use crate::raycast::{HitKind, RayHit};

/// The logistic utility `U(x, q)` with `q = [q1, q2, q3, q4]`.
#[inline]
pub fn logistic(x: f64, q: &[f64; 4]) -> f64 {
    q[0] + q[1] / (1.0 + (q[2] * (x + q[3])).exp())
}

/// Parameters of the discount factors; the defaults are the paper's.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetricParams {
    /// Desired fraction `beta` of the frame the target should span.
    pub beta: f64,
    /// `q_d` of the distortion utility `U_d`.
    pub q_d: [f64; 4],
    /// `q_s` of the scale utility on `[0, beta]`.
    pub q_s_low: [f64; 4],
    /// `q_s` of the scale utility on `(beta, 1]`.
    pub q_s_high: [f64; 4],
}

impl Default for MetricParams {
    fn default() -> Self {
        MetricParams {
            beta: 0.8,
            q_d: [0.3, 0.7, 20.0, -0.75],
            q_s_low: [0.0, 1.0, -20.0, -0.5],
            q_s_high: [0.0, 1.0, 30.0, -1.0],
        }
    }
}

impl MetricParams {
    /// Checks that `beta` is in `(0, 1]` and every `q` is finite.
    pub fn validate(&self) -> Result<(), CoreError> {
        if !(self.beta.is_finite() && self.beta > 0.0 && self.beta <= 1.0) {
            return Err(CoreError::invalid("metric.beta", format!("{} is not in (0, 1]", self.beta)));
        }
        for (name, q) in
            [("metric.q_d", &self.q_d), ("metric.q_s_low", &self.q_s_low), ("metric.q_s_high", &self.q_s_high)]
        {
            if q.iter().any(|v| !v.is_finite()) {
                return Err(CoreError::invalid(name, format!("{q:?} has a non-finite entry")));
            }
        }
        Ok(())
    }

    /// `U_d(x, q_d)`.
    pub fn u_d(&self, x: f64) -> f64 {
        logistic(x, &self.q_d)
    }

    /// `U_s(x, beta, q_s)`: the piecewise scale utility.
    pub fn u_s(&self, x: f64) -> f64 {
        if x <= self.beta {
            logistic(x, &self.q_s_low)
        } else {
            logistic(x, &self.q_s_high)
        }
    }
}

/// `gamma_d` and `gamma_s` of one view.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Discounts {
    /// Perspective distortion factor, eq. (2).
    pub gamma_d: f64,
    /// Scale factor, eq. (3).
    pub gamma_s: f64,
    /// Fraction of the field of view spanned per image axis.
    pub span: [f64; 2],
}

/// Computes eqs. (2) and (3) from the ray hits and the pattern's angles.
pub fn discounts<const D: usize>(
    params: &MetricParams,
    fov: &[f64; 2],
    angles: &[[f64; 2]],
    hits: &[RayHit<D>],
) -> Discounts {
    let n_axes = D - 1;
    // Per axis, (angle, |other angle|, ray index) of the extreme target
    // hits, both axes in one pass over the rays.
    let mut lo: [Option<(f64, f64, usize)>; 2] = [None; 2];
    let mut hi: [Option<(f64, f64, usize)>; 2] = [None; 2];
    for (r, hit) in hits.iter().enumerate() {
        if !matches!(hit.kind, HitKind::Target(_)) {
            continue;
        }
        for axis in 0..n_axes {
            let a = angles[r][axis];
            let o = if n_axes == 2 { angles[r][1 - axis].abs() } else { 0.0 };
            if lo[axis].is_none_or(|(la, lo_o, _)| a < la || (a == la && o < lo_o)) {
                lo[axis] = Some((a, o, r));
            }
            if hi[axis].is_none_or(|(ha, hi_o, _)| a > ha || (a == ha && o < hi_o)) {
                hi[axis] = Some((a, o, r));
            }
        }
    }
    let mut out = Discounts { gamma_d: 1.0, gamma_s: 1.0, span: [0.0; 2] };
    for axis in 0..n_axes {
        let (Some((a_lo, _, r_lo)), Some((a_hi, _, r_hi))) = (lo[axis], hi[axis]) else {
            return Discounts::default();
        };
        let span = ((a_hi - a_lo) / fov[axis]).clamp(0.0, 1.0);
        out.span[axis] = span;
        out.gamma_s *= params.u_s(span);
        let l1 = hits[r_lo].distance;
        let l2 = hits[r_hi].distance;
        let l_t = (hits[r_hi].point - hits[r_lo].point).norm();
        let x = if l_t > 1e-12 { ((l2 - l1).abs() / l_t).clamp(0.0, 1.0) } else { 0.0 };
        out.gamma_d *= params.u_d(x);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_utilities_peak_where_the_paper_says() {
        let m = MetricParams::default();
        assert!((m.u_d(0.0) - 1.0).abs() < 1e-6);
        assert!(m.u_d(1.0) < 0.31);
        assert!(m.u_d(0.3) > m.u_d(0.8));
        // U_s peaks at beta and falls off on both sides.
        let peak = m.u_s(0.8);
        assert!(peak > 0.99);
        assert!(m.u_s(0.5) < 0.51 && m.u_s(1.0) < 0.51);
        assert!(m.u_s(0.2) < 0.01);
        assert!(m.validate().is_ok());
        let bad = MetricParams { beta: 0.0, ..MetricParams::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("metric.beta"));
    }
}
