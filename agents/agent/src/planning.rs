//! One robot's mission loop (DESIGN.md, "One robot's loop"): sense, update
//! the map, optimize the viewpoint, plan, move, capture, update coverage,
//! repeat.
//!
//! The [`Agent`] knows the world only through what it is given: its pose and
//! depth frames (invariant 2). It owns its occupancy map, its scorer
//! (coverage belief) and its swarm, and decides each tick whether to move
//! along its path or take the photo. The caller (a simulator, or a robot's
//! runtime) moves the vehicle and feeds frames back.

use bestshot_core::aim::{self, AimVector, AIM_DIMS};
use bestshot_core::baselines;
use bestshot_core::bayes::{BayesMap, Beam};
use bestshot_core::gp::Sample;
use bestshot_core::math::Vector;
use bestshot_core::occupancy::{cell_key, cells_near, CellState, OccupancyQuery};
use bestshot_core::plan::{Collision, PlanError};
use bestshot_core::pso::{Anchor, Swarm};
use bestshot_core::scorer::{Score, Scorer};
use bestshot_core::CoreError;
use bestshot_link::fusion::{CoverageSet, PeerMaps};
use bestshot_link::wire::key3;
use bestshot_mission::MissionParams;

/// Plans a path on the agent's map (hybrid A* in 2D, RRT* in 3D).
pub trait PathPlanner<const D: usize>: Send + Sync {
    /// Waypoints from `start` (heading `heading`, radians, used by
    /// heading-constrained vehicles) to `goal`, start first.
    fn plan(
        &self,
        check: &Collision<'_, D, BayesMap<D>>,
        start: &Vector<D>,
        heading: f64,
        goal: &Vector<D>,
        seed: u64,
    ) -> Result<Vec<Vector<D>>, PlanError>;

    /// Whether the same start, heading, goal and obstacles always give the
    /// same answer, whatever the seed (hybrid A*, not RRT*): a failed plan
    /// is then not searched again until one of them changes.
    fn repeatable(&self) -> bool {
        false
    }
}

/// The state of the strategy that chooses where to take photos
/// ([`crate::strategy::Strategy`] names the choice).
#[derive(Debug, Clone, PartialEq)]
pub enum StrategyState<const D: usize> {
    /// The paper's method: PSO over `G`, a photo only at the best viewpoint.
    Bestshot,
    /// The "traditional approach" of the paper's introduction: fly a
    /// predetermined orbit around the target and photograph at fixed
    /// intervals (waypoints that cannot be reached are skipped).
    Orbit {
        /// Photo positions, in order.
        waypoints: Vec<Vector<D>>,
        /// The next one to visit.
        next: usize,
    },
    /// A sampling-based frontier next-best-view explorer: go where the most
    /// unknown space is in view (discounted by distance) and take a photo
    /// at every step.
    Frontier {
        /// Radius within which unknown cells count as a candidate's gain.
        view_radius: f64,
        /// Only unknown cells within `region` of `centre` count (the
        /// target's surroundings: an inspection explorer, not a whole-world one).
        centre: Vector<D>,
        /// See `centre`.
        region: f64,
    },
}

impl<const D: usize> StrategyState<D> {
    /// The orbit baseline over `waypoints` ([`baselines::orbit_around`]).
    pub fn orbit(waypoints: Vec<Vector<D>>) -> Self {
        StrategyState::Orbit { waypoints, next: 0 }
    }

    /// The name used in reports.
    pub fn name(&self) -> &'static str {
        match self {
            StrategyState::Bestshot => "bestshot",
            StrategyState::Orbit { .. } => "orbit",
            StrategyState::Frontier { .. } => "frontier",
        }
    }
}

/// What the agent wants the vehicle to do this tick.
#[derive(Debug, Clone, PartialEq)]
pub enum Decision<const D: usize> {
    /// Follow these waypoints (the first is the current position).
    Move(Vec<Vector<D>>),
    /// Take the photo here, looking at `look_at`.
    Capture {
        /// Where the camera looks.
        look_at: Vector<D>,
        /// The score the agent predicted for this photo.
        predicted: Score,
    },
    /// Nothing left worth a photo.
    Done(String),
}

/// The frontier explorer's own stop, besides its coverage belief reaching
/// `baseline_stop_coverage`: this many photos in a row that did not raise
/// the belief by [`FRONTIER_PROGRESS`] (it would explore on to the time
/// limit otherwise, photographing what it has).
pub const FRONTIER_PATIENCE: usize = 10;
/// See [`FRONTIER_PATIENCE`]: a fraction of the target.
pub const FRONTIER_PROGRESS: f64 = 0.005;

/// One robot's planning state.
pub struct Agent<const D: usize> {
    params: MissionParams,
    /// What the agent plans on: its own evidence plus its peers'.
    map: BayesMap<D>,
    /// Its own sensor evidence only (what it publishes to the fleet).
    own_map: BayesMap<D>,
    /// The map version of `own_map` already fused into `map`.
    fused_at: u64,
    /// Peers' occupancy evidence.
    peers: PeerMaps,
    /// Peers' photos already in the coverage belief.
    peer_photos: CoverageSet,
    scorer: Scorer<D>,
    planner: Box<dyn PathPlanner<D>>,
    lo: Vector<D>,
    hi: Vector<D>,
    /// The swarm over viewpoints: position and camera orientation
    /// ([`aim`]: offsets from the look-at direction).
    swarm: Option<Swarm<AIM_DIMS>>,
    /// What the swarm's objective discounts travel from (where the robot
    /// was when the swarm was drawn), and at what rate per metre (0: the
    /// paper's `G` alone).
    swarm_origin: (Vector<D>, f64),
    /// The point the swarm's objective looked at, last tick (a change
    /// makes the scores it knows stale).
    swarm_look: Vector<D>,
    /// The occupied cells the scorer was last given (their keys, sorted),
    /// and the cells that changed state then: a particle farther than a
    /// camera range from all of them scores as before.
    occupied_seen: Vec<([i64; D], Vector<D>)>,
    map_changes: Vec<Vector<D>>,
    /// Whether the last change of the occupied cells changed the
    /// scorer's obstacles (a change on the target's own surface does not).
    obstacles_changed: bool,
    seen_map_version: u64,
    /// Counts the changes of the occupied cells.
    occupied_generation: u64,
    /// The last failed plan's inputs (start, heading, goal, occupied
    /// generation) and its error, for a [`PathPlanner::repeatable`] planner.
    last_failure: Option<((Vector<D>, f64, Vector<D>, u64), PlanError)>,
    /// Plans not searched again: the same inputs as the last failure.
    repeated_failures: usize,
    path: Vec<Vector<D>>,
    goal: Option<Vector<D>>,
    plan_failures: usize,
    /// Viewpoints given up on (unreachable), avoided by the swarm.
    rejected: Vec<Vector<D>>,
    seed: u64,
    ticks: u64,
    keep_out: bestshot_core::bayes::KeySet<[i64; D]>,
    keep_out_res: f64,
    replans: usize,
    /// The swarms' candidate evaluations, and of those the ones scored
    /// (the others were known: [`Swarm::score_calls`]).
    swarm_work: (usize, usize),
    strategy: StrategyState<D>,
    /// Mixed into a fresh swarm's seed by the restarts of `decide`.
    restart_salt: u64,
    /// The frontier explorer's viewing direction at its current goal.
    frontier_view: Option<Vector<D>>,
    /// The frontier explorer's best coverage belief after a photo, and the
    /// photos since that did not raise it by [`FRONTIER_PROGRESS`].
    frontier_progress: (f64, usize),
    /// Index of the path waypoint the robot last passed nearest to.
    path_progress: usize,
    /// The assigned region: its id and target point indices.
    focus: Option<(u32, Vec<usize>)>,
    /// Without a region, once no view is worth a photo with the camera on
    /// the centre of everything left: a remnant (a patch of target its
    /// belief holds uncovered) the agent works on, as on a region.
    remnant: Option<Vec<usize>>,
    /// Remnants searched without a view worth a photo since the coverage
    /// belief last changed (each by its first point).
    remnants_tried: Vec<usize>,
    /// Regions this agent finished (nothing in them is worth a photo any more).
    finished: Vec<u32>,
    /// A peer's map or photo has been merged: the agent is one of a fleet.
    fleet: bool,
    /// The scorer weighs the gain (`fleet_outside_weight` below 1, in a
    /// fleet, on a region).
    weighed: bool,
    /// The scorer's weights changed since the swarm last scored.
    reweighed: bool,
    /// Where the robot stood when its swarm was drawn: the points outside
    /// its region within `mission.fleet_outside_reach` of it count fully.
    weigh_from: Option<Vector<D>>,
}

impl<const D: usize> std::fmt::Debug for Agent<D> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Agent").field("goal", &self.goal).field("ticks", &self.ticks).finish()
    }
}

impl<const D: usize> Agent<D> {
    /// An agent with an empty map over the mission box `[lo, hi]`.
    pub fn new(
        params: MissionParams,
        scorer: Scorer<D>,
        planner: Box<dyn PathPlanner<D>>,
        map_resolution: f64,
        lo: Vector<D>,
        hi: Vector<D>,
        seed: u64,
    ) -> Result<Self, CoreError> {
        params.validate()?;
        let map = BayesMap::new(map_resolution, params.map)?;
        let own_map = map.clone();
        // Cells around the known target: the robot keeps out of them even
        // before its sensor has seen the walls.
        let res = map_resolution;
        let keep_out =
            cells_near(&scorer.target().points, res, params.collision.margin + 0.5 * res * (1.0 + (D as f64).sqrt()));
        Ok(Agent {
            params,
            map,
            own_map,
            fused_at: 0,
            peers: PeerMaps::default(),
            peer_photos: CoverageSet::default(),
            scorer,
            planner,
            lo,
            hi,
            swarm: None,
            swarm_origin: (Vector::<D>::zeros(), 0.0),
            swarm_look: Vector::<D>::zeros(),
            occupied_seen: Vec::new(),
            map_changes: Vec::new(),
            obstacles_changed: false,
            seen_map_version: u64::MAX,
            occupied_generation: 0,
            last_failure: None,
            repeated_failures: 0,
            path: Vec::new(),
            goal: None,
            plan_failures: 0,
            rejected: Vec::new(),
            seed,
            ticks: 0,
            keep_out,
            keep_out_res: res,
            replans: 0,
            swarm_work: (0, 0),
            strategy: StrategyState::Bestshot,
            restart_salt: 0,
            frontier_view: None,
            frontier_progress: (0.0, 0),
            path_progress: 0,
            focus: None,
            remnant: None,
            remnants_tried: Vec::new(),
            finished: Vec::new(),
            fleet: false,
            weighed: false,
            reweighed: false,
            weigh_from: None,
        })
    }

    /// Chooses photo positions with `strategy` instead of the paper's PSO.
    pub fn with_strategy(mut self, strategy: StrategyState<D>) -> Self {
        self.strategy = strategy;
        self
    }

    /// The agent's occupancy map.
    pub fn map(&self) -> &BayesMap<D> {
        &self.map
    }

    /// The agent's scorer (target, camera, coverage belief).
    pub fn scorer(&self) -> &Scorer<D> {
        &self.scorer
    }

    /// The current path.
    pub fn path(&self) -> &[Vector<D>] {
        &self.path
    }

    /// How many plans were answered by the last failure's error, not
    /// searched again (the same start, heading, goal and occupied cells).
    pub fn repeated_failures(&self) -> usize {
        self.repeated_failures
    }

    /// How many times the agent planned a path.
    pub fn replans(&self) -> usize {
        self.replans
    }

    /// The swarms' candidate evaluations so far, and how many of them were
    /// scored (a particle that stands where it was scored, or that a map
    /// change did not reach, keeps its score).
    pub fn swarm_work(&self) -> (usize, usize) {
        self.swarm_work
    }

    /// Where the sensor and camera should look: at the part of the target
    /// still to photograph, or for the frontier explorer along its chosen
    /// viewing direction.
    pub fn look_at(&self) -> Vector<D> {
        match (&self.strategy, self.goal, self.frontier_view) {
            (StrategyState::Frontier { .. }, Some(goal), Some(dir)) => goal + dir * 5.0,
            _ => match self.focus_points() {
                // The uncovered part of the assigned region (or remnant).
                Some(points) => {
                    let mu = self.scorer.coverage().prior_mean();
                    let target = &self.scorer.target().points;
                    let (mut sum, mut w) = (Vector::<D>::zeros(), 0.0);
                    for &j in points {
                        sum += target[j] * (1.0 - mu[j]);
                        w += 1.0 - mu[j];
                    }
                    if w > 1e-9 {
                        sum / w
                    } else {
                        self.scorer.default_look_at()
                    }
                }
                None => self.scorer.default_look_at(),
            },
        }
    }

    /// Works on a region (the coordinator's assignment) or, with `None`,
    /// on the whole target. While focused, the camera looks at the
    /// region's uncovered part and the swarm searches the box around the
    /// region that the camera's range reaches. A new region starts a new
    /// search, unless it is a part of the one before. Indices must be in
    /// range.
    pub fn set_focus(&mut self, region: Option<(u32, Vec<u32>)>) -> Result<(), CoreError> {
        let n = self.scorer.target().len();
        let focus = match region {
            None => None,
            Some((id, points)) => {
                if points.is_empty() {
                    return Err(CoreError::invalid("assignment.region", "has no target point"));
                }
                if let Some(&bad) = points.iter().find(|&&i| i as usize >= n) {
                    return Err(CoreError::invalid(
                        "assignment.region",
                        format!("target index {bad} is out of range for {n} points"),
                    ));
                }
                Some((id, points.into_iter().map(|i| i as usize).collect::<Vec<usize>>()))
            }
        };
        let (new, old) = (focus.as_ref().map(|f| f.0), self.focus.as_ref().map(|f| f.0));
        // A part of the region it works on (the coordinator split it for a
        // helper, and this agent keeps the half it is in): the search goes
        // on where it is.
        let narrowed = match (&focus, &self.focus) {
            (Some((_, part)), Some((_, whole))) => {
                let whole: std::collections::HashSet<&usize> = whole.iter().collect();
                part.iter().all(|p| whole.contains(p))
            }
            _ => false,
        };
        if new != old && !narrowed {
            self.search_afresh();
        }
        if focus.is_some() {
            self.remnant = None;
        }
        self.focus = focus;
        self.reweigh();
        Ok(())
    }

    /// In a fleet, a robot on a region weighs what a view adds outside it
    /// by `mission.fleet_outside_weight`: the coordinator split the target
    /// so that robots photograph their own parts, and a view of another's
    /// part at full weight can draw a robot away from its own remnant, to
    /// arrive after the owner has photographed it. Points outside within
    /// `mission.fleet_outside_reach` of where the search started count
    /// fully: a view across the corner there serves two regions at no
    /// detour. Alone, or on the whole target, every point counts alike
    /// (the paper's gain).
    fn reweigh(&mut self) {
        let outside = self.params.fleet_outside_weight;
        let reach = self.params.fleet_outside_reach;
        let weights = match &self.focus {
            Some((_, points)) if self.fleet && outside != 1.0 => {
                let target = &self.scorer.target().points;
                let mut w: Vec<f64> = match self.weigh_from {
                    Some(from) if reach > 0.0 => {
                        target.iter().map(|p| if (p - from).norm() <= reach { 1.0 } else { outside }).collect()
                    }
                    _ => vec![outside; target.len()],
                };
                for &j in points {
                    w[j] = 1.0;
                }
                Some(w)
            }
            _ => None,
        };
        if weights.is_none() && !self.weighed {
            return;
        }
        self.weighed = weights.is_some();
        self.scorer.weigh_gain(weights).expect("one weight per target point, each in [0, 1]");
        self.reweighed = true;
    }

    /// A peer's map or photo was merged: from now on the agent is one of a
    /// fleet (for `fleet_outside_weight`).
    fn joined_fleet(&mut self) {
        if !self.fleet {
            self.fleet = true;
            self.reweigh();
        }
    }

    /// The points the agent works on: its region's, or its remnant's.
    fn focus_points(&self) -> Option<&[usize]> {
        match (&self.focus, &self.remnant) {
            (Some((_, points)), _) | (None, Some(points)) => Some(points),
            (None, None) => None,
        }
    }

    /// The region being worked on.
    pub fn focus(&self) -> Option<u32> {
        self.focus.as_ref().map(|f| f.0)
    }

    /// The points of the region being worked on that the coverage belief
    /// holds uncovered (mean below one half), sorted; empty without one.
    pub fn region_left(&self) -> Vec<u32> {
        let Some((_, points)) = &self.focus else { return Vec::new() };
        let mu = self.scorer.coverage().prior_mean();
        let mut left: Vec<u32> = points.iter().filter(|&&j| mu[j] < 0.5).map(|&j| j as u32).collect();
        left.sort_unstable();
        left
    }

    /// Regions finished so far (grow-only).
    pub fn finished_regions(&self) -> &[u32] {
        &self.finished
    }

    /// Drops the swarm, the goal and the path: the next tick searches anew.
    fn search_afresh(&mut self) {
        self.swarm = None;
        self.goal = None;
        self.path.clear();
    }

    /// The swarm's search box: the mission box, or while focused its part
    /// within 0.8 camera ranges of the region.
    fn search_box(&self) -> (Vector<D>, Vector<D>) {
        let Some(points) = self.focus_points() else { return (self.lo, self.hi) };
        let reach = 0.8 * self.scorer.camera().range;
        let target = &self.scorer.target().points;
        let mut lo = self.hi;
        let mut hi = self.lo;
        for &j in points {
            lo = lo.inf(&(target[j] - Vector::<D>::repeat(reach)));
            hi = hi.sup(&(target[j] + Vector::<D>::repeat(reach)));
        }
        let lo = lo.sup(&self.lo);
        let hi = hi.inf(&self.hi);
        if (0..D).all(|a| hi[a] > lo[a]) {
            (lo, hi)
        } else {
            (self.lo, self.hi)
        }
    }

    /// The smallest `G` worth a photo: the paper's threshold, or the
    /// smaller one while the robot believes less than
    /// `mission.finish_belief` of the target captured, on a region as on
    /// the whole target (a region finished at the paper's threshold leaves
    /// its remnants for a long drive back at the end).
    fn min_score(&self) -> f64 {
        let fraction = if self.believed_coverage() < self.params.finish_belief {
            self.params.finish_min_score_fraction
        } else {
            self.params.min_score_fraction
        };
        fraction * self.scorer.target().len() as f64
    }

    /// The fraction of target points the agent's own coverage belief holds
    /// captured (posterior mean at least 0.5): its photos' and its peers'.
    pub fn believed_coverage(&self) -> f64 {
        let mu = self.scorer.coverage().prior_mean();
        mu.iter().filter(|&&m| m >= 0.5).count() as f64 / mu.len().max(1) as f64
    }

    /// The patches of target the coverage belief holds uncovered (mean
    /// below one half): points within 1.5 target resolutions of each other
    /// on faces that do not face away from each other, linked. Each is its
    /// point indices, ascending; the patches in the order of their first
    /// point.
    pub fn believed_remnants(&self) -> Vec<Vec<usize>> {
        let mu = self.scorer.coverage().prior_mean();
        let target = self.scorer.target();
        let left: Vec<u32> = (0..mu.len()).filter(|&j| mu[j] < 0.5).map(|j| j as u32).collect();
        let facing = |i: usize, j: usize| target.normals[i].dot(&target.normals[j]) >= 0.0;
        let parts = target.connected_parts(&left, 1.5 * target.resolution, facing);
        parts.into_iter().map(|p| p.into_iter().map(|j| j as usize).collect()).collect()
    }

    /// The centre of target points `patch`.
    fn centre(&self, patch: &[usize]) -> Vector<D> {
        let target = &self.scorer.target().points;
        patch.iter().fold(Vector::<D>::zeros(), |s, &j| s + target[j]) / patch.len().max(1) as f64
    }

    /// The next remnant to work on from `position`: the nearest (by its
    /// centre) not yet tried whose uncovered mass (the sum of `1 - mu`) could
    /// reach `min_score`.
    fn next_remnant(&self, position: &Vector<D>, min_score: f64) -> Option<Vec<usize>> {
        let mu = self.scorer.coverage().prior_mean();
        self.believed_remnants()
            .into_iter()
            .filter(|p| !self.remnants_tried.contains(&p[0]))
            .filter(|p| p.iter().map(|&j| 1.0 - mu[j]).sum::<f64>() >= min_score)
            .map(|p| ((self.centre(&p) - position).norm(), p))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, p)| p)
    }

    fn near_target(&self, p: &Vector<D>) -> bool {
        self.keep_out.contains(&cell_key(p, self.keep_out_res))
    }

    /// Integrates a depth frame taken at `origin`.
    pub fn observe(&mut self, origin: &Vector<D>, beams: &[Beam<D>]) -> Result<(), CoreError> {
        self.own_map.insert_frame(origin, beams)?;
        for (key, own) in self.own_map.changes_since(self.fused_at) {
            self.map.set_log_odds(&key, own + self.peers.sum(&key3(&key)))?;
        }
        self.fused_at = self.own_map.map_version();
        Ok(())
    }

    /// The agent's own map (its sensor's evidence, without its peers').
    pub fn own_map(&self) -> &BayesMap<D> {
        &self.own_map
    }

    /// Merges a peer's occupancy delta (idempotent, order-independent: see
    /// [`crate::fusion`]); returns the number of cells whose fused value was
    /// recomputed.
    pub fn merge_peer_map(&mut self, delta: &bestshot_proto::MapDelta) -> Result<usize, CoreError> {
        if delta.dimension as usize != D {
            return Err(CoreError::invalid("map.dimension", format!("{} is not {D}", delta.dimension)));
        }
        if (delta.resolution - self.map.resolution()).abs() > 1e-9 {
            return Err(CoreError::invalid(
                "map.resolution",
                format!("{} differs from this agent's {}", delta.resolution, self.map.resolution()),
            ));
        }
        let changed = self.peers.apply(delta);
        self.joined_fleet();
        for k3 in &changed {
            let key: [i32; D] = std::array::from_fn(|a| k3[a]);
            let own = self.own_map.log_odds(&key).unwrap_or(0.0);
            self.map.set_log_odds(&key, own + self.peers.sum(k3))?;
        }
        Ok(changed.len())
    }

    /// Adds a peer's photo to the coverage belief, once per (source, photo);
    /// returns whether it was new. Sample sites are checked against this
    /// agent's target (the fleet shares one target model).
    pub fn merge_peer_coverage(&mut self, photo: &bestshot_proto::CoverageSamples) -> Result<bool, CoreError> {
        if photo.dimension as usize != D {
            return Err(CoreError::invalid("coverage.dimension", format!("{} is not {D}", photo.dimension)));
        }
        if self.peer_photos.contains(&photo.source, photo.photo) {
            return Ok(false);
        }
        let target = &self.scorer.target().points;
        let samples: Vec<Sample<D>> = photo
            .samples
            .iter()
            .map(|s| {
                let x = Vector::<D>::from_fn(|a, _| s.point[a]);
                // A site is kept only if it names this target's point exactly.
                let site = s.site.filter(|&i| target.get(i as usize).is_some_and(|p| *p == x));
                Sample { x, y: f64::from(s.value), site }
            })
            .collect();
        self.scorer.capture(&samples)?;
        self.peer_photos.insert(photo.clone());
        self.joined_fleet();
        // Coverage changed: search afresh, and every remnant may be worth
        // a photo again (or no longer).
        self.swarm = None;
        self.remnants_tried.clear();
        Ok(true)
    }

    fn particle_feasible(&self, p: &Vector<D>) -> bool {
        if self.near_target(p) || self.rejected.iter().any(|r| (r - p).norm() < 1.0) {
            return false;
        }
        match self.map.state(p) {
            CellState::Occupied => false,
            CellState::Unknown => !self.params.particles_avoid_unknown,
            CellState::Free => true,
        }
    }

    /// One control tick at `position` (heading `heading`): refresh the
    /// scorer if the map changed, advance the swarm, and decide.
    pub fn decide(&mut self, position: &Vector<D>, heading: f64) -> Result<Decision<D>, CoreError> {
        self.ticks += 1;
        let look = self.look_at();
        let map_changed = self.map.version() != self.seen_map_version;
        if map_changed {
            self.seen_map_version = self.map.version();
            let res = self.map.resolution();
            let centres = self.map.occupied_centers();
            self.obstacles_changed = self.scorer.set_occupied_cells(&centres, res);
            let mut now: Vec<([i64; D], Vector<D>)> = centres.into_iter().map(|c| (cell_key(&c, res), c)).collect();
            now.sort_unstable_by_key(|e| e.0);
            self.map_changes = sorted_difference(&self.occupied_seen, &now).map(|e| e.1).collect();
            self.occupied_generation += u64::from(!self.map_changes.is_empty());
            self.occupied_seen = now;
        }
        let (best, bestshot) = match self.next_viewpoint(position, &look, map_changed)? {
            Ok(v) => v,
            Err(decided) => return Ok(decided),
        };
        let (best, yaw, pitch) = aim::split::<D>(&best);
        // The camera's orientation chosen at the viewpoint, kept when the
        // robot takes the photo from within the arrival tolerance of it.
        // (The frontier explorer may just have chosen its view.)
        let look = if bestshot && self.params.aim.search {
            self.params.aim.direction(&best, &look, yaw, pitch).map_or(look, |dir| position + dir)
        } else if bestshot {
            // The gimbal's pitch limits bound the paper's camera too, as
            // the swarm scored it.
            self.params.aim.paper_look(position, &look)
        } else {
            self.look_at()
        };
        // Arrived: at the goal, or at the end of the path to a goal that
        // has not moved away.
        let at_path_end = self.goal.is_some_and(|g| (g - best).norm() <= self.params.replan_distance)
            && self.path.last().is_some_and(|end| (end - position).norm() <= self.params.arrive_tolerance);
        if at_path_end || (best - position).norm() <= self.params.arrive_tolerance {
            let predicted = self.scorer.score(position, &look)?;
            if !bestshot {
                // Baselines photograph at every waypoint or step (the
                // orbit moves on to its next waypoint in `capture`).
                return Ok(Decision::Capture { look_at: look, predicted });
            }
            if predicted.g >= self.min_score() {
                return Ok(Decision::Capture { look_at: look, predicted });
            }
            // Not worth a photo from here after all: look for another view.
            self.rejected.push(best);
            self.search_afresh();
            return Ok(Decision::Move(vec![*position]));
        }
        // Replan if the goal moved, or the path is now blocked.
        // A far viewpoint's drift (the swarm refines it every tick) does not
        // replan the whole path: the threshold grows with the distance left.
        let drift = self.params.replan_distance.max(self.params.replan_fraction * (best - position).norm());
        let goal_moved = self.goal.is_none_or(|g| (g - best).norm() > drift);
        // With unknown cells free, the check answers from the occupied
        // cells alone (and the fixed keep-out and box): a repeatable
        // planner given the last failure's inputs fails the same way.
        let inputs = (*position, heading, best, self.occupied_generation);
        let repeat = self.planner.repeatable() && self.params.collision.unknown_is_free;
        let known = self.last_failure.as_ref().filter(|(last, _)| repeat && *last == inputs).map(|(_, e)| e.clone());
        let planned = {
            let keep_out = |p: &Vector<D>| self.near_target(p);
            let check = Collision::new(&self.map, self.params.collision, &keep_out, self.lo, self.hi);
            let blocked = self.path.windows(2).any(|w| !check.segment_free(&w[0], &w[1]));
            (goal_moved || blocked || self.path.is_empty()).then(|| match known {
                Some(e) => (Err(e), true),
                None => {
                    (self.planner.plan(&check, position, heading, &best, self.seed.wrapping_add(self.ticks)), false)
                }
            })
        };
        let planned = planned.map(|(result, answered)| {
            if answered {
                self.repeated_failures += 1;
            } else if repeat {
                self.last_failure = result.as_ref().err().map(|e| (inputs, e.clone()));
            }
            result
        });
        match planned {
            None => {}
            Some(Ok(path)) => {
                tracing::debug!(
                    "planned to {:?}: {:.1} m ({}, the swarm's G {:.2})",
                    best.as_slice(),
                    bestshot_core::shortest::path_length(&path),
                    if goal_moved { "a new goal" } else { "a blocked path" },
                    self.swarm.as_ref().map_or(0.0, |s| s.best().1)
                );
                self.replans += 1;
                self.path = path;
                self.path_progress = 0;
                self.goal = Some(best);
                self.plan_failures = 0;
            }
            Some(Err(PlanError::StartBlocked(_))) => {
                // Standing within the collision margin (of an obstacle seen
                // since, or of the target's keep-out): no planner starts
                // here, so step out first, to the nearest free point.
                self.replans += 1;
                self.path.clear();
                if let Some(out) = self.escape(position) {
                    tracing::debug!(
                        "the start {:?} is in collision: stepping out to {:?}",
                        position.as_slice(),
                        out.as_slice()
                    );
                    return Ok(Decision::Move(vec![*position, out]));
                }
                self.plan_failures += 1;
                return Ok(Decision::Move(vec![*position]));
            }
            Some(Err(e)) => {
                self.replans += 1;
                self.plan_failures += 1;
                tracing::debug!("planning to {:?} failed: {e}", best.as_slice());
                if self.plan_failures >= self.params.max_plan_failures {
                    // Give this viewpoint up and let the swarm look elsewhere.
                    if let StrategyState::Orbit { next, .. } = &mut self.strategy {
                        *next += 1;
                    }
                    self.rejected.push(best);
                    self.search_afresh();
                    self.plan_failures = 0;
                    if self.rejected.len() > 50 {
                        return Ok(Decision::Done("no reachable viewpoint left".into()));
                    }
                }
                return Ok(Decision::Move(vec![*position]));
            }
        }
        // Follow the path from the waypoint nearest to where we are, never
        // cutting a corner the map says is blocked.
        // Progress only moves forward: a path that passes near itself must
        // not send the robot back to an earlier waypoint (a loop).
        let nearest = (self.path_progress.min(self.path.len().saturating_sub(1))..self.path.len())
            .min_by(|&a, &b| (self.path[a] - position).norm().total_cmp(&(self.path[b] - position).norm()))
            .unwrap_or(0);
        self.path_progress = nearest;
        let next = {
            let keep_out = |p: &Vector<D>| self.near_target(p);
            let check = Collision::new(&self.map, self.params.collision, &keep_out, self.lo, self.hi);
            // On a path segment already (it was followed to here), keep to
            // it: the check of the sub-segment samples other points than the
            // check of the whole one, and a path that grazes the margin must
            // not turn the robot back and forth.
            let on_segment = nearest + 1 < self.path.len() && {
                let (a, b) = (self.path[nearest], self.path[nearest + 1]);
                let ab = b - a;
                let t = ((position - a).dot(&ab) / ab.norm_squared().max(1e-12)).clamp(0.0, 1.0);
                (a + ab * t - position).norm() < 1e-6 && check.segment_free(&a, &b)
            };
            if on_segment {
                Some(nearest + 1)
            } else {
                [nearest + 1, nearest]
                    .into_iter()
                    .filter(|&k| k < self.path.len())
                    .find(|&k| check.segment_free(position, &self.path[k]))
            }
        };
        let Some(next) = next else {
            // Off the path and blocked: plan afresh next tick.
            self.path.clear();
            return Ok(Decision::Move(vec![*position]));
        };
        let mut ahead = vec![*position];
        ahead.extend_from_slice(&self.path[next..]);
        Ok(Decision::Move(ahead))
    }

    /// The nearest point (rings of 8 to 32 directions, out to 4 margins)
    /// the planners may start from, if any.
    fn escape(&self, position: &Vector<D>) -> Option<Vector<D>> {
        let keep_out = |p: &Vector<D>| self.near_target(p);
        let check = Collision::new(&self.map, self.params.collision, &keep_out, self.lo, self.hi);
        let step = 0.5 * self.map.resolution();
        let rings = ((4.0 * self.params.collision.margin.max(step)) / step).ceil() as usize;
        (1..=rings).find_map(|k| {
            let r = k as f64 * step;
            let n = (8 * k).min(32);
            (0..n).find_map(|j| {
                let a = std::f64::consts::TAU * j as f64 / n as f64;
                let mut p = *position;
                p[0] += r * a.cos();
                p[1] += r * a.sin();
                check.free(&p).then_some(p)
            })
        })
    }

    /// Where the strategy wants to go next: `Ok((viewpoint, bestshot))`,
    /// or the decision already taken (`Err`: nothing is left, or a region
    /// was finished). The paper's method searches with the swarm (and fresh
    /// restarts before it gives up); the baselines take the next orbit
    /// waypoint or frontier view ([`baselines`]).
    #[allow(clippy::type_complexity)]
    fn next_viewpoint(
        &mut self,
        position: &Vector<D>,
        look: &Vector<D>,
        map_changed: bool,
    ) -> Result<Result<(AimVector, bool), Decision<D>>, CoreError> {
        Ok(Ok(match &self.strategy {
            StrategyState::Bestshot => {
                let min_score = self.min_score();
                let (mut best, mut best_g) = self.advance_swarm(position, look, map_changed, true)?;
                // A swarm converges on one basin; before concluding that
                // nothing is worth a photo, search again from fresh seeds,
                // on `G` alone (a far view's discount never ends the job).
                for restart in 1..=self.params.pso_restarts {
                    if best_g >= min_score {
                        break;
                    }
                    self.swarm = None;
                    self.restart_salt = restart as u64;
                    (best, best_g) = self.advance_swarm(position, look, map_changed, false)?;
                }
                self.restart_salt = 0;
                if best_g < min_score && self.focus.is_none() {
                    // On the whole target: the camera faced the centre of
                    // everything left, which a patch far from it may lie
                    // beside, not before. Work on the nearest such patch
                    // whose view may still be worth a photo, one at a time.
                    if let Some(tried) = self.remnant.take() {
                        self.remnants_tried.push(tried[0]);
                    }
                    if let Some(next) = self.next_remnant(position, min_score) {
                        tracing::debug!("working on a remnant of {} target points", next.len());
                        self.remnant = Some(next);
                        self.search_afresh();
                        return Ok(Err(Decision::Move(vec![*position])));
                    }
                }
                if best_g < min_score {
                    if let Some((id, _)) = self.focus.take() {
                        self.reweigh();
                        // The region is done: note it and go on with the
                        // whole target until the coordinator says otherwise.
                        if !self.finished.contains(&id) {
                            self.finished.push(id);
                        }
                        self.search_afresh();
                        return Ok(Err(Decision::Move(vec![*position])));
                    }
                    let remnants = self.believed_remnants();
                    if !remnants.is_empty() {
                        let listed: Vec<String> = remnants
                            .iter()
                            .map(|p| format!("{} around {:.1?}", p.len(), self.centre(p).as_slice()))
                            .collect();
                        tracing::info!("done; target points it believes uncovered: {}", listed.join(", "));
                    }
                    return Ok(Err(Decision::Done(format!(
                        "no reachable view scores G >= {min_score:.2} (best {best_g:.3} at {:.1?}); believes {:.1} % of the target covered",
                        aim::split::<D>(&best).0.as_slice(),
                        100.0 * self.believed_coverage()
                    ))));
                }
                (best, true)
            }
            StrategyState::Orbit { waypoints, next } => match waypoints.get(*next) {
                Some(w) => (aim::join(w, 0.0, 0.0), false),
                None => return Ok(Err(Decision::Done("orbit complete".into()))),
            },
            StrategyState::Frontier { .. }
                if self.goal.is_none() && self.believed_coverage() >= self.params.baseline_stop_coverage =>
            {
                return Ok(Err(Decision::Done(format!(
                    "believes {:.1} % of the target covered",
                    100.0 * self.believed_coverage()
                ))))
            }
            StrategyState::Frontier { .. } if self.goal.is_none() && self.frontier_progress.1 >= FRONTIER_PATIENCE => {
                return Ok(Err(Decision::Done(format!(
                    "its last {FRONTIER_PATIENCE} photos added nothing to its coverage belief ({:.1} % covered)",
                    100.0 * self.believed_coverage()
                ))))
            }
            StrategyState::Frontier { view_radius, centre, region } => match self.goal {
                Some(g) => (aim::join(&g, 0.0, 0.0), false),
                None => match self.frontier_goal(position, *view_radius, centre, *region) {
                    Some((g, dir)) => {
                        self.frontier_view = Some(dir);
                        (aim::join(&g, 0.0, 0.0), false)
                    }
                    None => return Ok(Err(Decision::Done("no frontier left to explore".into()))),
                },
            },
        }))
    }

    /// Advances the persistent swarm (a fresh one gets a full solve) and
    /// returns its global best: position and orientation offsets, and its
    /// `G`. A fresh swarm drawn with `discount` maximises `G` times
    /// `exp(-mission.travel_discount * travel)`, the straight-line travel
    /// from `position`; its best's `G` is returned undiscounted.
    fn advance_swarm(
        &mut self,
        position: &Vector<D>,
        look: &Vector<D>,
        map_changed: bool,
        discount: bool,
    ) -> Result<(AimVector, f64), CoreError> {
        let previous = self.swarm.take();
        let before = previous.as_ref().map_or((0, 0), |s| (s.evaluations(), s.score_calls()));
        if previous.is_none() {
            self.swarm_origin = (*position, if discount { self.params.travel_discount } else { 0.0 });
            if self.params.fleet_outside_reach > 0.0 {
                self.weigh_from = Some(*position);
                self.reweigh();
            }
        }
        let this = &*self;
        let aim = this.params.aim;
        let (origin, rate) = this.swarm_origin;
        let feasible = |v: &AimVector| this.particle_feasible(&aim::split::<D>(v).0);
        let raw = |v: &AimVector| {
            let (p, yaw, pitch) = aim::split::<D>(v);
            aim.look_point(&p, look, yaw, pitch).and_then(|at| this.scorer.score(&p, &at).ok()).map_or(0.0, |s| s.g)
        };
        let score = |v: &AimVector| {
            let g = raw(v);
            if rate > 0.0 {
                g * (-rate * (aim::split::<D>(v).0 - origin).norm()).exp()
            } else {
                g
            }
        };
        let mut swarm = match previous {
            Some(mut s) => {
                if map_changed {
                    // A score depends on the obstacles its rays can meet:
                    // within the camera's range plus an obstacle's radius,
                    // plus a cell for the shell culling, which looks at a
                    // cell's neighbours (`raycast::surface_cells`).
                    let camera = this.scorer.camera();
                    let res = this.map.resolution();
                    let reach = camera.range + camera.obstacle_radius + res * (1.0 + (D as f64).sqrt());
                    let touched = |v: &AimVector| {
                        let p = aim::split::<D>(v).0;
                        this.map_changes.iter().any(|c| (c - p).norm_squared() <= reach * reach)
                    };
                    if this.reweighed {
                        s.forget_scores();
                    } else if !this.obstacles_changed && *look == this.swarm_look {
                        // The rays meet what they met, from the same look:
                        // every score stands (feasibility is checked again).
                        s.rescore_where(&|_| false, &feasible, &score);
                    } else {
                        s.rescore_where(&touched, &feasible, &score);
                    }
                } else if *look != this.swarm_look || this.reweighed {
                    s.forget_scores();
                }
                s
            }
            None => {
                let (lo, hi) = this.search_box();
                let (lo, hi) = aim.search_box(&lo, &hi);
                // One particle looks at the look-at point (the paper's
                // camera) from a random position; the others turn too.
                let paper = Anchor { at: AimVector::zeros(), axes: std::array::from_fn(|a| a >= D), particles: 1 };
                let mut s = Swarm::anchored(
                    this.params.pso,
                    lo,
                    hi,
                    this.seed ^ this.ticks ^ this.restart_salt.wrapping_mul(0x9e37_79b9_7f4a_7c15),
                    Some(paper),
                    &feasible,
                    &score,
                )?;
                s.solve(&feasible, &score);
                s
            }
        };
        swarm.steps(this.params.pso_steps_per_tick, &feasible, &score);
        swarm.renew(this.params.pso_renew_per_tick, &feasible, &score);
        let (best, g) = swarm.best();
        let g = if rate > 0.0 { raw(&best) } else { g };
        self.swarm_work.0 += swarm.evaluations() - before.0;
        self.swarm_work.1 += swarm.score_calls() - before.1;
        self.swarm = Some(swarm);
        self.swarm_look = *look;
        self.reweighed = false;
        Ok((best, g))
    }

    /// The frontier explorer's next view ([`baselines::frontier_goal`]) from
    /// `position`: positions near the target or near a view given up on are
    /// not sampled.
    fn frontier_goal(
        &self,
        position: &Vector<D>,
        view_radius: f64,
        centre: &Vector<D>,
        region: f64,
    ) -> Option<(Vector<D>, Vector<D>)> {
        let search = baselines::FrontierSearch {
            lo: self.lo,
            hi: self.hi,
            view_radius,
            centre: *centre,
            region,
            fov: self.scorer.camera().fov,
        };
        let allowed = |p: &Vector<D>| !self.near_target(p) && !self.rejected.iter().any(|r| (r - p).norm() < 1.0);
        baselines::frontier_goal(
            &self.map,
            &search,
            position,
            self.seed ^ self.ticks.wrapping_mul(0x9e37_79b9),
            allowed,
        )
    }

    /// Takes back this agent's own history after a restart (its state
    /// file): `map` is its own sensor evidence as it last published it,
    /// `photos` its photos' coverage, which enter the belief as they did
    /// when they were taken. Returns how many photos entered.
    pub fn restore_own(
        &mut self,
        map: &bestshot_proto::MapDelta,
        photos: &[bestshot_proto::CoverageSamples],
    ) -> Result<usize, CoreError> {
        if !map.cells.is_empty() {
            if map.dimension as usize != D || (map.resolution - self.map.resolution()).abs() > 1e-9 {
                return Err(CoreError::invalid(
                    "state.map",
                    format!(
                        "a {}D map at {} m does not fit this {D}D mission's {} m map",
                        map.dimension,
                        map.resolution,
                        self.map.resolution()
                    ),
                ));
            }
            for c in &map.cells {
                let key: [i32; D] = std::array::from_fn(|a| c.key[a]);
                self.own_map.set_log_odds(&key, c.log_odds)?;
            }
            for (key, own) in self.own_map.changes_since(self.fused_at) {
                self.map.set_log_odds(&key, own + self.peers.sum(&key3(&key)))?;
            }
            self.fused_at = self.own_map.map_version();
        }
        let mut entered = 0;
        for p in photos {
            entered += usize::from(self.merge_peer_coverage(p)?);
        }
        Ok(entered)
    }

    /// Forgets the current path (the vehicle reported it could not follow
    /// it): the next decision plans afresh.
    pub fn drop_path(&mut self) {
        self.path.clear();
    }

    /// Records the photo taken at `position` looking at `look_at`: its
    /// samples enter the coverage belief. Returns them (for the fleet to
    /// share) with the score the view had.
    pub fn capture(&mut self, position: &Vector<D>, look_at: &Vector<D>) -> Result<(Score, Vec<Sample<D>>), CoreError> {
        let sparse = self.scorer.view(position, look_at)?;
        let score = sparse.score;
        // The sparse pattern's samples, plus the dense pattern's target hits
        // (its misses and obstacle hits would only add off-target nodes).
        let dense = self.scorer.dense_view(position, look_at, self.params.capture_ray_factor)?;
        let mut samples = sparse.samples;
        samples.extend(dense.samples.into_iter().filter(|s| s.y > 0.0));
        self.scorer.capture(&samples)?;
        if let StrategyState::Orbit { next, .. } = &mut self.strategy {
            *next += 1;
        }
        if let StrategyState::Frontier { .. } = self.strategy {
            self.frontier_view = None;
            let belief = self.believed_coverage();
            self.frontier_progress = if belief >= self.frontier_progress.0 + FRONTIER_PROGRESS {
                (belief, 0)
            } else {
                (self.frontier_progress.0, self.frontier_progress.1 + 1)
            };
        }
        // Coverage changed: a fresh swarm searches for the next view.
        self.search_afresh();
        self.remnants_tried.clear();
        Ok((score, samples))
    }
}

/// The entries whose keys are in exactly one of two lists sorted by key
/// (keys unique in each), in key order.
fn sorted_difference<'a, K: Ord + Copy, V: Copy>(
    a: &'a [(K, V)],
    b: &'a [(K, V)],
) -> impl Iterator<Item = (K, V)> + 'a {
    let (mut i, mut j) = (0, 0);
    std::iter::from_fn(move || loop {
        match (a.get(i), b.get(j)) {
            (Some(x), Some(y)) if x.0 == y.0 => {
                i += 1;
                j += 1;
            }
            (Some(x), Some(y)) if x.0 < y.0 => {
                i += 1;
                return Some(*x);
            }
            (_, Some(y)) => {
                j += 1;
                return Some(*y);
            }
            (Some(x), None) => {
                i += 1;
                return Some(*x);
            }
            (None, None) => return None,
        }
    })
}

#[cfg(test)]
mod tests {
    use super::sorted_difference;

    #[test]
    fn the_cells_that_changed_are_those_in_one_list_only() {
        let before = [(1, 'a'), (3, 'c'), (4, 'd'), (9, 'i')];
        let after = [(2, 'b'), (3, 'c'), (9, 'i'), (10, 'j')];
        let changed: Vec<(i32, char)> = sorted_difference(&before, &after).collect();
        assert_eq!(changed, [(1, 'a'), (2, 'b'), (4, 'd'), (10, 'j')]);
        assert_eq!(sorted_difference(&before, &before).count(), 0);
        assert_eq!(sorted_difference(&[], &after).count(), after.len());
    }
}
