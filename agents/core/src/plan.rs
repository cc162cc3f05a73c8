//! Path planning on the occupancy map: hybrid A* for a heading-constrained
//! vehicle in 2D, RRT* for a holonomic flyer in 3D (Sec. IV-D and V).
//!
//! Both check the map with a safety margin: a configuration is in collision
//! if a cell within `margin` of it is believed occupied, or (when
//! `unknown_is_free` is false) unknown, or if the caller's `blocked`
//! predicate says so (the known target, which the map may not have seen
//! yet). Planners are deterministic for a given seed.

use std::cell::{Cell as StdCell, OnceCell};
use std::cmp::Ordering;
use std::collections::BinaryHeap;

use nalgebra::{Vector2, Vector3};
use serde::Deserialize;

use crate::bayes::KeyMap;
use crate::error::CoreError;
use crate::math::{floor_i64, for_each_offset, Vector};
use crate::occupancy::{cell_key, CellState, OccupancyQuery};
use crate::rng::Rng;

/// Why no path was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// The start is in collision.
    #[error("the start {0:?} is in collision")]
    StartBlocked(Vec<f64>),
    /// The goal is in collision.
    #[error("the goal {0:?} is in collision")]
    GoalBlocked(Vec<f64>),
    /// The search ran out of budget without reaching the goal.
    #[error("no path found within {0} expansions")]
    Exhausted(usize),
    /// No way through the map's free cells leads from the start to the
    /// goal (hybrid A*'s grid distance found none).
    #[error("the goal cannot be reached: the map blocks every way to it")]
    Unreachable,
}

/// Collision checking shared by both planners.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CollisionParams {
    /// Clearance kept from occupied cells, metres.
    pub margin: f64,
    /// Plan through never-observed space (replanning when it turns out occupied).
    pub unknown_is_free: bool,
}

impl Default for CollisionParams {
    fn default() -> Self {
        CollisionParams { margin: 0.5, unknown_is_free: true }
    }
}

/// A collision checker over a map and an extra predicate.
///
/// The map part of [`Collision::free`] depends only on the map cell holding
/// the point (the cells checked are that cell's neighbours within the
/// margin), so it is answered once per cell and remembered: a planner's
/// search asks about the same cell many times (hybrid A*'s headings and arc
/// samples, RRT*'s edges). The map is borrowed for the checker's life, so
/// what it remembers cannot go stale.
pub struct Collision<'a, const D: usize, M: OccupancyQuery<D>> {
    map: &'a M,
    params: CollisionParams,
    blocked: &'a dyn Fn(&Vector<D>) -> bool,
    lo: Vector<D>,
    hi: Vector<D>,
    /// The cells, relative to the one holding a point, that
    /// [`Collision::free`] checks: those whose offset lies within the margin
    /// plus half a cell.
    offsets: Vec<[i64; D]>,
    /// The cell of `lo`, and how many cells the box spans per axis.
    key_lo: [i64; D],
    dims: [usize; D],
    /// How many cells the box spans, if few enough to remember.
    memo_cells: Option<usize>,
    /// Per cell of the box, once asked: 1 if its neighbourhood is clear,
    /// 2 if not (0: not asked yet). Allocated at the first question.
    memo: OnceCell<Vec<StdCell<u8>>>,
}

/// The most cells a [`Collision`]'s box may span for it to remember its
/// answers (16 MiB); a larger box asks the map every time.
const MEMO_CELLS: usize = 1 << 24;

impl<const D: usize, M: OccupancyQuery<D>> std::fmt::Debug for Collision<'_, D, M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Collision").field("params", &self.params).finish()
    }
}

impl<'a, const D: usize, M: OccupancyQuery<D>> Collision<'a, D, M> {
    /// A checker inside the box `[lo, hi]`.
    pub fn new(
        map: &'a M,
        params: CollisionParams,
        blocked: &'a dyn Fn(&Vector<D>) -> bool,
        lo: Vector<D>,
        hi: Vector<D>,
    ) -> Self {
        let res = map.resolution();
        let n = (params.margin / res).ceil() as i64;
        let mut offsets = Vec::new();
        for_each_offset::<D>(n, |offset| {
            let d2: f64 = (0..D).map(|a| (offset[a] as f64 * res).powi(2)).sum();
            if d2 <= (params.margin + 0.5 * res).powi(2) {
                offsets.push(offset);
            }
            true
        });
        let key_lo = cell_key(&lo, res);
        let key_hi = cell_key(&hi, res);
        let dims = std::array::from_fn(|a| (key_hi[a] - key_lo[a] + 1).max(0) as usize);
        let memo_cells = dims.iter().try_fold(1usize, |n, &d| n.checked_mul(d)).filter(|&n| n <= MEMO_CELLS);
        Collision { map, params, blocked, lo, hi, offsets, key_lo, dims, memo_cells, memo: OnceCell::new() }
    }

    /// Whether the robot may stand at `p`.
    pub fn free(&self, p: &Vector<D>) -> bool {
        if (0..D).any(|a| p[a] < self.lo[a] || p[a] > self.hi[a]) || (self.blocked)(p) {
            return false;
        }
        self.map_clear(&cell_key(p, self.map.resolution()))
    }

    /// Whether the robot may stand at the centre of cell `key`, but for the
    /// box (a cell the box cuts counts).
    fn cell_free(&self, key: &[i64; D]) -> bool {
        let res = self.map.resolution();
        let centre = Vector::<D>::from_fn(|a, _| (key[a] as f64 + 0.5) * res);
        !(self.blocked)(&centre) && self.map_clear(key)
    }

    /// The map part of [`Collision::free`] for the points of cell `key`,
    /// remembered.
    fn map_clear(&self, key: &[i64; D]) -> bool {
        let key = *key;
        let Some(memo) = self.memo() else {
            return self.cell_clear(&key);
        };
        let mut flat = 0;
        for a in (0..D).rev() {
            // A key outside the box's cells (of a point that is not a
            // number) is answered without memory.
            let i = key[a] - self.key_lo[a];
            if !(0..self.dims[a] as i64).contains(&i) {
                return self.cell_clear(&key);
            }
            flat = flat * self.dims[a] + i as usize;
        }
        match memo[flat].get() {
            1 => true,
            2 => false,
            _ => {
                let clear = self.cell_clear(&key);
                memo[flat].set(if clear { 1 } else { 2 });
                clear
            }
        }
    }

    fn memo(&self) -> Option<&[StdCell<u8>]> {
        let cells = self.memo_cells?;
        Some(self.memo.get_or_init(|| vec![StdCell::new(0); cells]))
    }

    /// Whether every cell within the margin of cell `key` is clear.
    fn cell_clear(&self, key: &[i64; D]) -> bool {
        let res = self.map.resolution();
        let unknown_is_free = self.params.unknown_is_free;
        let centre = |o: &[i64; D]| Vector::<D>::from_fn(|a, _| ((key[a] + o[a]) as f64 + 0.5) * res);
        self.map.all_cells(self.offsets.iter().map(centre), |state| match state {
            CellState::Occupied => false,
            CellState::Unknown => unknown_is_free,
            CellState::Free => true,
        })
    }

    /// What every planner checks first: both ends free (else the error),
    /// then the straight segment (`Some` if it is free).
    pub fn direct(&self, start: &Vector<D>, goal: &Vector<D>) -> Result<Option<Vec<Vector<D>>>, PlanError> {
        if !self.free(start) {
            return Err(PlanError::StartBlocked(start.iter().copied().collect()));
        }
        if !self.free(goal) {
            return Err(PlanError::GoalBlocked(goal.iter().copied().collect()));
        }
        Ok(self.segment_free(start, goal).then(|| vec![*start, *goal]))
    }

    /// Whether the straight segment `a -> b` is free (sampled at half cells).
    pub fn segment_free(&self, a: &Vector<D>, b: &Vector<D>) -> bool {
        let step = 0.5 * self.map.resolution();
        let n = ((b - a).norm() / step).ceil().max(1.0) as usize;
        (0..=n).all(|i| self.free(&(a + (b - a) * (i as f64 / n as f64))))
    }
}

/// Hybrid A* parameters (2D, heading-constrained vehicle).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HybridAStarParams {
    /// Arc length of one motion primitive, metres.
    pub step: f64,
    /// Minimum turning radius, metres.
    pub turning_radius: f64,
    /// Heading cells of the search lattice.
    pub heading_bins: usize,
    /// Position cell of the search lattice, metres.
    pub cell: f64,
    /// Distance from the goal that counts as arrived.
    pub goal_tolerance: f64,
    /// Search budget.
    pub max_expansions: usize,
    /// Cost factor of driving in reverse (as in Dolgov et al.'s hybrid A*);
    /// 0 disables reverse motion.
    pub reverse_cost: f64,
    /// The weight of the grid distance in the heuristic: the shortest way
    /// around what the map blocks, on the map's cells (Dolgov et al.'s
    /// "holonomic with obstacles" heuristic), where it exceeds the straight
    /// line. 0: the straight line alone (before session 25's default of 1:
    /// far goals behind a building used up the budget). Up to
    /// [`GRID_LOWER_BOUND`] the heuristic stays about a lower bound of the
    /// path's length (an octile grid distance exceeds the straight line by
    /// at most 8.24 %), so the plans are as short, found with fewer
    /// expansions; 1 is Dolgov et al.'s, faster still, with plans up to a
    /// few percent longer.
    pub grid_heuristic: f64,
}

/// The largest [`HybridAStarParams::grid_heuristic`] weight that keeps the
/// heuristic about a lower bound: `1 / 1.0824`, the octile distance's
/// largest excess over the straight line.
pub const GRID_LOWER_BOUND: f64 = 0.9239;

impl Default for HybridAStarParams {
    fn default() -> Self {
        HybridAStarParams {
            step: 1.0,
            turning_radius: 3.0,
            heading_bins: 48,
            cell: 0.5,
            goal_tolerance: 1.0,
            max_expansions: 200_000,
            reverse_cost: 2.0,
            grid_heuristic: 1.0,
        }
    }
}

impl HybridAStarParams {
    /// Checks every parameter is positive.
    pub fn validate(&self) -> Result<(), CoreError> {
        for (name, v) in [
            ("planner.step", self.step),
            ("planner.turning_radius", self.turning_radius),
            ("planner.cell", self.cell),
            ("planner.goal_tolerance", self.goal_tolerance),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(CoreError::invalid(name, format!("{v} is not positive")));
            }
        }
        if !(self.grid_heuristic.is_finite() && (0.0..=1.0).contains(&self.grid_heuristic)) {
            return Err(CoreError::invalid(
                "planner.grid_heuristic",
                format!("{} is not a weight from 0 to 1", self.grid_heuristic),
            ));
        }
        if !(self.reverse_cost.is_finite() && self.reverse_cost >= 0.0) {
            return Err(CoreError::invalid("planner.reverse_cost", format!("{} is negative", self.reverse_cost)));
        }
        if self.heading_bins < 4 || self.max_expansions == 0 {
            return Err(CoreError::invalid("planner.heading_bins", "need at least 4 heading bins and a budget"));
        }
        Ok(())
    }
}

/// A pose of the 2D vehicle: position and heading (radians).
pub type Pose2 = (Vector2<f64>, f64);

/// An open-list entry of the A* searches (hybrid A* here, Lazy Theta* in
/// [`crate::shortest`]): a min-heap on `f`, ties by `id`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Open {
    pub(crate) f: f64,
    pub(crate) id: usize,
}

impl PartialEq for Open {
    fn eq(&self, o: &Self) -> bool {
        self.f == o.f && self.id == o.id
    }
}
impl Eq for Open {}
impl PartialOrd for Open {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Open {
    fn cmp(&self, o: &Self) -> Ordering {
        // Min-heap on f, then on id for determinism.
        o.f.total_cmp(&self.f).then(o.id.cmp(&self.id))
    }
}

/// The shortest distance, over the map's cells, from a cell to the goal's
/// cell around the cells the checker rejects: hybrid A*'s "holonomic with obstacles" heuristic (Dolgov et
/// al., 2008). It is computed on demand, by an A* search backwards from
/// the goal's cell towards the start's that resumes whenever a cell not yet
/// settled is asked for (Reverse Resumable A*, Silver 2005): a plan asks
/// only for the cells near its way, not for the whole map. Moves go to the
/// 8 neighbours (corners may be cut: a lower bound on what the vehicle
/// needs), of length one cell or a diagonal, into cells
/// [`Collision::cell_free`] clears.
struct GridDistance<'c, 'a, M: OccupancyQuery<2>> {
    check: &'c Collision<'a, 2, M>,
    res: f64,
    /// The start's cell, where the backward search heads.
    start: [i64; 2],
    /// Per cell of the checker's box: the distance found so far.
    dist: Vec<f64>,
    /// Whether that distance is final.
    settled: Vec<bool>,
    open: BinaryHeap<Open>,
}

impl<'c, 'a, M: OccupancyQuery<2>> GridDistance<'c, 'a, M> {
    /// `None` if the checker's box is too large to hold a distance a cell.
    fn new(check: &'c Collision<'a, 2, M>, start: &Vector2<f64>, goal: &Vector2<f64>) -> Option<Self> {
        let cells = check.memo_cells?;
        let res = check.map.resolution();
        let mut grid = GridDistance {
            check,
            res,
            start: cell_key(start, res),
            dist: vec![f64::INFINITY; cells],
            settled: vec![false; cells],
            open: BinaryHeap::new(),
        };
        let g = cell_key(goal, res);
        let id = grid.flat(&g)?;
        grid.dist[id] = 0.0;
        grid.open.push(Open { f: grid.to_start(&g), id });
        Some(grid)
    }

    fn flat(&self, key: &[i64; 2]) -> Option<usize> {
        let (i, j) = (key[0] - self.check.key_lo[0], key[1] - self.check.key_lo[1]);
        let (w, h) = (self.check.dims[0] as i64, self.check.dims[1] as i64);
        ((0..w).contains(&i) && (0..h).contains(&j)).then(|| (j * w + i) as usize)
    }

    fn key(&self, flat: usize) -> [i64; 2] {
        let w = self.check.dims[0];
        [(flat % w) as i64 + self.check.key_lo[0], (flat / w) as i64 + self.check.key_lo[1]]
    }

    /// The octile distance to the start's cell: the backward search's
    /// heuristic (consistent, so a cell is settled when it is popped).
    fn to_start(&self, key: &[i64; 2]) -> f64 {
        let (dx, dy) = ((key[0] - self.start[0]).abs() as f64, (key[1] - self.start[1]).abs() as f64);
        self.res * (dx.max(dy) + (std::f64::consts::SQRT_2 - 1.0) * dx.min(dy))
    }

    /// The grid distance from `p`'s cell to the goal's; infinite if the
    /// map's free cells do not connect them.
    fn at(&mut self, p: &Vector2<f64>) -> f64 {
        let Some(want) = self.flat(&cell_key(p, self.res)) else { return 0.0 };
        while !self.settled[want] {
            let Some(Open { id, .. }) = self.open.pop() else { break };
            if self.settled[id] {
                continue;
            }
            self.settled[id] = true;
            let key = self.key(id);
            for (dx, dy) in [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)] {
                let next = [key[0] + dx, key[1] + dy];
                let Some(n) = self.flat(&next) else { continue };
                let step = if dx != 0 && dy != 0 { std::f64::consts::SQRT_2 } else { 1.0 };
                let d = self.dist[id] + step * self.res;
                if self.settled[n] || d >= self.dist[n] {
                    continue;
                }
                if !self.check.cell_free(&next) {
                    continue;
                }
                self.dist[n] = d;
                self.open.push(Open { f: d + self.to_start(&next), id: n });
            }
        }
        if self.settled[want] {
            self.dist[want]
        } else {
            f64::INFINITY
        }
    }
}

/// Hybrid A* from `start` to within `goal_tolerance` of `goal`: forward
/// (and, unless `reverse_cost` is 0, reverse) arcs of curvature `-1/R, 0,
/// +1/R`, a lattice over position and heading for duplicate detection.
/// The heuristic is the straight-line distance to the goal, or with a
/// `grid_heuristic` weight the larger of that and the weighted
/// [`GridDistance`] less a cell and a half (for where in its cell a pose
/// lies). A pose whose cell
/// the grid search cannot connect to the goal's is not searched from: the
/// arcs' samples lie at most half a cell apart, so a vehicle's way passes
/// through neighbouring cells the checker clears (exact for a checker
/// whose `blocked` predicate is a function of the map's cell, as the
/// agent's keep-out is). Returns the poses along the path, start first.
pub fn hybrid_astar<M: OccupancyQuery<2>>(
    check: &Collision<'_, 2, M>,
    params: &HybridAStarParams,
    start: Pose2,
    goal: Vector2<f64>,
) -> Result<Vec<Pose2>, PlanError> {
    if !check.free(&start.0) {
        return Err(PlanError::StartBlocked(vec![start.0.x, start.0.y]));
    }
    if !check.free(&goal) {
        return Err(PlanError::GoalBlocked(vec![goal.x, goal.y]));
    }
    let bins = params.heading_bins as i64;
    let key = |p: &Pose2| -> (i64, i64, i64) {
        let h = floor_i64(p.1.rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU * bins as f64) % bins;
        (floor_i64(p.0.x / params.cell), floor_i64(p.0.y / params.cell), h)
    };
    let mut nodes: Vec<(Pose2, f64, usize)> = vec![(start, 0.0, usize::MAX)];
    let mut best_g: KeyMap<(i64, i64, i64), f64> = KeyMap::default();
    best_g.insert(key(&start), 0.0);
    let weight = params.grid_heuristic;
    let mut grid = if weight > 0.0 { GridDistance::new(check, &start.0, &goal) } else { None };
    let slack = 1.5 * check.map.resolution();
    let mut heuristic = |p: &Vector2<f64>| {
        let line = (goal - p).norm();
        match grid.as_mut().map(|g| g.at(p)) {
            Some(d) if d.is_infinite() => d,
            Some(d) => line.max(weight * d - slack),
            None => line,
        }
    };
    let h0 = heuristic(&start.0);
    if h0.is_infinite() {
        return Err(PlanError::Unreachable);
    }
    let mut open = BinaryHeap::new();
    open.push(Open { f: h0, id: 0 });
    let curvatures = [-1.0 / params.turning_radius, 0.0, 1.0 / params.turning_radius];
    let samples = ((params.step / (0.5 * check.map.resolution())).ceil() as usize).max(1);
    let mut expansions = 0;
    while let Some(Open { id, .. }) = open.pop() {
        let (pose, g, _) = nodes[id];
        if (pose.0 - goal).norm() <= params.goal_tolerance {
            let mut path = vec![pose];
            let mut cur = nodes[id].2;
            while cur != usize::MAX {
                path.push(nodes[cur].0);
                cur = nodes[cur].2;
            }
            path.reverse();
            return Ok(path);
        }
        if best_g.get(&key(&pose)).is_some_and(|&b| g > b + 1e-9) {
            continue;
        }
        expansions += 1;
        if expansions > params.max_expansions {
            break;
        }
        let directions: &[f64] = if params.reverse_cost > 0.0 { &[1.0, -1.0] } else { &[1.0] };
        // The heading's sine and cosine, shared by every sample of every arc.
        let (sin, cos) = pose.1.sin_cos();
        for (&k, &dir) in curvatures.iter().flat_map(|k| directions.iter().map(move |d| (k, d))) {
            let mut ok = true;
            let mut p = pose;
            for s in 1..=samples {
                let ds = dir * params.step * s as f64 / samples as f64;
                p = arc_from(&pose, sin, cos, k, ds);
                if !check.free(&p.0) {
                    ok = false;
                    break;
                }
            }
            if !ok {
                continue;
            }
            let cost =
                g + params.step * if k == 0.0 { 1.0 } else { 1.05 } * if dir < 0.0 { params.reverse_cost } else { 1.0 };
            let kk = key(&p);
            if best_g.get(&kk).is_some_and(|&b| cost >= b - 1e-9) {
                continue;
            }
            let h = heuristic(&p.0);
            if h.is_infinite() {
                continue;
            }
            best_g.insert(kk, cost);
            nodes.push((p, cost, id));
            open.push(Open { f: cost + h, id: nodes.len() - 1 });
        }
    }
    Err(PlanError::Exhausted(expansions.min(params.max_expansions)))
}

/// The pose after driving arc length `s` with curvature `k` from `p`, given
/// the sine and cosine of `p`'s heading.
#[inline]
fn arc_from(p: &Pose2, sin: f64, cos: f64, k: f64, s: f64) -> Pose2 {
    let (x, th) = (p.0, p.1);
    if k.abs() < 1e-12 {
        (x + Vector2::new(cos, sin) * s, th)
    } else {
        let th2 = th + k * s;
        let (sin2, cos2) = th2.sin_cos();
        (x + Vector2::new(sin2 - sin, cos - cos2) / k, th2)
    }
}

/// RRT* parameters (3D, holonomic).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RrtStarParams {
    /// Longest edge, metres.
    pub max_step: f64,
    /// Iterations (the tree keeps improving the path after reaching the goal).
    pub iterations: usize,
    /// Probability of sampling the goal.
    pub goal_bias: f64,
    /// Rewiring radius scale (`gamma` of RRT*): the radius is
    /// `min(gamma (ln n / n)^(1/3), 2 max_step)`. Asymptotic optimality needs
    /// `gamma > 2 (4/3)^(1/3) (V_free / (4 pi / 3))^(1/3)` (Karaman &
    /// Frazzoli 2011), about 40 for the paper's 30 x 30 x 30 m box; with 12,
    /// 1 in 10 plans kept a detour of 40 % or more (`examples/rrt_study.rs`).
    pub rewire_gamma: f64,
    /// Distance from the goal that counts as arrived.
    pub goal_tolerance: f64,
    /// Once a path is found, sample only where a shorter one can pass: the
    /// ellipsoid with the start and goal as foci (informed RRT*, Gammell
    /// et al., IROS 2014).
    pub informed: bool,
}

impl Default for RrtStarParams {
    fn default() -> Self {
        RrtStarParams {
            max_step: 2.0,
            iterations: 1500,
            goal_bias: 0.1,
            rewire_gamma: 40.0,
            goal_tolerance: 0.5,
            informed: true,
        }
    }
}

impl RrtStarParams {
    /// Checks every length is positive, the budget non-zero and the goal
    /// bias a probability.
    pub fn validate(&self) -> Result<(), CoreError> {
        for (name, v) in [
            ("planner.max_step", self.max_step),
            ("planner.rewire_gamma", self.rewire_gamma),
            ("planner.goal_tolerance", self.goal_tolerance),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(CoreError::invalid(name, format!("{v} is not positive")));
            }
        }
        if self.iterations == 0 {
            return Err(CoreError::invalid("planner.iterations", "must be at least 1"));
        }
        if !(0.0..=1.0).contains(&self.goal_bias) {
            return Err(CoreError::invalid("planner.goal_bias", format!("{} is not in [0, 1]", self.goal_bias)));
        }
        Ok(())
    }
}

impl CollisionParams {
    /// Checks the margin is a non-negative length.
    pub fn validate(&self) -> Result<(), CoreError> {
        if !(self.margin.is_finite() && self.margin >= 0.0) {
            return Err(CoreError::invalid(
                "collision.margin",
                format!("{} is not a non-negative length", self.margin),
            ));
        }
        Ok(())
    }
}

/// RRT* from `start` to `goal` in the checker's box; returns the waypoints
/// (start first, goal last), shortcut-smoothed.
pub fn rrt_star<M: OccupancyQuery<3>>(
    check: &Collision<'_, 3, M>,
    params: &RrtStarParams,
    start: Vector3<f64>,
    goal: Vector3<f64>,
    seed: u64,
) -> Result<Vec<Vector3<f64>>, PlanError> {
    rrt_star_until(check, params, start, goal, seed, None)
}

/// [`rrt_star`] with a time budget: with a `deadline`, it grows the tree
/// until then (`params.iterations` and the early stop after a third of them
/// no longer apply) and returns the best path found by then.
pub fn rrt_star_until<M: OccupancyQuery<3>>(
    check: &Collision<'_, 3, M>,
    params: &RrtStarParams,
    start: Vector3<f64>,
    goal: Vector3<f64>,
    seed: u64,
    deadline: Option<std::time::Instant>,
) -> Result<Vec<Vector3<f64>>, PlanError> {
    if let Some(straight) = check.direct(&start, &goal)? {
        return Ok(straight);
    }
    let mut rng = Rng::new(seed);
    let mut pts: Vec<Vector3<f64>> = vec![start];
    let mut parent: Vec<usize> = vec![usize::MAX];
    let mut cost: Vec<f64> = vec![0.0];
    let mut children: Vec<Vec<usize>> = vec![Vec::new()];
    let mut reached: Option<usize> = None;
    let mut at_goal: Vec<usize> = Vec::new();
    let ellipse = Informed::new(&start, &goal);
    let mut it = 0usize;
    loop {
        match deadline {
            Some(d) => {
                if it % 16 == 0 && std::time::Instant::now() >= d {
                    break;
                }
            }
            None => {
                if it >= params.iterations {
                    break;
                }
            }
        }
        it += 1;
        let c_best = reached.map(|r| cost[r] + (goal - pts[r]).norm());
        let sample = if rng.next_f64() < params.goal_bias {
            goal
        } else {
            match c_best.filter(|_| params.informed).and_then(|c| ellipse.sample(c, check, &mut rng)) {
                Some(s) => s,
                None => Vector3::from_fn(|a, _| check.lo[a] + (check.hi[a] - check.lo[a]) * rng.next_f64()),
            }
        };
        let nearest = (0..pts.len())
            .min_by(|&a, &b| (pts[a] - sample).norm_squared().total_cmp(&(pts[b] - sample).norm_squared()));
        let Some(nearest) = nearest else { break };
        let d = sample - pts[nearest];
        let new = if d.norm() > params.max_step { pts[nearest] + d * (params.max_step / d.norm()) } else { sample };
        if !check.segment_free(&pts[nearest], &new) {
            continue;
        }
        let n = pts.len() as f64 + 1.0;
        let radius = (params.rewire_gamma * (n.ln() / n).cbrt()).min(params.max_step * 2.0);
        let near: Vec<usize> = (0..pts.len()).filter(|&i| (pts[i] - new).norm() <= radius).collect();
        let (mut best_parent, mut best_cost) = (nearest, cost[nearest] + (new - pts[nearest]).norm());
        for &i in &near {
            let c = cost[i] + (new - pts[i]).norm();
            if c < best_cost && check.segment_free(&pts[i], &new) {
                best_parent = i;
                best_cost = c;
            }
        }
        pts.push(new);
        parent.push(best_parent);
        cost.push(best_cost);
        children.push(Vec::new());
        let id = pts.len() - 1;
        children[best_parent].push(id);
        for &i in &near {
            let c = best_cost + (pts[i] - new).norm();
            if c < cost[i] && check.segment_free(&new, &pts[i]) {
                let old = parent[i];
                children[old].retain(|&k| k != i);
                children[id].push(i);
                parent[i] = id;
                // The whole subtree below `i` gets cheaper by as much.
                let delta = cost[i] - c;
                let mut stack = vec![i];
                while let Some(k) = stack.pop() {
                    cost[k] -= delta;
                    stack.extend_from_slice(&children[k]);
                }
            }
        }
        if (new - goal).norm() <= params.goal_tolerance {
            at_goal.push(id);
        }
        // Rewiring may have lowered any arrived node's cost.
        reached = at_goal.iter().copied().min_by(|&a, &b| {
            (cost[a] + (goal - pts[a]).norm()).total_cmp(&(cost[b] + (goal - pts[b]).norm())).then(a.cmp(&b))
        });
    }
    let Some(end) = reached else { return Err(PlanError::Exhausted(params.iterations.max(it))) };
    let mut path = vec![goal];
    let mut cur = end;
    while cur != usize::MAX {
        path.push(pts[cur]);
        cur = parent[cur];
    }
    path.reverse();
    let path = crate::shortest::shortcut(check, &path);
    Ok(crate::shortest::tighten(check, &path))
}

/// Uniform samples in the prolate spheroid `{x : |x - s| + |x - g| <= c}`.
struct Informed {
    centre: Vector3<f64>,
    c_min: f64,
    axes: [Vector3<f64>; 3],
}

impl Informed {
    fn new(start: &Vector3<f64>, goal: &Vector3<f64>) -> Self {
        let d = goal - start;
        let c_min = d.norm();
        let e1 = if c_min > 0.0 { d / c_min } else { Vector3::x() };
        let helper = if e1.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        let e2 = e1.cross(&helper).normalize();
        let e3 = e1.cross(&e2);
        Informed { centre: (start + goal) * 0.5, c_min, axes: [e1, e2, e3] }
    }

    /// A sample inside both the spheroid of size `c` and the box, if one
    /// turns up within a few tries.
    fn sample<M: OccupancyQuery<3>>(&self, c: f64, check: &Collision<'_, 3, M>, rng: &mut Rng) -> Option<Vector3<f64>> {
        if c.is_nan() || c <= self.c_min {
            return None;
        }
        let (r1, r2) = (0.5 * c, 0.5 * (c * c - self.c_min * self.c_min).sqrt());
        for _ in 0..32 {
            let b = Vector3::from_fn(|_, _| 2.0 * rng.next_f64() - 1.0);
            if b.norm_squared() > 1.0 {
                continue;
            }
            let x = self.centre + self.axes[0] * (r1 * b.x) + self.axes[1] * (r2 * b.y) + self.axes[2] * (r2 * b.z);
            if (0..3).all(|a| x[a] >= check.lo[a] && x[a] <= check.hi[a]) {
                return Some(x);
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::occupancy::StaticOccupancy;

    fn wall_map_2d() -> StaticOccupancy<2> {
        let mut m = StaticOccupancy::new(Vector2::zeros(), Vector2::new(40.0, 40.0), 0.5).unwrap();
        // A wall across the middle with a gap at the top.
        m.fill_where(|c| (19.0..21.0).contains(&c.x) && c.y < 30.0);
        m
    }

    /// What [`Collision::free`] answered before it remembered cells: every
    /// offset within the margin plus half a cell, added to the point itself.
    fn free_per_point<const D: usize, M: OccupancyQuery<D>>(
        map: &M,
        margin: f64,
        lo: &Vector<D>,
        hi: &Vector<D>,
        p: &Vector<D>,
    ) -> bool {
        let res = map.resolution();
        if (0..D).any(|a| p[a] < lo[a] || p[a] > hi[a]) {
            return false;
        }
        for_each_offset::<D>((margin / res).ceil() as i64, |o| {
            let q = Vector::<D>::from_fn(|a, _| o[a] as f64 * res);
            q.norm_squared() > (margin + 0.5 * res).powi(2) || map.state(&(p + q)) != CellState::Occupied
        })
    }

    #[test]
    fn a_remembered_cell_answers_what_a_check_per_point_does() {
        let mut map = StaticOccupancy::new(Vector2::zeros(), Vector2::new(20.0, 12.0), 0.5).unwrap();
        // Scattered occupied cells, about one in six.
        map.fill_where(|c| ((c.x * 7.3 + c.y * 13.1).sin() * 1e4).fract().abs() < 0.17);
        let none = |_: &Vector2<f64>| false;
        let (lo, hi) = (Vector2::new(1.0, 0.5), Vector2::new(19.0, 11.5));
        let mut rng = Rng::new(3);
        let points: Vec<Vector2<f64>> =
            (0..4000).map(|_| Vector2::new(rng.next_f64() * 20.0, rng.next_f64() * 12.0)).collect();
        let (mut free, mut blocked) = (0, 0);
        for margin in [0.3, 0.5, 1.2] {
            let params = CollisionParams { margin, unknown_is_free: true };
            let check = Collision::new(&map, params, &none, lo, hi);
            // No box too large to remember: the same answers, asked afresh.
            let far = Vector2::repeat(1e5);
            let unremembered = Collision::new(&map, params, &none, -far, far);
            assert!(unremembered.memo_cells.is_none());
            // Twice over: the second pass answers from memory.
            for p in points.iter().chain(&points) {
                let want = free_per_point(&map, margin, &lo, &hi, p);
                assert_eq!(check.free(p), want, "margin {margin} at {p:?}");
                let inside = free_per_point(&map, margin, &-far, &far, p);
                assert_eq!(unremembered.free(p), inside, "margin {margin} at {p:?}");
                if want {
                    free += 1;
                } else {
                    blocked += 1;
                }
            }
        }
        // Both answers were asked for many times.
        assert!(free > 2000 && blocked > 2000, "{free} free, {blocked} blocked");
    }

    #[test]
    fn hybrid_astar_goes_around_a_wall_with_a_margin() {
        let map = wall_map_2d();
        let none = |_: &Vector2<f64>| false;
        let check = Collision::new(&map, CollisionParams::default(), &none, Vector2::zeros(), Vector2::new(40.0, 40.0));
        let params = HybridAStarParams::default();
        let path = hybrid_astar(&check, &params, (Vector2::new(5.0, 5.0), 0.0), Vector2::new(35.0, 5.0)).unwrap();
        assert!((path.last().unwrap().0 - Vector2::new(35.0, 5.0)).norm() <= params.goal_tolerance);
        assert!(path.iter().any(|p| p.0.y > 30.0), "the path must pass the gap");
        for w in path.windows(2) {
            assert!((w[1].0 - w[0].0).norm() <= params.step + 1e-9);
            // Heading changes are bounded by the turning radius.
            assert!((w[1].1 - w[0].1).abs() <= params.step / params.turning_radius + 1e-9);
            assert!(check.segment_free(&w[0].0, &w[1].0));
        }
        for p in &path {
            assert_ne!(map.state(&p.0), CellState::Occupied);
        }
    }

    /// The wall without its gap: the right half cannot be reached.
    fn enclosed_map_2d() -> StaticOccupancy<2> {
        let mut map = wall_map_2d();
        map.fill_where(|c| (19.0..21.0).contains(&c.x));
        map
    }

    #[test]
    fn hybrid_astar_reports_unreachable_and_blocked_goals() {
        let (map, none) = (enclosed_map_2d(), |_: &Vector2<f64>| false);
        let check = Collision::new(&map, CollisionParams::default(), &none, Vector2::zeros(), Vector2::new(40.0, 40.0));
        // By default the grid heuristic knows at once the goal is walled off.
        let params = HybridAStarParams::default();
        let r = hybrid_astar(&check, &params, (Vector2::new(5.0, 5.0), 0.0), Vector2::new(35.0, 5.0));
        assert_eq!(r, Err(PlanError::Unreachable));
        // The straight line alone searches until its budget is spent.
        let line = HybridAStarParams { max_expansions: 20_000, grid_heuristic: 0.0, ..params };
        let r = hybrid_astar(&check, &line, (Vector2::new(5.0, 5.0), 0.0), Vector2::new(35.0, 5.0));
        assert!(matches!(r, Err(PlanError::Exhausted(_))), "{r:?}");
        let r = hybrid_astar(&check, &params, (Vector2::new(5.0, 5.0), 0.0), Vector2::new(20.0, 5.0));
        assert!(matches!(r, Err(PlanError::GoalBlocked(_))));
    }

    fn path_length(path: &[Pose2]) -> f64 {
        path.windows(2).map(|w| (w[1].0 - w[0].0).norm()).sum()
    }

    /// The grid heuristic plans as the straight line's does: the same goals
    /// reached, as short at the lower-bound weight, at most a few percent
    /// longer at Dolgov et al.'s weight, every step free.
    #[test]
    fn the_grid_heuristic_plans_as_short_as_the_straight_line() {
        let mut map = wall_map_2d();
        // A second wall, with its gap at the bottom: a way that zigzags.
        map.fill_where(|c| (29.0..30.0).contains(&c.x) && c.y > 10.0);
        let none = |_: &Vector2<f64>| false;
        let check = Collision::new(&map, CollisionParams::default(), &none, Vector2::zeros(), Vector2::new(40.0, 40.0));
        // The grid's way from (5, 5) to (35, 5) climbs over both walls'
        // ends (x 19-21 up to y 30; x 29-30 from y 10) and comes back
        // down: about 2 x 27 m up and down plus 10 m across, where the
        // straight line is 30 m.
        let mut grid = GridDistance::new(&check, &Vector2::new(5.0, 5.0), &Vector2::new(35.0, 5.0)).unwrap();
        let d = grid.at(&Vector2::new(5.0, 5.0));
        assert!((60.0..75.0).contains(&d), "grid distance {d}");
        let line = HybridAStarParams { grid_heuristic: 0.0, ..HybridAStarParams::default() };
        let pairs = [
            ((Vector2::new(5.0, 5.0), 0.0), Vector2::new(35.0, 5.0)),
            ((Vector2::new(5.0, 35.0), -1.0), Vector2::new(37.0, 30.0)),
            ((Vector2::new(10.0, 20.0), 3.0), Vector2::new(25.0, 25.0)),
            ((Vector2::new(36.0, 36.0), 3.1), Vector2::new(3.0, 3.0)),
        ];
        for (weight, most) in [(GRID_LOWER_BOUND, 1.01), (1.0, 1.05)] {
            let grid = HybridAStarParams { grid_heuristic: weight, ..line };
            for (from, to) in pairs {
                let a = hybrid_astar(&check, &line, from, to).unwrap();
                let b = hybrid_astar(&check, &grid, from, to).unwrap();
                assert!((b.last().unwrap().0 - to).norm() <= grid.goal_tolerance);
                let (la, lb) = (path_length(&a), path_length(&b));
                assert!(lb <= most * la, "weight {weight}, {from:?} -> {to:?}: {lb:.2} m against {la:.2} m");
                assert!(b.windows(2).all(|w| check.segment_free(&w[0].0, &w[1].0)));
            }
        }
    }

    #[test]
    fn the_grid_heuristic_knows_an_unreachable_goal_at_once() {
        let (map, none) = (enclosed_map_2d(), |_: &Vector2<f64>| false);
        let check = Collision::new(&map, CollisionParams::default(), &none, Vector2::zeros(), Vector2::new(40.0, 40.0));
        // A budget of one expansion: the straight line's search cannot
        // tell the goal is unreachable, the grid's needs no expansion.
        let params = HybridAStarParams { max_expansions: 1, grid_heuristic: 0.0, ..HybridAStarParams::default() };
        let from = (Vector2::new(5.0, 5.0), 0.0);
        let r = hybrid_astar(&check, &params, from, Vector2::new(35.0, 5.0));
        assert!(matches!(r, Err(PlanError::Exhausted(_))), "{r:?}");
        let grid = HybridAStarParams { grid_heuristic: GRID_LOWER_BOUND, ..params };
        let r = hybrid_astar(&check, &grid, from, Vector2::new(35.0, 5.0));
        assert_eq!(r, Err(PlanError::Unreachable));
        // On the start's side, the same budget of one is not enough, but
        // the search is not called unreachable.
        let r = hybrid_astar(&check, &grid, from, Vector2::new(15.0, 5.0));
        assert!(matches!(r, Err(PlanError::Exhausted(_))), "{r:?}");
        // And a weight outside 0 to 1 is refused, naming its key.
        let bad = HybridAStarParams { grid_heuristic: 1.5, ..params }.validate().unwrap_err();
        assert!(bad.to_string().contains("planner.grid_heuristic"), "{bad}");
    }

    #[test]
    fn rrt_star_flies_over_or_around_a_wall() {
        let mut map = StaticOccupancy::new(Vector3::zeros(), Vector3::new(30.0, 30.0, 20.0), 0.5).unwrap();
        map.fill_where(|c| (14.0..16.0).contains(&c.y) && c.z < 12.0);
        let none = |_: &Vector3<f64>| false;
        let check =
            Collision::new(&map, CollisionParams::default(), &none, Vector3::zeros(), Vector3::new(30.0, 30.0, 20.0));
        let start = Vector3::new(15.0, 5.0, 3.0);
        let goal = Vector3::new(15.0, 25.0, 3.0);
        let path = rrt_star(&check, &RrtStarParams::default(), start, goal, 9).unwrap();
        assert_eq!(path[0], start);
        assert_eq!(*path.last().unwrap(), goal);
        for w in path.windows(2) {
            assert!(check.segment_free(&w[0], &w[1]), "{w:?}");
        }
        assert_eq!(
            path,
            rrt_star(&check, &RrtStarParams::default(), start, goal, 9).unwrap(),
            "deterministic per seed"
        );
    }
}
