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
//! `cutoff`. The local system is solved by conjugate gradients on a sparse
//! matrix. `tests/gp_fast_vs_exact.rs` checks the two paths rank candidates
//! alike and agree on the gain within 2 %.

use nalgebra::{DMatrix, DVector};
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

/// What a coverage belief offers the scorer.
pub trait CoverageModel<const D: usize>: Send + Sync {
    /// Prior coverage belief `mu_j` of every target point, in `[0, 1]`.
    fn prior_mean(&self) -> &[f64];
    /// The coverage gain a candidate's samples would add (see module docs).
    fn gain(&self, candidate: &[Sample<D>]) -> f64;
    /// Adds a captured photo's samples to the belief.
    fn capture(&mut self, samples: &[Sample<D>]) -> Result<(), CoreError>;
    /// All samples captured so far.
    fn samples(&self) -> &[Sample<D>];
    /// The hyperparameters in use.
    fn params(&self) -> GpParams;
}

#[inline]
fn clamp01(v: f64) -> f64 {
    v.clamp(0.0, 1.0)
}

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

    fn gain(&self, candidate: &[Sample<D>]) -> f64 {
        if candidate.is_empty() {
            return 0.0;
        }
        let mut union = self.samples.clone();
        union.extend_from_slice(candidate);
        match self.means(&union) {
            Ok(post) => post.iter().zip(&self.mu).map(|(a, b)| (a - b).max(0.0)).sum(),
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

/// A uniform grid with CSR buckets, for radius-`R` neighbour queries.
#[derive(Debug, Clone)]
struct Buckets<const D: usize> {
    lo: Vector<D>,
    cell: f64,
    /// Cells to scan on each side of a query point's cell.
    reach: isize,
    dims: [usize; D],
    starts: Vec<u32>,
    entries: Vec<u32>,
}

impl<const D: usize> Buckets<D> {
    /// Buckets over `[lo, hi]` for queries of radius `radius` (cells of
    /// `radius / 2`, scanning two cells each side: fewer distance tests than
    /// one-cell buckets for the same guarantee).
    fn empty(lo: Vector<D>, hi: Vector<D>, radius: f64) -> Self {
        let cell = radius / 2.0;
        let mut dims = [1usize; D];
        for a in 0..D {
            dims[a] = (((hi[a] - lo[a]) / cell).ceil() as usize).max(1);
        }
        let n: usize = dims.iter().product();
        Buckets { lo, cell, reach: 2, dims, starts: vec![0; n + 1], entries: Vec::new() }
    }

    /// Empty buckets over the same grid.
    fn same_geometry(&self) -> Self {
        Buckets { starts: vec![0; self.starts.len()], entries: Vec::new(), ..*self }
    }

    fn n_cells(&self) -> usize {
        self.starts.len() - 1
    }

    /// Cell coordinates of `x`, or `None` outside the grid.
    #[inline]
    fn coords(&self, x: &Vector<D>) -> Option<[usize; D]> {
        let mut c = [0usize; D];
        for a in 0..D {
            let f = ((x[a] - self.lo[a]) / self.cell).floor();
            if !(f >= 0.0 && f < self.dims[a] as f64) {
                return None;
            }
            c[a] = f as usize;
        }
        Some(c)
    }

    #[inline]
    fn flat(&self, c: &[usize; D]) -> usize {
        let mut f = 0;
        for a in (0..D).rev() {
            f = f * self.dims[a] + c[a];
        }
        f
    }

    /// Rebuilds the buckets from points (those outside the grid are skipped).
    fn fill(&mut self, points: impl Iterator<Item = Vector<D>> + Clone) {
        let n = self.n_cells();
        self.starts.clear();
        self.starts.resize(n + 1, 0);
        for p in points.clone() {
            if let Some(c) = self.coords(&p) {
                let f = self.flat(&c);
                self.starts[f + 1] += 1;
            }
        }
        for c in 0..n {
            self.starts[c + 1] += self.starts[c];
        }
        let mut next = self.starts.clone();
        self.entries.clear();
        self.entries.resize(self.starts[n] as usize, 0);
        for (i, p) in points.enumerate() {
            if let Some(c) = self.coords(&p) {
                let f = self.flat(&c);
                self.entries[next[f] as usize] = i as u32;
                next[f] += 1;
            }
        }
    }

    /// Calls `f(i)` for every bucketed index in the cells within `reach` of
    /// `x`'s cell: a superset of the points within `radius` of `x`.
    #[inline]
    fn for_each_near(&self, x: &Vector<D>, mut f: impl FnMut(usize)) {
        let mut lo = [0usize; D];
        let mut hi = [0usize; D];
        for a in 0..D {
            let c = ((x[a] - self.lo[a]) / self.cell).floor();
            let c = if c.is_finite() { c as isize } else { return };
            let l = (c - self.reach).max(0);
            let h = (c + self.reach).min(self.dims[a] as isize - 1);
            if l > h {
                return;
            }
            lo[a] = l as usize;
            hi[a] = h as usize;
        }
        // Iterate rows along axis 0 contiguously.
        let mut idx = lo;
        loop {
            let row_start = self.flat(&idx);
            let row_end = row_start + (hi[0] - lo[0]);
            let (s, e) = (self.starts[row_start] as usize, self.starts[row_end + 1] as usize);
            for &i in &self.entries[s..e] {
                f(i as usize);
            }
            let mut a = 1;
            loop {
                if a >= D {
                    return;
                }
                if idx[a] < hi[a] {
                    idx[a] += 1;
                    break;
                }
                idx[a] = lo[a];
                a += 1;
            }
        }
    }
}

/// A symmetric sparse matrix in CSR form.
#[derive(Debug, Default, Clone)]
struct SparseSym {
    starts: Vec<usize>,
    cols: Vec<u32>,
    vals: Vec<f64>,
}

impl SparseSym {
    fn mul(&self, x: &[f64], y: &mut [f64]) {
        for (i, yi) in y.iter_mut().enumerate() {
            let (s, e) = (self.starts[i], self.starts[i + 1]);
            *yi = self.cols[s..e].iter().zip(&self.vals[s..e]).map(|(&c, &v)| v * x[c as usize]).sum();
        }
    }
}

/// Conjugate gradients for `A x = b` from `x`'s initial value; stops at
/// `|r| <= tol |b|`.
fn conjugate_gradient(a: &SparseSym, b: &[f64], x: &mut [f64], tol: f64, max_iter: usize) {
    let n = b.len();
    let mut ax = vec![0.0; n];
    a.mul(x, &mut ax);
    let mut r: Vec<f64> = b.iter().zip(&ax).map(|(b, ax)| b - ax).collect();
    let b_norm2: f64 = b.iter().map(|v| v * v).sum();
    if b_norm2 == 0.0 {
        x.iter_mut().for_each(|v| *v = 0.0);
        return;
    }
    let stop = tol * tol * b_norm2;
    let mut p = r.clone();
    let mut rr: f64 = r.iter().map(|v| v * v).sum();
    let mut ap = vec![0.0; n];
    for _ in 0..max_iter {
        if rr <= stop {
            break;
        }
        a.mul(&p, &mut ap);
        let pap: f64 = p.iter().zip(&ap).map(|(a, b)| a * b).sum();
        if pap <= 0.0 {
            break;
        }
        let step = rr / pap;
        for i in 0..n {
            x[i] += step * p[i];
            r[i] -= step * ap[i];
        }
        let rr_new: f64 = r.iter().map(|v| v * v).sum();
        let beta = rr_new / rr;
        rr = rr_new;
        for i in 0..n {
            p[i] = r[i] + beta * p[i];
        }
    }
}

/// Relative residual at which a candidate's local solve stops: the gain is
/// a sum of clamped beliefs; at 1e-4 the gain moves by well under 0.1 %
/// (measured against 1e-5 and 1e-3 in `tests/gp_fast_vs_exact.rs`).
const CG_TOLERANCE_CANDIDATE: f64 = 1e-4;
/// Relative residual of the prior solve after a capture (done once a photo).
const CG_TOLERANCE_CAPTURE: f64 = 1e-9;
const CG_MAX_ITER: usize = 4000;
/// Entries of the kernel lookup table over `[0, R^2]`.
const KERNEL_TABLE_SIZE: usize = 2048;
/// Precomputed target-to-target neighbourhoods are kept only while they hold
/// at most this many entries (12 bytes each); finer targets use buckets.
const NEIGHBOUR_LIST_BUDGET: usize = 4_000_000;
const NO_NODE: u32 = u32::MAX;

/// A GP training point after merging identical samples: `n` observations
/// of `y` at `x` are one observation with noise `sigma_n^2 / n`, which gives
/// exactly the same posterior mean.
#[derive(Debug, Clone, Copy)]
struct Node<const D: usize> {
    x: Vector<D>,
    y: f64,
    noise: f64,
    /// The target point `x` lies on, when neighbour lists are in use.
    site: Option<u32>,
    /// The surface normal of the target point `x` lies on (for `normal_gate`).
    normal: Option<Vector<D>>,
}

/// The order nodes are kept in: lexicographic in `(x, y)`.
fn point_order<const D: usize>(ax: &Vector<D>, ay: f64, bx: &Vector<D>, by: f64) -> std::cmp::Ordering {
    for k in 0..D {
        match ax[k].total_cmp(&bx[k]) {
            std::cmp::Ordering::Equal => {}
            o => return o,
        }
    }
    ay.total_cmp(&by)
}

/// Merges identical `(x, y)` samples into nodes, in a deterministic order.
/// `use_sites` keeps the samples' target indices.
fn merge_samples<const D: usize>(
    samples: &[Sample<D>],
    noise: f64,
    use_sites: bool,
    normals: &[Vector<D>],
) -> Vec<Node<D>> {
    let mut order: Vec<&Sample<D>> = samples.iter().collect();
    order.sort_by(|a, b| point_order(&a.x, a.y, &b.x, b.y));
    let mut nodes: Vec<Node<D>> = Vec::with_capacity(order.len());
    let mut counts: Vec<f64> = Vec::with_capacity(order.len());
    for s in order {
        if let (Some(last), Some(count)) = (nodes.last(), counts.last_mut()) {
            if last.x == s.x && last.y == s.y {
                *count += 1.0;
                continue;
            }
        }
        nodes.push(Node {
            x: s.x,
            y: s.y,
            noise,
            site: if use_sites { s.site } else { None },
            normal: s.site.and_then(|i| normals.get(i as usize).copied()),
        });
        counts.push(1.0);
    }
    for (n, c) in nodes.iter_mut().zip(counts) {
        n.noise = noise / c;
    }
    nodes
}

/// For every target point, the target points within the cutoff radius and
/// their kernel values (CSR).
#[derive(Debug, Clone)]
struct SiteNeighbours {
    starts: Vec<u32>,
    idx: Vec<u32>,
    k: Vec<f64>,
}

impl SiteNeighbours {
    #[inline]
    fn of(&self, site: u32) -> impl Iterator<Item = (usize, f64)> + '_ {
        let (s, e) = (self.starts[site as usize] as usize, self.starts[site as usize + 1] as usize);
        self.idx[s..e].iter().zip(&self.k[s..e]).map(|(&t, &k)| (t as usize, k))
    }
}

/// Per-call working memory of [`LocalCoverage::gain`], reused through a
/// thread-local so candidates do not allocate target-sized arrays.
#[derive(Debug, Default)]
struct Scratch {
    /// Target index -> first local node on it (`NO_NODE` outside a call).
    site_pos: Vec<u32>,
    /// Change of the posterior mean per target point (0 outside a call).
    change: Vec<f64>,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::new(Scratch::default());
}

/// The fast coverage belief: truncated kernel, local sparse solves.
#[derive(Debug, Clone)]
pub struct LocalCoverage<const D: usize> {
    params: GpParams,
    radius2: f64,
    /// `kernel_d2` sampled on `[0, R^2]`, for linear interpolation.
    table: Vec<f64>,
    table_scale: f64,
    targets: Vec<Vector<D>>,
    normals: Vec<Vector<D>>,
    target_buckets: Buckets<D>,
    sites: Option<SiteNeighbours>,
    /// Every captured sample, as given.
    samples: Vec<Sample<D>>,
    /// The samples within the grid (farther ones cannot change any belief),
    /// merged into nodes.
    nodes: Vec<Node<D>>,
    /// Target index -> first prior node on it; chained through `site_next`.
    site_head: Vec<u32>,
    site_next: Vec<u32>,
    /// Buckets over the prior nodes that lie on no target point.
    free_buckets: Buckets<D>,
    free_nodes: Vec<u32>,
    alpha: Vec<f64>,
    mu_raw: Vec<f64>,
    mu: Vec<f64>,
}

impl<const D: usize> LocalCoverage<D> {
    /// An empty belief (nothing captured) over `targets` with outward
    /// `normals`.
    pub fn new(targets: &[Vector<D>], normals: &[Vector<D>], params: GpParams) -> Result<Self, CoreError> {
        params.validate()?;
        if targets.is_empty() {
            return Err(CoreError::invalid("target", "the target has no points"));
        }
        if normals.len() != targets.len() {
            return Err(CoreError::invalid("target.normals", "one normal per target point is needed"));
        }
        let r = params.cutoff_radius();
        let mut lo = targets[0];
        let mut hi = targets[0];
        for t in targets {
            lo = lo.inf(t);
            hi = hi.sup(t);
        }
        lo -= Vector::<D>::repeat(r * 1.001);
        hi += Vector::<D>::repeat(r * 1.001);
        let mut target_buckets = Buckets::empty(lo, hi, r);
        target_buckets.fill(targets.iter().copied());
        let free_buckets = target_buckets.same_geometry();
        let radius2 = r * r;
        let table_scale = KERNEL_TABLE_SIZE as f64 / radius2;
        let table = (0..=KERNEL_TABLE_SIZE + 1).map(|i| params.kernel_d2(i as f64 / table_scale)).collect();
        let mut me = LocalCoverage {
            params,
            radius2,
            table,
            table_scale,
            targets: targets.to_vec(),
            normals: normals.to_vec(),
            target_buckets,
            sites: None,
            samples: Vec::new(),
            nodes: Vec::new(),
            site_head: vec![NO_NODE; targets.len()],
            site_next: Vec::new(),
            free_buckets,
            free_nodes: Vec::new(),
            alpha: Vec::new(),
            mu_raw: vec![0.0; targets.len()],
            mu: vec![0.0; targets.len()],
        };
        me.sites = me.site_neighbours();
        Ok(me)
    }

    /// Precomputes the target-to-target neighbourhoods, unless too large.
    fn site_neighbours(&self) -> Option<SiteNeighbours> {
        let mut n = SiteNeighbours { starts: vec![0], idx: Vec::new(), k: Vec::new() };
        for (i, x) in self.targets.iter().enumerate() {
            self.target_buckets.for_each_near(x, |j| {
                if !self.params.gate_open(Some(&self.normals[i]), Some(&self.normals[j])) {
                    return;
                }
                if let Some(k) = self.k_trunc(x, &self.targets[j]) {
                    n.idx.push(j as u32);
                    n.k.push(k);
                }
            });
            if n.idx.len() > NEIGHBOUR_LIST_BUDGET {
                return None;
            }
            n.starts.push(n.idx.len() as u32);
        }
        Some(n)
    }

    /// The truncated kernel, by table lookup (interpolation error < 1e-6).
    #[inline]
    fn k_trunc(&self, a: &Vector<D>, b: &Vector<D>) -> Option<f64> {
        let d2 = (a - b).norm_squared();
        if d2 < self.radius2 {
            let t = d2 * self.table_scale;
            let i = t as usize;
            let f = t - i as f64;
            Some(self.table[i] + f * (self.table[i + 1] - self.table[i]))
        } else {
            None
        }
    }

    /// Calls `f(j, k)` for every node `j` of `set` within the cutoff of
    /// `probe`, with the kernel value `k` (the probe itself included if it
    /// is in the set).
    #[inline]
    fn for_each_neighbour(&self, probe: &Node<D>, set: &NodeSet<'_, D>, mut f: impl FnMut(usize, f64)) {
        if let Some(sites) = &self.sites {
            match probe.site {
                Some(site) => {
                    for (t, k) in sites.of(site) {
                        let mut j = set.head[t];
                        while j != NO_NODE {
                            f(j as usize, k);
                            j = set.next[j as usize];
                        }
                    }
                }
                None => self.target_buckets.for_each_near(&probe.x, |t| {
                    let mut j = set.head[t];
                    if j != NO_NODE && self.params.gate_open(probe.normal.as_ref(), Some(&self.normals[t])) {
                        if let Some(k) = self.k_trunc(&probe.x, &self.targets[t]) {
                            while j != NO_NODE {
                                f(j as usize, k);
                                j = set.next[j as usize];
                            }
                        }
                    }
                }),
            }
        }
        if set.free_ids.is_empty() {
            return;
        }
        set.free.for_each_near(&probe.x, |q| {
            let j = set.free_ids[q] as usize;
            if !self.params.gate_open(probe.normal.as_ref(), set.nodes[j].normal.as_ref()) {
                return;
            }
            if let Some(k) = self.k_trunc(&probe.x, &set.nodes[j].x) {
                f(j, k);
            }
        });
    }

    /// Builds the sparse `K + diag(noise)` over a node set.
    fn system(&self, set: &NodeSet<'_, D>) -> SparseSym {
        let n_nodes = set.nodes.len();
        let per_row = self.sites.as_ref().map_or(16, |s| s.idx.len() / self.targets.len().max(1) + 1);
        let mut m = SparseSym {
            starts: Vec::with_capacity(n_nodes + 1),
            cols: Vec::with_capacity(n_nodes * per_row),
            vals: Vec::with_capacity(n_nodes * per_row),
        };
        m.starts.push(0);
        for (i, n) in set.nodes.iter().enumerate() {
            self.for_each_neighbour(n, set, |j, k| {
                m.cols.push(j as u32);
                m.vals.push(if i == j { k + n.noise } else { k });
            });
            m.starts.push(m.cols.len());
        }
        m
    }

    /// Calls `f(t, k)` for every target point `t` within the cutoff of `n`.
    #[inline]
    fn for_each_target(&self, n: &Node<D>, mut f: impl FnMut(usize, f64)) {
        match (n.site, &self.sites) {
            (Some(site), Some(sites)) => sites.of(site).for_each(|(t, k)| f(t, k)),
            _ => self.target_buckets.for_each_near(&n.x, |t| {
                if !self.params.gate_open(n.normal.as_ref(), Some(&self.normals[t])) {
                    return;
                }
                if let Some(k) = self.k_trunc(&n.x, &self.targets[t]) {
                    f(t, k);
                }
            }),
        }
    }

    /// Site chains (`head` must be all `NO_NODE`, of target size), and
    /// buckets over the nodes on no target point.
    fn index(&self, nodes: &[Node<D>], head: &mut [u32]) -> (Vec<u32>, Buckets<D>, Vec<u32>) {
        let mut next = vec![NO_NODE; nodes.len()];
        let mut free_ids = Vec::new();
        for (i, n) in nodes.iter().enumerate() {
            match n.site {
                Some(site) => {
                    next[i] = head[site as usize];
                    head[site as usize] = i as u32;
                }
                None => free_ids.push(i as u32),
            }
        }
        // Queries skip the free buckets when there are no free nodes, so an
        // unfilled (empty) index is enough then.
        let mut free = Buckets { starts: Vec::new(), entries: Vec::new(), ..self.target_buckets };
        if !free_ids.is_empty() {
            free.starts = vec![0; self.target_buckets.starts.len()];
            free.fill(free_ids.iter().map(|&i| nodes[i as usize].x));
        }
        (next, free, free_ids)
    }

    fn keep(&self, s: &Sample<D>) -> bool {
        self.target_buckets.coords(&s.x).is_some()
    }

    fn prior_set(&self) -> NodeSet<'_, D> {
        NodeSet {
            nodes: &self.nodes,
            head: &self.site_head,
            next: &self.site_next,
            free: &self.free_buckets,
            free_ids: &self.free_nodes,
        }
    }
}

/// A borrowed set of nodes with its neighbour-search index.
struct NodeSet<'a, const D: usize> {
    nodes: &'a [Node<D>],
    /// Target index -> first node on it (chained through `next`).
    head: &'a [u32],
    next: &'a [u32],
    /// Buckets over the nodes on no target point, holding indices into `free_ids`.
    free: &'a Buckets<D>,
    free_ids: &'a [u32],
}

impl<const D: usize> CoverageModel<D> for LocalCoverage<D> {
    fn prior_mean(&self) -> &[f64] {
        &self.mu
    }

    fn gain(&self, candidate: &[Sample<D>]) -> f64 {
        let kept: Vec<Sample<D>> = candidate.iter().filter(|s| self.keep(s)).copied().collect();
        if kept.is_empty() {
            return 0.0;
        }
        let new_nodes =
            merge_samples(&kept, self.params.sigma_n * self.params.sigma_n, self.sites.is_some(), &self.normals);
        let prior = self.prior_set();
        // A new node on a target point that already holds a prior node with
        // the same label is one more observation of it: merging lowers that
        // node's noise (n observations = noise / n) instead of adding an
        // unknown. `merged[p]` is the prior node's new noise.
        let mut merged: Vec<(u32, f64)> = Vec::new();
        let mut nodes: Vec<Node<D>> = Vec::with_capacity(2 * new_nodes.len());
        let mut residual = Vec::with_capacity(2 * new_nodes.len());
        let mut near_prior: Vec<u32> = Vec::new();
        for n in &new_nodes {
            let mut m_p = 0.0;
            self.for_each_neighbour(n, &prior, |j, k| {
                m_p += k * self.alpha[j];
                near_prior.push(j as u32);
            });
            let twin =
                n.site.map(|s| self.site_head[s as usize]).filter(|&p| p != NO_NODE && self.nodes[p as usize].y == n.y);
            match twin {
                Some(p) => {
                    let old = self.nodes[p as usize].noise;
                    merged.push((p, 1.0 / (1.0 / old + 1.0 / n.noise)));
                }
                None => {
                    nodes.push(*n);
                    residual.push(n.y - m_p);
                }
            }
        }
        merged.sort_unstable_by_key(|m| m.0);
        near_prior.sort_unstable();
        near_prior.dedup();
        // Local unknowns: the new nodes, then the nearby prior nodes. With
        // the warm start at the prior weights, a merged node's residual is
        // `(old noise - new noise) * alpha`; other prior nodes start at 0.
        for &p in &near_prior {
            let mut node = self.nodes[p as usize];
            let mut r = 0.0;
            if let Ok(m) = merged.binary_search_by_key(&p, |m| m.0) {
                let new_noise = merged[m].1;
                r = (node.noise - new_noise) * self.alpha[p as usize];
                node.noise = new_noise;
            }
            nodes.push(node);
            residual.push(r);
        }
        SCRATCH.with(|cell| {
            let mut scratch = cell.borrow_mut();
            let Scratch { site_pos: head, change } = &mut *scratch;
            head.clear();
            head.resize(self.targets.len(), NO_NODE);
            change.resize(self.targets.len(), 0.0);
            let (next, free, free_ids) = self.index(&nodes, head);
            let local = NodeSet { nodes: &nodes, head, next: &next, free: &free, free_ids: &free_ids };
            let system = self.system(&local);
            for n in &nodes {
                if let Some(site) = n.site {
                    head[site as usize] = NO_NODE;
                }
            }
            let mut delta = vec![0.0; nodes.len()];
            conjugate_gradient(&system, &residual, &mut delta, CG_TOLERANCE_CANDIDATE, CG_MAX_ITER);
            // Change of the posterior mean at the target points near L.
            let mut touched: Vec<u32> = Vec::new();
            for (n, d) in nodes.iter().zip(&delta) {
                if *d == 0.0 {
                    continue;
                }
                self.for_each_target(n, |t, k| {
                    if change[t] == 0.0 {
                        touched.push(t as u32);
                    }
                    change[t] += k * d;
                });
            }
            let mut gain = 0.0;
            for &t in &touched {
                let t = t as usize;
                gain += (clamp01(self.mu_raw[t] + change[t]) - self.mu[t]).max(0.0);
                change[t] = 0.0;
            }
            gain
        })
    }

    fn capture(&mut self, samples: &[Sample<D>]) -> Result<(), CoreError> {
        self.samples.extend_from_slice(samples);
        let kept: Vec<Sample<D>> = self.samples.iter().filter(|s| self.keep(s)).copied().collect();
        let old: Vec<(Node<D>, f64)> = self.nodes.iter().copied().zip(self.alpha.iter().copied()).collect();
        self.nodes =
            merge_samples(&kept, self.params.sigma_n * self.params.sigma_n, self.sites.is_some(), &self.normals);
        // Warm start from the previous weights where a node is unchanged.
        self.alpha = vec![0.0; self.nodes.len()];
        let mut j = 0;
        for (i, n) in self.nodes.iter().enumerate() {
            while j < old.len() && point_order(&old[j].0.x, old[j].0.y, &n.x, n.y).is_lt() {
                j += 1;
            }
            if j < old.len() && old[j].0.x == n.x && old[j].0.y == n.y {
                self.alpha[i] = old[j].1;
            }
        }
        let mut head = vec![NO_NODE; self.targets.len()];
        let (next, free, free_ids) = self.index(&self.nodes, &mut head);
        self.site_head = head;
        self.site_next = next;
        self.free_buckets = free;
        self.free_nodes = free_ids;
        let system = self.system(&self.prior_set());
        let y: Vec<f64> = self.nodes.iter().map(|n| n.y).collect();
        conjugate_gradient(&system, &y, &mut self.alpha, CG_TOLERANCE_CAPTURE, CG_MAX_ITER);
        let mut mu_raw = vec![0.0; self.targets.len()];
        for (n, a) in self.nodes.iter().zip(&self.alpha) {
            self.for_each_target(n, |t, k| mu_raw[t] += k * a);
        }
        self.mu = mu_raw.iter().map(|&m| clamp01(m)).collect();
        self.mu_raw = mu_raw;
        Ok(())
    }

    fn samples(&self) -> &[Sample<D>] {
        &self.samples
    }

    fn params(&self) -> GpParams {
        self.params
    }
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
