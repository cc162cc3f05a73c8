//! An exact GP: a dense Cholesky factorisation over all samples.

use nalgebra::{DMatrix, DVector};

use crate::error::CoreError;
use crate::math::Vector;

use super::{GpParams, Sample};

/// An exact GP: Cholesky factor of `K + sigma_n^2 I` and the weights
/// `alpha = [K + sigma_n^2 I]^{-1} Y`.
#[derive(Debug, Clone)]
pub struct DenseGp<const D: usize> {
    params: GpParams,
    xs: Vec<Vector<D>>,
    normals: Vec<Option<Vector<D>>>,
    alpha: DVector<f64>,
    log_det: f64,
    y_alpha: f64,
}

impl<const D: usize> DenseGp<D> {
    /// Conditions the GP on `samples` (plain RBF kernel).
    pub fn fit(samples: &[Sample<D>], params: GpParams) -> Result<Self, CoreError> {
        Self::fit_with_normals(samples, &vec![None; samples.len()], params)
    }

    /// Conditions the GP on `samples` whose surface normals (for
    /// `normal_gate`) are `normals` (`None` off the target).
    pub fn fit_with_normals(
        samples: &[Sample<D>],
        normals: &[Option<Vector<D>>],
        params: GpParams,
    ) -> Result<Self, CoreError> {
        let n = samples.len();
        let noise = params.sigma_n * params.sigma_n;
        let k = DMatrix::from_fn(n, n, |i, j| {
            params.kernel_gated(&samples[i].x, normals[i].as_ref(), &samples[j].x, normals[j].as_ref())
                + if i == j { noise } else { 0.0 }
        });
        let y = DVector::from_iterator(n, samples.iter().map(|s| s.y));
        let chol =
            k.cholesky().ok_or_else(|| CoreError::Numerical("gp cholesky (matrix not positive definite)".into()))?;
        let alpha = chol.solve(&y);
        let log_det = 2.0 * chol.l_dirty().diagonal().iter().take(n).map(|d| d.ln()).sum::<f64>();
        let y_alpha = y.dot(&alpha);
        Ok(DenseGp {
            params,
            xs: samples.iter().map(|s| s.x).collect(),
            normals: normals.to_vec(),
            alpha,
            log_det,
            y_alpha,
        })
    }

    /// Posterior mean `m(x) = k(x, X) alpha`.
    pub fn mean(&self, x: &Vector<D>) -> f64 {
        self.mean_with_normal(x, None)
    }

    /// Posterior mean at a point with surface normal `n` (for `normal_gate`).
    pub fn mean_with_normal(&self, x: &Vector<D>, n: Option<&Vector<D>>) -> f64 {
        self.xs
            .iter()
            .zip(&self.normals)
            .zip(self.alpha.iter())
            .map(|((s, ns), a)| self.params.kernel_gated(x, n, s, ns.as_ref()) * a)
            .sum()
    }

    /// Negative log marginal likelihood of the training data:
    /// `0.5 y^T alpha + 0.5 log|K + sigma_n^2 I| + n/2 log(2 pi)`.
    pub fn nll(&self) -> f64 {
        let n = self.xs.len() as f64;
        0.5 * self.y_alpha + 0.5 * self.log_det + 0.5 * n * (2.0 * std::f64::consts::PI).ln()
    }
}
