//! The GP's hyperparameters and the RBF kernel of eq. (11).

use serde::Deserialize;

use crate::error::CoreError;
use crate::math::Vector;

/// GP hyperparameters and the fast path's kernel cutoff.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GpParams {
    /// Sensor noise `sigma_n`.
    pub sigma_n: f64,
    /// Length scale `sigma_l` (metres).
    pub sigma_l: f64,
    /// Signal scale `sigma_f`.
    pub sigma_f: f64,
    /// The fast path drops kernel values below `cutoff * sigma_f^2`.
    pub cutoff: f64,
    /// Off by default (the paper's plain RBF kernel). When set to `c`, two
    /// target-point samples whose surface normals satisfy `n_a . n_b < c`
    /// are uncorrelated: coverage of a wall says nothing about the wall
    /// around the corner or on the other side of a thin slab. Samples off
    /// the target (obstacle hits, misses) then correlate only with each
    /// other, so they no longer lower the belief of target points near
    /// obstacles.
    #[serde(default)]
    pub normal_gate: Option<f64>,
}

impl Default for GpParams {
    fn default() -> Self {
        GpParams { sigma_n: 0.2, sigma_l: 0.6, sigma_f: 1.0, cutoff: 1e-3, normal_gate: None }
    }
}

impl GpParams {
    /// Checks every parameter is finite and positive (`cutoff` in (0, 1)).
    pub fn validate(&self) -> Result<(), CoreError> {
        for (name, v) in [("gp.sigma_n", self.sigma_n), ("gp.sigma_l", self.sigma_l), ("gp.sigma_f", self.sigma_f)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(CoreError::invalid(name, format!("{v} is not positive")));
            }
        }
        if !(self.cutoff > 0.0 && self.cutoff < 1.0) {
            return Err(CoreError::invalid("gp.cutoff", format!("{} is not in (0, 1)", self.cutoff)));
        }
        if let Some(g) = self.normal_gate {
            if !(-1.0..=1.0).contains(&g) {
                return Err(CoreError::invalid("gp.normal_gate", format!("{g} is not in [-1, 1]")));
            }
        }
        Ok(())
    }

    /// The RBF kernel of eq. (11) for a squared distance.
    #[inline]
    pub fn kernel_d2(&self, d2: f64) -> f64 {
        self.sigma_f * self.sigma_f * (-d2 / (2.0 * self.sigma_l * self.sigma_l)).exp()
    }

    /// The RBF kernel of eq. (11).
    #[inline]
    pub fn kernel<const D: usize>(&self, a: &Vector<D>, b: &Vector<D>) -> f64 {
        self.kernel_d2((a - b).norm_squared())
    }

    /// Under a normal gate, every target point must correlate with itself:
    /// `n . n >= gate`, which every unit normal meets. A zero (degenerate)
    /// or short normal would be closed to itself, its point would have no
    /// variance of its own, and every photo holding it would gain nothing.
    pub fn check_normals<const D: usize>(&self, normals: &[Vector<D>]) -> Result<(), CoreError> {
        let Some(g) = self.normal_gate else {
            return Ok(());
        };
        match normals.iter().position(|n| {
            let l2 = n.dot(n);
            l2.is_nan() || l2 < g
        }) {
            None => Ok(()),
            Some(i) => Err(CoreError::invalid(
                format!("target.normals[{i}]"),
                format!(
                    "has length {:.3e}: the normal gate (gp.normal_gate = {g}) closes its point to itself; give unit normals",
                    normals[i].norm()
                ),
            )),
        }
    }

    /// Whether samples with these normals may correlate (see `normal_gate`).
    #[inline]
    pub fn gate_open<const D: usize>(&self, a: Option<&Vector<D>>, b: Option<&Vector<D>>) -> bool {
        match (self.normal_gate, a, b) {
            (None, _, _) => true,
            (Some(g), Some(a), Some(b)) => a.dot(b) >= g,
            // Off-target samples form their own class: correlating them
            // with every face would make the kernel indefinite.
            (Some(_), None, None) => true,
            (Some(_), _, _) => false,
        }
    }

    /// The kernel between points with optional surface normals.
    #[inline]
    pub fn kernel_gated<const D: usize>(
        &self,
        a: &Vector<D>,
        na: Option<&Vector<D>>,
        b: &Vector<D>,
        nb: Option<&Vector<D>>,
    ) -> f64 {
        if self.gate_open(na, nb) {
            self.kernel(a, b)
        } else {
            0.0
        }
    }

    /// The radius beyond which the fast path treats the kernel as zero.
    pub fn cutoff_radius(&self) -> f64 {
        self.sigma_l * (2.0 * (1.0 / self.cutoff).ln()).sqrt()
    }
}
