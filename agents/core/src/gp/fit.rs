//! The hyperparameter fit: `sigma_l`, `sigma_f` by minimising the negative
//! log-likelihood of the captured samples (Nelder-Mead within bounds).

use serde::Deserialize;

use crate::error::CoreError;

use super::{DenseGp, GpParams, Sample};

/// Bounds for the hyperparameter fit; the paper keeps both in `[0, 1]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FitBounds {
    /// `[min, max]` for `sigma_l`.
    pub sigma_l: [f64; 2],
    /// `[min, max]` for `sigma_f`.
    pub sigma_f: [f64; 2],
}

impl Default for FitBounds {
    fn default() -> Self {
        FitBounds { sigma_l: [0.2, 1.0], sigma_f: [0.2, 1.0] }
    }
}

impl FitBounds {
    /// Checks both ranges are finite, positive and ordered.
    pub fn validate(&self) -> Result<(), CoreError> {
        for (name, [lo, hi]) in [("gp.fit_bounds.sigma_l", self.sigma_l), ("gp.fit_bounds.sigma_f", self.sigma_f)] {
            if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
                return Err(CoreError::invalid(name, format!("[{lo}, {hi}] is not a positive, ordered range")));
            }
        }
        Ok(())
    }
}

/// The outcome of a hyperparameter fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitResult {
    /// The fitted parameters (`sigma_n` and `cutoff` unchanged).
    pub params: GpParams,
    /// NLL at the starting parameters.
    pub nll_start: f64,
    /// NLL at the fitted parameters.
    pub nll_end: f64,
}

/// Fits `sigma_l` and `sigma_f` by minimising the negative log-likelihood of
/// `samples` (Nelder-Mead on their logarithms, inside `bounds`). Starts from
/// `start`, clamped into the bounds; deterministic.
pub fn fit_hyperparameters<const D: usize>(
    samples: &[Sample<D>],
    start: GpParams,
    bounds: FitBounds,
) -> Result<FitResult, CoreError> {
    if samples.is_empty() {
        return Err(CoreError::invalid("gp samples", "cannot fit hyperparameters to no samples"));
    }
    let lo = [bounds.sigma_l[0].ln(), bounds.sigma_f[0].ln()];
    let hi = [bounds.sigma_l[1].ln(), bounds.sigma_f[1].ln()];
    if !(lo[0] <= hi[0] && lo[1] <= hi[1]) || lo.iter().chain(&hi).any(|v| !v.is_finite()) {
        return Err(CoreError::invalid("gp.fit_bounds", format!("{bounds:?} are not positive, ordered bounds")));
    }
    let clamp = |v: [f64; 2]| [v[0].clamp(lo[0], hi[0]), v[1].clamp(lo[1], hi[1])];
    let with = |v: [f64; 2]| GpParams { sigma_l: v[0].exp(), sigma_f: v[1].exp(), ..start };
    let nll = |v: [f64; 2]| DenseGp::fit(samples, with(v)).map(|g| g.nll()).unwrap_or(f64::INFINITY);
    let x0 = clamp([start.sigma_l.ln(), start.sigma_f.ln()]);
    let nll_start = DenseGp::fit(samples, start)?.nll();
    // Nelder-Mead simplex in 2D.
    let mut simplex = [x0, clamp([x0[0] + 0.3, x0[1]]), clamp([x0[0], x0[1] - 0.3])];
    if simplex[1] == x0 {
        simplex[1] = clamp([x0[0] - 0.3, x0[1]]);
    }
    if simplex[2] == x0 {
        simplex[2] = clamp([x0[0], x0[1] + 0.3]);
    }
    let mut values = simplex.map(nll);
    for _ in 0..80 {
        let mut order = [0, 1, 2];
        order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
        let (b, m, w) = (order[0], order[1], order[2]);
        if (values[w] - values[b]).abs() < 1e-7 * (1.0 + values[b].abs()) {
            break;
        }
        let centroid = [(simplex[b][0] + simplex[m][0]) / 2.0, (simplex[b][1] + simplex[m][1]) / 2.0];
        let along = |t: f64| {
            clamp([centroid[0] + t * (simplex[w][0] - centroid[0]), centroid[1] + t * (simplex[w][1] - centroid[1])])
        };
        let reflected = along(-1.0);
        let f_r = nll(reflected);
        if f_r < values[b] {
            let expanded = along(-2.0);
            let f_e = nll(expanded);
            if f_e < f_r {
                simplex[w] = expanded;
                values[w] = f_e;
            } else {
                simplex[w] = reflected;
                values[w] = f_r;
            }
        } else if f_r < values[m] {
            simplex[w] = reflected;
            values[w] = f_r;
        } else {
            let contracted = along(0.5);
            let f_c = nll(contracted);
            if f_c < values[w] {
                simplex[w] = contracted;
                values[w] = f_c;
            } else {
                for k in [m, w] {
                    simplex[k] = [(simplex[k][0] + simplex[b][0]) / 2.0, (simplex[k][1] + simplex[b][1]) / 2.0];
                    values[k] = nll(simplex[k]);
                }
            }
        }
    }
    let best = (0..3).min_by(|&a, &b| values[a].total_cmp(&values[b])).unwrap_or(0);
    let (params, nll_end) =
        if values[best] < nll_start { (with(simplex[best]), values[best]) } else { (start, nll_start) };
    Ok(FitResult { params, nll_start, nll_end })
}
