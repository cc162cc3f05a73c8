//! Target coverage by Gaussian-process interpolation (Sec. IV-C).
//!
//! # The model
//!
//! `f(x)` is whether target coordinate `x` has been captured (1) or not (0).
//! Every captured photo contributes the terminal coordinates `X_s` of its
//! rays with labels `Y_s` (1 where the ray ended on a target sphere, 0 where
//! it ended on an obstacle or at `d_max`). With the RBF kernel of eq. (11),
//! `k(a, b) = sigma_f^2 exp(-|a - b|^2 / (2 sigma_l^2))`, a zero prior mean
//! and sensor noise `sigma_n`, the posterior mean given samples `S` is
//! `m_S(x) = k(x, X_S) [K_SS + sigma_n^2 I]^{-1} Y_S`.
//!
//! # `mu`, `mu*` and the gain, exactly
//!
//! The paper writes `gain = sum_j (mu*_j - mu_j)` and leaves `mu*` terse.
//! We define, for target point `j`, with `P` every sample captured so far
//! (by this robot or, later, its peers) and `C` the samples a candidate view
//! would add:
//!
//! * `mu_j  = clamp01(m_P(x_j))`: the prior coverage belief;
//! * `mu*_j = clamp01(m_{P u C}(x_j))`: the belief after the candidate's
//!   photo, i.e. the GP conditioned on the union of old and new samples;
//! * `gain = sum_j max(0, mu*_j - mu_j)`.
//!
//! Why this is sound: (a) it is the paper's formula with `mu*` read as "the
//! posterior mean given the samples from the new viewpoint *and* what is
//! known", which is the only reading under which already-captured points
//! contribute ~0 (a candidate that only re-sees captured points leaves the
//! union posterior where it was, since `Y = 1` there already); conditioning
//! on `C` alone would make every captured point the candidate does *not*
//! see count negatively; (b) clamping keeps beliefs in `[0, 1]` (an RBF
//! interpolant can overshoot between dense samples), so no point can
//! contribute more than 1 and the gain is at most the number of uncaptured
//! target points; (c) `max(0, .)` says a photo never un-captures anything: a
//! `Y = 0` obstacle sample next to captured target points lowers the
//! posterior there, but that is not a loss the candidate should be charged
//! for. The gain is in units of target points: `gain / m` is the fraction
//! of the target the photo would newly cover.
//!
//! # Reference and fast paths
//!
//! [`ExactCoverage`] does exactly the above with dense Cholesky solves over
//! all samples (O((|P| + |C|)^3) per candidate). [`LocalCoverage`] is the
//! fast path. It truncates the kernel where it falls below `cutoff * sigma_f^2`
//! (radius `R = sigma_l sqrt(2 ln(1/cutoff))`) and uses the identity
//! `m_{P u C} = m_P + k(., L) delta`, where `delta` solves the local system
//! `[K_LL + sigma_n^2 I] delta = r_L` on `L = C u {p in P : |p - c| < R for
//! some c in C}`, with `r_c = y_c - m_P(c)` and `r_p = 0` (the prior solve
//! already satisfies the prior samples). Prior samples farther than `R`
//! from every new sample keep their weights; their correction decays like
//! the truncated kernel, so the approximation error is of the order of
//! `cutoff`. Of `L`, only the nodes within `R` of a target point and those
//! linked to them through the system's non-zeros are solved for: the rest
//! (a range arc's ray ends far from the target, say) form parts of the
//! system of their own, which change no target point's mean, so leaving
//! them out changes no gain. The local system is sparse. In 2D, where a target's points lie
//! along outlines and the system's envelope is narrow, it is factored
//! directly by Cholesky after a reverse Cuthill-McKee ordering
//! (`envelope`); in 3D, or where the envelope is wide, it is solved by
//! conjugate gradients. In 3D, once something is captured, a candidate
//! whose nodes all lie on target points skips the prior's nodes: `posterior`
//! keeps the GP's covariance between target points given the captured
//! nodes, updated photo by photo, and the candidate's system holds only its
//! own nodes (`[C_NN + Sigma_N] delta = y_N - m_P(N)`, exact but for the
//! covariance's truncation; about half the work of the local system after a
//! photo, and closer to the exact GP). `tests/gp_fast_vs_exact.rs` checks the two paths rank candidates
//! alike and agree on the gain within 2 %.

//!
//! # Files
//!
//! `kernel` (the hyperparameters and the RBF kernel of eq. 11), `dense`
//! (an exact GP by Cholesky), `fit` (the negative log-likelihood fit of
//! the hyperparameters), `exact` (the reference coverage belief) and
//! `local` (the fast one) and `posterior` (the fast one's covariance
//! between target points, in 3D).

use crate::error::CoreError;
use crate::math::Vector;

mod dense;
mod envelope;
mod exact;
mod fit;
mod kernel;
mod local;
mod posterior;

pub use dense::DenseGp;
pub use exact::ExactCoverage;
pub use fit::{fit_hyperparameters, FitBounds, FitResult};
pub use kernel::GpParams;
pub use local::LocalCoverage;

/// One GP training sample: a ray's terminal coordinate and label.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample<const D: usize> {
    /// `x_s`.
    pub x: Vector<D>,
    /// `y_s`: 1 if the ray ended on the target, else 0.
    pub y: f64,
    /// The index of the target point `x` lies on, if any (a target hit's
    /// GP input is the target coordinate it captured). The fast path uses
    /// it to look up precomputed kernel neighbourhoods; it must be `None`
    /// unless `x` equals that target point exactly.
    pub site: Option<u32>,
}

/// What a coverage belief offers the scorer.
pub trait CoverageModel<const D: usize>: Send + Sync {
    /// Prior coverage belief `mu_j` of every target point, in `[0, 1]`.
    fn prior_mean(&self) -> &[f64];
    /// The coverage gain a candidate's samples would add (see module docs).
    fn gain(&self, candidate: &[Sample<D>]) -> f64 {
        self.gain_over(candidate, None)
    }
    /// The gain with each target point's part weighted (one weight per
    /// point; `None`: every weight 1, which is [`Self::gain`]).
    fn gain_over(&self, candidate: &[Sample<D>], weights: Option<&[f64]>) -> f64;
    /// Adds a captured photo's samples to the belief.
    fn capture(&mut self, samples: &[Sample<D>]) -> Result<(), CoreError>;
    /// All samples captured so far.
    fn samples(&self) -> &[Sample<D>];
    /// The hyperparameters in use.
    fn params(&self) -> GpParams;
}

/// Classes of [`normal_class`]: the sign of a normal's largest component,
/// per axis (2D uses the first four).
pub(crate) const NORMAL_CLASSES: usize = 6;

/// A target point's class by its outward normal `n`: `2 a` if its largest
/// component (in magnitude, the first on a tie) is axis `a`'s and
/// positive, `2 a + 1` if negative. A camera sees a face from its front,
/// so one view's nodes lie on a few classes (one on a box's face): the
/// neighbour lists are grouped by it, and a row's gather skips the groups
/// of classes that hold none of the system's nodes (they have no node to
/// find). Any class would do for exactness; this one makes the groups
/// skipped the large ones (a thin wall's other face).
#[inline]
pub(crate) fn normal_class<const D: usize>(n: &Vector<D>) -> u8 {
    let mut a = 0;
    for i in 1..D {
        if n[i].abs() > n[a].abs() {
            a = i;
        }
    }
    2 * a as u8 + u8::from(n[a] < 0.0)
}

/// `a . b` over their common length, in four running sums (entry `k`
/// into sum `k % 4`) added as `(s0 + s1) + (s2 + s3)`: four chains of
/// dependent additions instead of one, which bound a single sum's speed
/// (an addition's latency per entry). The direct solver's factorization
/// and conjugate gradients both sum this way.
#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let (ac, bc) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ar, br) = (ac.remainder(), bc.remainder());
    let mut s = [0.0f64; 4];
    for (x, y) in ac.zip(bc) {
        for l in 0..4 {
            s[l] += x[l] * y[l];
        }
    }
    for (l, (x, y)) in ar.iter().zip(br).enumerate() {
        s[l] += x * y;
    }
    (s[0] + s[1]) + (s[2] + s[3])
}

#[inline]
pub(crate) fn clamp01(v: f64) -> f64 {
    v.clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    #[test]
    fn posterior_mean_matches_a_hand_computed_case() {
        // Two samples at distance 1 with y = (1, 0), sigma_l = 1, sigma_f = 1,
        // sigma_n = 0.5: K + s^2 I = [[1.25, e], [e, 1.25]] with e = exp(-1/2).
        let p = GpParams { sigma_n: 0.5, sigma_l: 1.0, sigma_f: 1.0, cutoff: 1e-3, normal_gate: None };
        let s = [
            Sample { x: Vector2::new(0.0, 0.0), y: 1.0, site: None },
            Sample { x: Vector2::new(1.0, 0.0), y: 0.0, site: None },
        ];
        let gp = DenseGp::fit(&s, p).unwrap();
        let e = (-0.5f64).exp();
        let det = 1.25 * 1.25 - e * e;
        let alpha = [1.25 / det, -e / det];
        // At x = 0: k = (1, e).
        let expected0 = alpha[0] + e * alpha[1];
        assert!((gp.mean(&Vector2::new(0.0, 0.0)) - expected0).abs() < 1e-12);
        // At x = (0.5, 0): k = (exp(-1/8), exp(-1/8)).
        let k = (-0.125f64).exp();
        let expected_mid = k * (alpha[0] + alpha[1]);
        assert!((gp.mean(&Vector2::new(0.5, 0.0)) - expected_mid).abs() < 1e-12);
        // NLL by hand: 0.5 y^T alpha + 0.5 ln det + ln(2 pi).
        let nll = 0.5 * alpha[0] + 0.5 * det.ln() + (2.0 * std::f64::consts::PI).ln();
        assert!((gp.nll() - nll).abs() < 1e-12);
    }

    #[test]
    fn nll_fit_improves_the_likelihood() {
        // Samples along a line: covered on [0, 5), uncovered beyond.
        let samples: Vec<Sample<2>> = (0..40)
            .map(|i| {
                let x = i as f64 * 0.25;
                Sample { x: Vector2::new(x, 0.0), y: if x < 5.0 { 1.0 } else { 0.0 }, site: None }
            })
            .collect();
        let start = GpParams { sigma_l: 0.2, sigma_f: 0.2, ..GpParams::default() };
        let fit = fit_hyperparameters(&samples, start, FitBounds::default()).unwrap();
        assert!(fit.nll_end < fit.nll_start - 1.0, "{fit:?}");
        assert!(fit.params.sigma_l >= 0.2 && fit.params.sigma_l <= 1.0);
        assert!(fit.params.sigma_f >= 0.2 && fit.params.sigma_f <= 1.0);
    }

    #[test]
    fn bad_hyperparameters_are_rejected() {
        let bad = GpParams { sigma_l: 0.0, ..GpParams::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("gp.sigma_l"));
        assert!(ExactCoverage::<2>::new(&[Vector2::zeros()], &[Vector2::x()], bad).is_err());
    }
}
