//! The viewpoint score `G(p) = gamma_d * gamma_s * gain` (eq. 1 / eq. 12).
//!
//! A [`Scorer`] owns the target, the camera, the metric parameters, the
//! known obstacles (as a ray-casting scene) and the coverage belief. It runs
//! either the paper's reference path ([`Method::Reference`]: Algorithm 1
//! over every coordinate and the exact dense GP) or the fast path
//! ([`Method::Fast`]: grid traversal and the local sparse GP). Both compute
//! the same quantities; tests check they agree.
//!
//! Viewing direction: by default a camera looks at the centre of the part of
//! the target still to photograph, the centroid of the target points
//! weighted by `1 - mu_j` ([`Scorer::default_look_at`]). Callers may pass any
//! look-at point (yaw/pitch as decision variables go through the same call).
//!
//! GP inputs: a ray that ends on a target sphere contributes the target
//! coordinate `z` it hit, with `y = 1`; other rays contribute their terminal
//! coordinate `x_s` with `y = 0`. Algorithm 1 sets `x_s` to the sphere's
//! surface point `h_min`, `c_r` in front of the target surface; used as the
//! GP input it would cap the belief of every captured point at about
//! `exp(-c_r^2 / (2 sigma_l^2))` (0.88 for `c_r = 0.2`, `sigma_l = 0.4`), so
//! fully captured parts would still look 12 % unseen. Distances (`l_i1`,
//! `l_i2` of eq. 2) still use `h_min`, exactly as Algorithm 1 returns it.
//!
//! Two checks beyond the paper: a viewpoint whose target hits mostly see the
//! *back* of the target surface (ray and outward normal pointing the same
//! way) is inside the target, and scores 0; and a ray that meets a target
//! point from behind or edge-on (within `c_r` of a thin wall's far side, or
//! of the wall around a corner) captures nothing there: it gives no sample
//! (so `View::samples` may be shorter than `View::hits`). Nor does a ray
//! that passes within `c_r` of a point the picture does not show (beyond the
//! range, or just outside the field of view). The ground-truth judge counts
//! a point only if its face looks at the camera and it is in the picture.

use crate::camera::{Camera, CameraParams};
use crate::error::CoreError;
use crate::gp::{fit_hyperparameters, CoverageModel, ExactCoverage, FitBounds, GpParams, LocalCoverage, Sample};

/// The hyperparameter fit uses at most this many samples.
const MAX_FIT_SAMPLES: usize = 400;
use crate::math::{check_finite, Frame, Vector};
use crate::metric::{discounts, MetricParams};
use crate::occupancy::{cell_key, cells_near, OccupancyQuery};
use crate::raycast::{cast_reference, surface_cells, HitKind, RayHit, SphereGrid, SphereScene};
use crate::target::Target;

/// Which implementation scores candidates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// Algorithm 1 over every coordinate plus the exact dense GP.
    Reference,
    /// Grid ray traversal plus the local sparse GP.
    Fast,
}

/// The score of one viewpoint and its parts.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Score {
    /// `G = gamma_d * gamma_s * gain`.
    pub g: f64,
    /// Perspective distortion factor, eq. (2).
    pub gamma_d: f64,
    /// Scale factor, eq. (3).
    pub gamma_s: f64,
    /// Coverage gain, in target points (see [`crate::gp`]).
    pub gain: f64,
    /// Number of rays that ended on the target.
    pub target_hits: usize,
}

/// A scored view with the ray samples it would contribute if captured.
#[derive(Debug, Clone)]
pub struct View<const D: usize> {
    /// The score.
    pub score: Score,
    /// `(X_s, Y_s)` of every ray.
    pub samples: Vec<Sample<D>>,
    /// Every ray's end.
    pub hits: Vec<RayHit<D>>,
}

/// Scores viewpoints of one target.
pub struct Scorer<const D: usize> {
    method: Method,
    target: Target<D>,
    camera: Camera<D>,
    camera_params: CameraParams,
    metric: MetricParams,
    grid: SphereGrid<D>,
    coverage: Box<dyn CoverageModel<D>>,
    /// Refit `sigma_l`, `sigma_f` by NLL after every capture, inside these bounds.
    fit: Option<FitBounds>,
    /// The weight of each target point's part of a score's gain; `None`:
    /// all 1.
    weights: Option<Vec<f64>>,
    /// The map cells the target's own surface occupies, at the resolution
    /// given (see [`Scorer::set_obstacles`]): fixed for a target, and
    /// tens of thousands of cell visits to find again on every change of
    /// a robot's map.
    target_cells: Option<(f64, crate::bayes::KeySet<[i64; D]>)>,
    /// The obstacle cells (and their side) the grid was last built from
    /// by [`Scorer::set_occupied_cells`]: a change of a map's occupied
    /// cells on the target's own surface leaves them as they were, and
    /// the grid need not be built again.
    grid_cells: Option<(f64, Vec<Vector<D>>)>,
}

impl<const D: usize> std::fmt::Debug for Scorer<D> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Scorer")
            .field("method", &self.method)
            .field("target_points", &self.target.len())
            .field("rays", &self.camera.n_rays())
            .field("obstacle_spheres", &(self.grid.scene().centers.len() - self.grid.scene().n_target))
            .finish()
    }
}

impl<const D: usize> Scorer<D> {
    /// Builds a scorer with no obstacles known and nothing captured.
    pub fn new(
        target: Target<D>,
        camera: &CameraParams,
        metric: MetricParams,
        gp: GpParams,
        method: Method,
    ) -> Result<Self, CoreError> {
        let camera_params = camera.clone();
        let camera = Camera::<D>::new(camera)?;
        metric.validate()?;
        gp.validate()?;
        if target.is_empty() {
            return Err(CoreError::invalid("target", "the target has no points"));
        }
        let coverage = Self::empty_coverage(method, &target, gp)?;
        let grid = Self::build_grid(method, &target, &camera, &[], None);
        Ok(Scorer {
            method,
            target,
            camera,
            camera_params,
            metric,
            grid,
            coverage,
            fit: None,
            weights: None,
            target_cells: None,
            grid_cells: None,
        })
    }

    /// Weighs each target point's part of the gain of every score from
    /// now on (`None`: every weight 1, the paper's gain). A robot given a
    /// region in a fleet counts what a view adds elsewhere for less.
    pub fn weigh_gain(&mut self, weights: Option<Vec<f64>>) -> Result<(), CoreError> {
        if let Some(w) = &weights {
            if w.len() != self.target.len() {
                return Err(CoreError::invalid(
                    "gain.weights",
                    format!("{} weights for {} target points", w.len(), self.target.len()),
                ));
            }
            if let Some(bad) = w.iter().find(|x| !(x.is_finite() && **x >= 0.0)) {
                return Err(CoreError::invalid("gain.weights", format!("{bad} is not a finite weight >= 0")));
            }
        }
        self.weights = weights;
        Ok(())
    }

    /// The ray-casting scene. The fast path casts against the shell of
    /// solid obstacles only when they are cells of a lattice of edge
    /// `lattice` ([`surface_cells`]: the same first hit from any viewpoint
    /// outside the obstacles); the reference casts against every cell.
    fn build_grid(
        method: Method,
        target: &Target<D>,
        camera: &Camera<D>,
        obstacles: &[Vector<D>],
        lattice: Option<f64>,
    ) -> SphereGrid<D> {
        let shell;
        let obstacles = match (method, lattice) {
            (Method::Fast, Some(res)) => {
                shell = surface_cells(obstacles, res, camera.obstacle_radius);
                &shell[..]
            }
            _ => obstacles,
        };
        let scene = SphereScene::new(&target.points, obstacles, camera.capture_radius, camera.obstacle_radius);
        // The cell size by measurement (BENCHMARKS.md, "Ray casting with
        // jumps"): a target surface in 3D crowds a cell with spheres as its
        // area, so cells of the target's resolution (the traversal crosses
        // empty ones in jumps); a target outline in 2D crowds it only as its
        // length, and cells twice the larger radius cost less there.
        let r_max = camera.capture_radius.max(camera.obstacle_radius);
        let cell = if D == 3 { target.resolution.max(r_max) } else { target.resolution.max(2.0 * r_max) };
        SphereGrid::new(scene, cell)
    }

    /// Replaces the known obstacles with the occupied cells of `map`
    /// (callers that poll a changing map compare its `version()` first).
    ///
    /// A robot's depth sensor sees the target too, so its map marks the
    /// target's own surface occupied. Those cells are the target, not
    /// obstacles in front of it: an occupied cell whose centre lies within
    /// half a cell diagonal plus half a cell of a target point is left out
    /// (so an obstacle closer than that to the target is not modelled).
    pub fn set_obstacles(&mut self, map: &impl OccupancyQuery<D>) {
        let _ = self.set_occupied_cells(&map.occupied_centers(), map.resolution());
    }

    /// As [`Scorer::set_obstacles`], from the centres of a map's occupied
    /// cells of side `res` (for a caller that also needs those centres).
    /// Returns whether the obstacles changed (`false`: every score is as
    /// it was).
    pub fn set_occupied_cells(&mut self, centres: &[Vector<D>], res: f64) -> bool {
        let target_cells = match &self.target_cells {
            Some((r, cells)) if *r == res => cells,
            _ => {
                let reach = res * (0.5 * (D as f64).sqrt() + 0.5);
                &self.target_cells.insert((res, cells_near(&self.target.points, res, reach))).1
            }
        };
        let obstacles: Vec<Vector<D>> =
            centres.iter().filter(|c| !target_cells.contains(&cell_key(c, res))).copied().collect();
        if self.grid_cells.as_ref().is_some_and(|(r, cells)| *r == res && *cells == obstacles) {
            return false;
        }
        self.grid = Self::build_grid(self.method, &self.target, &self.camera, &obstacles, Some(res));
        self.grid_cells = Some((res, obstacles));
        true
    }

    /// Replaces the known obstacles with explicit cell centres.
    pub fn set_obstacle_points(&mut self, obstacles: &[Vector<D>]) {
        self.grid = Self::build_grid(self.method, &self.target, &self.camera, obstacles, None);
        self.grid_cells = None;
    }

    /// The implementation in use.
    pub fn method(&self) -> Method {
        self.method
    }

    /// The target.
    pub fn target(&self) -> &Target<D> {
        &self.target
    }

    /// The camera.
    pub fn camera(&self) -> &Camera<D> {
        &self.camera
    }

    /// The coverage belief.
    pub fn coverage(&self) -> &dyn CoverageModel<D> {
        self.coverage.as_ref()
    }

    /// The centroid of the still-uncovered target, weighted by `1 - mu_j`.
    pub fn default_look_at(&self) -> Vector<D> {
        let w: Vec<f64> = self.coverage.prior_mean().iter().map(|m| 1.0 - m).collect();
        self.target.weighted_centroid(&w).unwrap_or_else(|| self.target.centroid())
    }

    /// `G` of the viewpoint at `position` looking at `look_at`.
    pub fn score(&self, position: &Vector<D>, look_at: &Vector<D>) -> Result<Score, CoreError> {
        Ok(self.view(position, look_at)?.score)
    }

    /// Scores a viewpoint and returns its samples.
    pub fn view(&self, position: &Vector<D>, look_at: &Vector<D>) -> Result<View<D>, CoreError> {
        self.view_with(&self.camera, position, look_at)
    }

    /// Scores a viewpoint with a ray pattern `factor` times denser per
    /// image axis. A photo records everything its image shows, so the
    /// samples a robot adds to its belief after a capture may be denser than
    /// the sparse pattern it scores candidates with.
    pub fn dense_view(&self, position: &Vector<D>, look_at: &Vector<D>, factor: usize) -> Result<View<D>, CoreError> {
        if factor <= 1 {
            return self.view(position, look_at);
        }
        let mut params = self.camera_params.clone();
        for r in &mut params.rays {
            *r = ((*r - 1) * factor + 1).min(4096);
        }
        self.view_with(&Camera::<D>::new(&params)?, position, look_at)
    }

    fn view_with(&self, camera: &Camera<D>, position: &Vector<D>, look_at: &Vector<D>) -> Result<View<D>, CoreError> {
        check_finite("viewpoint.position", position)?;
        check_finite("viewpoint.look_at", look_at)?;
        let frame = Frame::looking_along(&(look_at - position))
            .ok_or_else(|| CoreError::invalid("viewpoint.look_at", "coincides with the position"))?;
        let mut dirs = Vec::with_capacity(camera.n_rays());
        camera.ray_directions(&frame, &mut dirs);
        let mut hits = Vec::with_capacity(dirs.len());
        match self.method {
            Method::Reference => cast_reference(self.grid.scene(), position, &dirs, camera.range, &mut hits),
            Method::Fast => self.grid.cast(position, &dirs, camera.range, &mut hits),
        }
        let mut target_hits = 0;
        let mut back_facing = 0;
        let mut samples: Vec<Sample<D>> = Vec::with_capacity(hits.len());
        samples.extend(hits.iter().zip(&dirs).filter_map(|(h, u)| {
            if let HitKind::Target(i) = h.kind {
                target_hits += 1;
                if self.target.normals[i as usize].dot(u) >= 0.0 {
                    // The ray meets the point's sphere from behind or
                    // edge-on (a thin wall's far side, or the wall
                    // around a corner within `c_r`): no photo shows a
                    // surface from behind, so it is no capture.
                    back_facing += 1;
                    return None;
                }
                if !camera.shows(&frame, &(self.target.points[i as usize] - position)) {
                    // Within `c_r` of a point just beyond the range or
                    // the frame's edge: the photo does not show it.
                    return None;
                }
                // The GP input of a target hit is the target coordinate
                // the ray captured (see the module docs).
                Some(Sample { x: self.target.points[i as usize], y: 1.0, site: Some(i) })
            } else {
                Some(Sample { x: h.point, y: 0.0, site: None })
            }
        }));
        if target_hits == 0 || 2 * back_facing > target_hits {
            return Ok(View { score: Score { target_hits, ..Score::default() }, samples, hits });
        }
        let d = discounts(&self.metric, &camera.fov, &camera.angles, &hits);
        let gain = self.coverage.gain_over(&samples, self.weights.as_deref());
        let score =
            Score { g: d.gamma_d * d.gamma_s * gain, gamma_d: d.gamma_d, gamma_s: d.gamma_s, gain, target_hits };
        Ok(View { score, samples, hits })
    }

    fn empty_coverage(
        method: Method,
        target: &Target<D>,
        gp: GpParams,
    ) -> Result<Box<dyn CoverageModel<D>>, CoreError> {
        Ok(match method {
            Method::Reference => Box::new(ExactCoverage::new(&target.points, &target.normals, gp)?),
            Method::Fast => Box::new(LocalCoverage::new(&target.points, &target.normals, gp)?),
        })
    }

    /// Refit `sigma_l` and `sigma_f` by minimising the negative
    /// log-likelihood of the captured samples after every capture (the
    /// paper's tuning), inside `bounds`; `None` keeps them fixed.
    pub fn set_hyperparameter_fit(&mut self, bounds: Option<FitBounds>) {
        self.fit = bounds;
    }

    /// Records a photo's samples in the coverage belief (and refits the
    /// hyperparameters if asked to).
    pub fn capture(&mut self, samples: &[Sample<D>]) -> Result<(), CoreError> {
        let Some(bounds) = self.fit else {
            return self.coverage.capture(samples);
        };
        let mut all = self.coverage.samples().to_vec();
        all.extend_from_slice(samples);
        // The fit is a dense O(n^3) solve per step: fit on an even subsample
        // of at most MAX_FIT_SAMPLES of the samples near the target.
        let (lo, hi) = self.target.bounds();
        let margin = Vector::<D>::repeat(3.0 * bounds.sigma_l[1]);
        let near: Vec<Sample<D>> = all
            .iter()
            .filter(|s| (0..D).all(|a| s.x[a] >= lo[a] - margin[a] && s.x[a] <= hi[a] + margin[a]))
            .copied()
            .collect();
        let stride = near.len().div_ceil(MAX_FIT_SAMPLES).max(1);
        let subset: Vec<Sample<D>> = near.iter().step_by(stride).copied().collect();
        let params = if subset.is_empty() {
            self.coverage.params()
        } else {
            fit_hyperparameters(&subset, self.coverage.params(), bounds)?.params
        };
        let mut coverage = Self::empty_coverage(self.method, &self.target, params)?;
        coverage.capture(&all)?;
        self.coverage = coverage;
        Ok(())
    }
}
