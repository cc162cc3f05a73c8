//! The reference coverage belief: dense, exact GP solves of `mu` and `mu*`.

use crate::error::CoreError;
use crate::math::Vector;

use super::{clamp01, CoverageModel, DenseGp, GpParams, Sample};

/// The reference coverage belief: dense, exact GP solves.
#[derive(Debug, Clone)]
pub struct ExactCoverage<const D: usize> {
    params: GpParams,
    targets: Vec<Vector<D>>,
    normals: Vec<Vector<D>>,
    samples: Vec<Sample<D>>,
    mu: Vec<f64>,
}

impl<const D: usize> ExactCoverage<D> {
    /// An empty belief (nothing captured) over `targets` with outward
    /// `normals`.
    pub fn new(targets: &[Vector<D>], normals: &[Vector<D>], params: GpParams) -> Result<Self, CoreError> {
        params.validate()?;
        if normals.len() != targets.len() {
            return Err(CoreError::invalid("target.normals", "one normal per target point is needed"));
        }
        params.check_normals(normals)?;
        Ok(ExactCoverage {
            params,
            targets: targets.to_vec(),
            normals: normals.to_vec(),
            samples: Vec::new(),
            mu: vec![0.0; targets.len()],
        })
    }

    /// The clamped posterior mean at every target point given `samples`.
    fn means(&self, samples: &[Sample<D>]) -> Result<Vec<f64>, CoreError> {
        if samples.is_empty() {
            return Ok(vec![0.0; self.targets.len()]);
        }
        let normals: Vec<Option<Vector<D>>> =
            samples.iter().map(|s| s.site.and_then(|i| self.normals.get(i as usize).copied())).collect();
        let gp = DenseGp::fit_with_normals(samples, &normals, self.params)?;
        Ok(self.targets.iter().zip(&self.normals).map(|(x, n)| clamp01(gp.mean_with_normal(x, Some(n)))).collect())
    }
}

impl<const D: usize> CoverageModel<D> for ExactCoverage<D> {
    fn prior_mean(&self) -> &[f64] {
        &self.mu
    }

    fn gain_over(&self, candidate: &[Sample<D>], weights: Option<&[f64]>) -> f64 {
        if candidate.is_empty() {
            return 0.0;
        }
        let mut union = self.samples.clone();
        union.extend_from_slice(candidate);
        match self.means(&union) {
            Ok(post) => post
                .iter()
                .zip(&self.mu)
                .enumerate()
                .map(|(j, (a, b))| weights.map_or(1.0, |w| w[j]) * (a - b).max(0.0))
                .sum(),
            Err(_) => 0.0,
        }
    }

    fn capture(&mut self, samples: &[Sample<D>]) -> Result<(), CoreError> {
        let mut union = self.samples.clone();
        union.extend_from_slice(samples);
        self.mu = self.means(&union)?;
        self.samples = union;
        Ok(())
    }

    fn samples(&self) -> &[Sample<D>] {
        &self.samples
    }

    fn params(&self) -> GpParams {
        self.params
    }
}
