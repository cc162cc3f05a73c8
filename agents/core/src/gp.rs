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
}

impl Default for GpParams {
    fn default() -> Self {
        GpParams {
            sigma_n: 0.2,
            sigma_l: 0.6,
            sigma_f: 1.0,
            cutoff: 1e-3,
        }
    }
}

impl GpParams {
    /// Checks every parameter is finite and positive (`cutoff` in (0, 1)).
    pub fn validate(&self) -> Result<(), CoreError> {
        for (name, v) in [
            ("gp.sigma_n", self.sigma_n),
            ("gp.sigma_l", self.sigma_l),
            ("gp.sigma_f", self.sigma_f),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(CoreError::invalid(name, format!("{v} is not positive")));
            }
        }
        if !(self.cutoff > 0.0 && self.cutoff < 1.0) {
            return Err(CoreError::invalid(
                "gp.cutoff",
                format!("{} is not in (0, 1)", self.cutoff),
            ));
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
}

/// An exact GP: Cholesky factor of `K + sigma_n^2 I` and the weights
/// `alpha = [K + sigma_n^2 I]^{-1} Y`.
#[derive(Debug, Clone)]
pub struct DenseGp<const D: usize> {
    params: GpParams,
    xs: Vec<Vector<D>>,
    alpha: DVector<f64>,
    log_det: f64,
    y_alpha: f64,
}

impl<const D: usize> DenseGp<D> {
    /// Conditions the GP on `samples`.
    pub fn fit(samples: &[Sample<D>], params: GpParams) -> Result<Self, CoreError> {
        let n = samples.len();
        let noise = params.sigma_n * params.sigma_n;
        let k = DMatrix::from_fn(n, n, |i, j| {
            params.kernel(&samples[i].x, &samples[j].x) + if i == j { noise } else { 0.0 }
        });
        let y = DVector::from_iterator(n, samples.iter().map(|s| s.y));
        let chol = k.cholesky().ok_or_else(|| {
            CoreError::Numerical("gp cholesky (matrix not positive definite)".into())
        })?;
        let alpha = chol.solve(&y);
        let log_det = 2.0
            * chol
                .l_dirty()
                .diagonal()
                .iter()
                .take(n)
                .map(|d| d.ln())
                .sum::<f64>();
        let y_alpha = y.dot(&alpha);
        Ok(DenseGp {
            params,
            xs: samples.iter().map(|s| s.x).collect(),
            alpha,
            log_det,
            y_alpha,
        })
    }

    /// Posterior mean `m(x) = k(x, X) alpha`.
    pub fn mean(&self, x: &Vector<D>) -> f64 {
        self.xs
            .iter()
            .zip(self.alpha.iter())
            .map(|(s, a)| self.params.kernel(x, s) * a)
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
        FitBounds {
            sigma_l: [0.2, 1.0],
            sigma_f: [0.2, 1.0],
        }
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
        return Err(CoreError::invalid(
            "gp samples",
            "cannot fit hyperparameters to no samples",
        ));
    }
    let lo = [bounds.sigma_l[0].ln(), bounds.sigma_f[0].ln()];
    let hi = [bounds.sigma_l[1].ln(), bounds.sigma_f[1].ln()];
    if !(lo[0] <= hi[0] && lo[1] <= hi[1]) || lo.iter().chain(&hi).any(|v| !v.is_finite()) {
        return Err(CoreError::invalid(
            "gp.fit_bounds",
            format!("{bounds:?} are not positive, ordered bounds"),
        ));
    }
    let clamp = |v: [f64; 2]| [v[0].clamp(lo[0], hi[0]), v[1].clamp(lo[1], hi[1])];
    let with = |v: [f64; 2]| GpParams {
        sigma_l: v[0].exp(),
        sigma_f: v[1].exp(),
        ..start
    };
    let nll = |v: [f64; 2]| {
        DenseGp::fit(samples, with(v))
            .map(|g| g.nll())
            .unwrap_or(f64::INFINITY)
    };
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
        let centroid = [
            (simplex[b][0] + simplex[m][0]) / 2.0,
            (simplex[b][1] + simplex[m][1]) / 2.0,
        ];
        let along = |t: f64| {
            clamp([
                centroid[0] + t * (simplex[w][0] - centroid[0]),
                centroid[1] + t * (simplex[w][1] - centroid[1]),
            ])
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
                    simplex[k] = [
                        (simplex[k][0] + simplex[b][0]) / 2.0,
                        (simplex[k][1] + simplex[b][1]) / 2.0,
                    ];
                    values[k] = nll(simplex[k]);
                }
            }
        }
    }
    let best = (0..3)
        .min_by(|&a, &b| values[a].total_cmp(&values[b]))
        .unwrap_or(0);
    let (params, nll_end) = if values[best] < nll_start {
        (with(simplex[best]), values[best])
    } else {
        (start, nll_start)
    };
    Ok(FitResult {
        params,
        nll_start,
        nll_end,
    })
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
    samples: Vec<Sample<D>>,
    mu: Vec<f64>,
}

impl<const D: usize> ExactCoverage<D> {
    /// An empty belief (nothing captured) over `targets`.
    pub fn new(targets: &[Vector<D>], params: GpParams) -> Result<Self, CoreError> {
        params.validate()?;
        Ok(ExactCoverage {
            params,
            targets: targets.to_vec(),
            samples: Vec::new(),
            mu: vec![0.0; targets.len()],
        })
    }

    /// The clamped posterior mean at every target point given `samples`.
    fn means(&self, samples: &[Sample<D>]) -> Result<Vec<f64>, CoreError> {
        if samples.is_empty() {
            return Ok(vec![0.0; self.targets.len()]);
        }
        let gp = DenseGp::fit(samples, self.params)?;
        Ok(self.targets.iter().map(|x| clamp01(gp.mean(x))).collect())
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
            Ok(post) => post
                .iter()
                .zip(&self.mu)
                .map(|(a, b)| (a - b).max(0.0))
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

/// A uniform grid with CSR buckets, for radius-`R` neighbour queries.
#[derive(Debug, Clone)]
struct Buckets<const D: usize> {
    lo: Vector<D>,
    cell: f64,
    dims: [usize; D],
    starts: Vec<u32>,
    entries: Vec<u32>,
}

impl<const D: usize> Buckets<D> {
    fn empty(lo: Vector<D>, hi: Vector<D>, cell: f64) -> Self {
        let mut dims = [1usize; D];
        for a in 0..D {
            dims[a] = (((hi[a] - lo[a]) / cell).ceil() as usize).max(1);
        }
        let n: usize = dims.iter().product();
        Buckets {
            lo,
            cell,
            dims,
            starts: vec![0; n + 1],
            entries: Vec::new(),
        }
    }

    /// Empty buckets over the same grid.
    fn same_geometry(&self) -> Self {
        Buckets {
            lo: self.lo,
            cell: self.cell,
            dims: self.dims,
            starts: vec![0; self.starts.len()],
            entries: Vec::new(),
        }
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

    /// Calls `f(i)` for every bucketed index in the 3^D cells around `x`
    /// (a superset of the points within one cell edge of `x`).
    #[inline]
    fn for_each_near(&self, x: &Vector<D>, mut f: impl FnMut(usize)) {
        let mut lo = [0usize; D];
        let mut hi = [0usize; D];
        for a in 0..D {
            let c = ((x[a] - self.lo[a]) / self.cell).floor();
            let c = if c.is_finite() { c as isize } else { return };
            let l = (c - 1).max(0);
            let h = (c + 1).min(self.dims[a] as isize - 1);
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
            let (s, e) = (
                self.starts[row_start] as usize,
                self.starts[row_end + 1] as usize,
            );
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
            let mut acc = 0.0;
            for k in s..e {
                acc += self.vals[k] * x[self.cols[k] as usize];
            }
            *yi = acc;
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

/// Relative residual at which the fast path's solves stop.
const CG_TOLERANCE: f64 = 1e-7;
const CG_MAX_ITER: usize = 1000;

/// The fast coverage belief: truncated kernel, local sparse solves.
#[derive(Debug, Clone)]
pub struct LocalCoverage<const D: usize> {
    params: GpParams,
    radius2: f64,
    targets: Vec<Vector<D>>,
    target_buckets: Buckets<D>,
    /// Samples within the grid (those farther from every target point than
    /// the cutoff radius cannot change any belief and are not kept).
    samples: Vec<Sample<D>>,
    sample_buckets: Buckets<D>,
    alpha: Vec<f64>,
    mu_raw: Vec<f64>,
    mu: Vec<f64>,
}

impl<const D: usize> LocalCoverage<D> {
    /// An empty belief (nothing captured) over `targets`.
    pub fn new(targets: &[Vector<D>], params: GpParams) -> Result<Self, CoreError> {
        params.validate()?;
        if targets.is_empty() {
            return Err(CoreError::invalid("target", "the target has no points"));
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
        let sample_buckets = Buckets::empty(lo, hi, r);
        Ok(LocalCoverage {
            params,
            radius2: r * r,
            targets: targets.to_vec(),
            target_buckets,
            samples: Vec::new(),
            sample_buckets,
            alpha: Vec::new(),
            mu_raw: vec![0.0; targets.len()],
            mu: vec![0.0; targets.len()],
        })
    }

    #[inline]
    fn k_trunc(&self, a: &Vector<D>, b: &Vector<D>) -> Option<f64> {
        let d2 = (a - b).norm_squared();
        (d2 < self.radius2).then(|| self.params.kernel_d2(d2))
    }

    /// Builds the sparse `K + sigma_n^2 I` over the given points, using
    /// `buckets` (filled with exactly those points) for neighbour search.
    fn system(&self, points: &[Vector<D>], buckets: &Buckets<D>) -> SparseSym {
        let noise = self.params.sigma_n * self.params.sigma_n;
        let mut m = SparseSym {
            starts: Vec::with_capacity(points.len() + 1),
            ..Default::default()
        };
        m.starts.push(0);
        for (i, x) in points.iter().enumerate() {
            buckets.for_each_near(x, |j| {
                if let Some(k) = self.k_trunc(x, &points[j]) {
                    m.cols.push(j as u32);
                    m.vals.push(if i == j { k + noise } else { k });
                }
            });
            m.starts.push(m.cols.len());
        }
        m
    }

    fn keep(&self, s: &Sample<D>) -> bool {
        self.sample_buckets.coords(&s.x).is_some()
    }
}

impl<const D: usize> CoverageModel<D> for LocalCoverage<D> {
    fn prior_mean(&self) -> &[f64] {
        &self.mu
    }

    fn gain(&self, candidate: &[Sample<D>]) -> f64 {
        let new: Vec<Sample<D>> = candidate.iter().filter(|s| self.keep(s)).copied().collect();
        if new.is_empty() {
            return 0.0;
        }
        let n_c = new.len();
        // Prior mean at each new sample and the prior samples near them.
        let mut residual = Vec::with_capacity(n_c);
        let mut near_prior: Vec<u32> = Vec::new();
        for s in &new {
            let mut m_p = 0.0;
            self.sample_buckets.for_each_near(&s.x, |p| {
                if let Some(k) = self.k_trunc(&s.x, &self.samples[p].x) {
                    m_p += k * self.alpha[p];
                    near_prior.push(p as u32);
                }
            });
            residual.push(s.y - m_p);
        }
        near_prior.sort_unstable();
        near_prior.dedup();
        // Local unknowns: new samples, then the nearby prior samples.
        let mut points: Vec<Vector<D>> = new.iter().map(|s| s.x).collect();
        points.extend(near_prior.iter().map(|&p| self.samples[p as usize].x));
        residual.resize(points.len(), 0.0);
        let mut local = self.sample_buckets.same_geometry();
        local.fill(points.iter().copied());
        let system = self.system(&points, &local);
        let mut delta = vec![0.0; points.len()];
        conjugate_gradient(&system, &residual, &mut delta, CG_TOLERANCE, CG_MAX_ITER);
        // Change of the posterior mean at the target points near L.
        let mut change = vec![0.0; self.targets.len()];
        let mut touched: Vec<u32> = Vec::new();
        for (l, x) in points.iter().enumerate() {
            let d = delta[l];
            if d == 0.0 {
                continue;
            }
            self.target_buckets.for_each_near(x, |j| {
                if let Some(k) = self.k_trunc(x, &self.targets[j]) {
                    if change[j] == 0.0 {
                        touched.push(j as u32);
                    }
                    change[j] += k * d;
                }
            });
        }
        touched
            .iter()
            .map(|&j| {
                let j = j as usize;
                (clamp01(self.mu_raw[j] + change[j]) - self.mu[j]).max(0.0)
            })
            .sum()
    }

    fn capture(&mut self, samples: &[Sample<D>]) -> Result<(), CoreError> {
        let added: Vec<Sample<D>> = samples.iter().filter(|s| self.keep(s)).copied().collect();
        if added.is_empty() {
            return Ok(());
        }
        self.samples.extend(added);
        self.sample_buckets.fill(self.samples.iter().map(|s| s.x));
        let points: Vec<Vector<D>> = self.samples.iter().map(|s| s.x).collect();
        let system = self.system(&points, &self.sample_buckets);
        let y: Vec<f64> = self.samples.iter().map(|s| s.y).collect();
        // Warm start from the previous weights (new samples start at 0).
        self.alpha.resize(self.samples.len(), 0.0);
        conjugate_gradient(
            &system,
            &y,
            &mut self.alpha,
            CG_TOLERANCE * 0.1,
            CG_MAX_ITER * 4,
        );
        for (j, x) in self.targets.iter().enumerate() {
            let mut m = 0.0;
            self.sample_buckets.for_each_near(x, |s| {
                if let Some(k) = self.k_trunc(x, &points[s]) {
                    m += k * self.alpha[s];
                }
            });
            self.mu_raw[j] = m;
            self.mu[j] = clamp01(m);
        }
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
        let p = GpParams {
            sigma_n: 0.5,
            sigma_l: 1.0,
            sigma_f: 1.0,
            cutoff: 1e-3,
        };
        let s = [
            Sample {
                x: Vector2::new(0.0, 0.0),
                y: 1.0,
            },
            Sample {
                x: Vector2::new(1.0, 0.0),
                y: 0.0,
            },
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
                Sample {
                    x: Vector2::new(x, 0.0),
                    y: if x < 5.0 { 1.0 } else { 0.0 },
                }
            })
            .collect();
        let start = GpParams {
            sigma_l: 0.2,
            sigma_f: 0.2,
            ..GpParams::default()
        };
        let fit = fit_hyperparameters(&samples, start, FitBounds::default()).unwrap();
        assert!(fit.nll_end < fit.nll_start - 1.0, "{fit:?}");
        assert!(fit.params.sigma_l >= 0.2 && fit.params.sigma_l <= 1.0);
        assert!(fit.params.sigma_f >= 0.2 && fit.params.sigma_f <= 1.0);
    }

    #[test]
    fn bad_hyperparameters_are_rejected() {
        let bad = GpParams {
            sigma_l: 0.0,
            ..GpParams::default()
        };
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("gp.sigma_l"));
        assert!(ExactCoverage::<2>::new(&[Vector2::zeros()], bad).is_err());
    }
}
