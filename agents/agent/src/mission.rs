//! One robot's mission loop (DESIGN.md, "One robot's loop"): sense, update
//! the map, optimize the viewpoint, plan, move, capture, update coverage,
//! repeat.
//!
//! The [`Agent`] knows the world only through what it is given: its pose and
//! depth frames (invariant 2). It owns its occupancy map, its scorer
//! (coverage belief) and its swarm, and decides each tick whether to move
//! along its path or take the photo. The caller (a simulator, or a robot's
//! runtime) moves the vehicle and feeds frames back.

use bestshot_core::bayes::{BayesMap, Beam, LogOddsParams};
use bestshot_core::gp::Sample;
use bestshot_core::math::Vector;
use bestshot_core::occupancy::{cell_key, cells_near, CellState, OccupancyQuery};
use bestshot_core::plan::{Collision, CollisionParams, PlanError};
use bestshot_core::pso::{PsoParams, Swarm};
use bestshot_core::scorer::{Score, Scorer};
use bestshot_core::CoreError;
use serde::Deserialize;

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
}

/// Mission parameters.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MissionParams {
    /// PSO parameters (20 particles by default, as in the paper).
    pub pso: PsoParams,
    /// PSO steps run each control tick (the swarm persists across ticks).
    pub pso_steps_per_tick: usize,
    /// Keep particles out of never-observed space.
    pub particles_avoid_unknown: bool,
    /// Collision checking for planning.
    pub collision: CollisionParams,
    /// Distance from the chosen viewpoint at which the photo is taken.
    pub arrive_tolerance: f64,
    /// Replan when the best viewpoint moves farther than this from the goal.
    pub replan_distance: f64,
    /// A view is worth a photo only if its `G` is at least this fraction of
    /// the number of target points (the gain is counted in target points).
    pub min_score_fraction: f64,
    /// Consecutive planning failures before the viewpoint is given up.
    pub max_plan_failures: usize,
    /// Occupancy map update parameters.
    pub map: LogOddsParams,
    /// After a photo, its coverage enters the belief through a ray pattern
    /// this many times denser per axis than the one candidates are scored
    /// with: the photo shows everything in its frame, not only the sparse
    /// rays' targets.
    pub capture_ray_factor: usize,
}

impl Default for MissionParams {
    fn default() -> Self {
        MissionParams {
            pso: PsoParams::default(),
            pso_steps_per_tick: 3,
            particles_avoid_unknown: false,
            collision: CollisionParams::default(),
            arrive_tolerance: 0.75,
            replan_distance: 1.5,
            min_score_fraction: 0.02,
            max_plan_failures: 3,
            map: LogOddsParams::default(),
            capture_ray_factor: 4,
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

/// One robot's planning state.
pub struct Agent<const D: usize> {
    params: MissionParams,
    map: BayesMap<D>,
    scorer: Scorer<D>,
    planner: Box<dyn PathPlanner<D>>,
    lo: Vector<D>,
    hi: Vector<D>,
    swarm: Option<Swarm<D>>,
    seen_map_version: u64,
    path: Vec<Vector<D>>,
    goal: Option<Vector<D>>,
    plan_failures: usize,
    /// Viewpoints given up on (unreachable), avoided by the swarm.
    rejected: Vec<Vector<D>>,
    seed: u64,
    ticks: u64,
    keep_out: std::collections::HashSet<[i64; D]>,
    keep_out_res: f64,
    replans: usize,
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
        params.pso.validate()?;
        let map = BayesMap::new(map_resolution, params.map)?;
        // Cells around the known target: the robot keeps out of them even
        // before its sensor has seen the walls.
        let res = map_resolution;
        let keep_out =
            cells_near(&scorer.target().points, res, params.collision.margin + 0.5 * res * (1.0 + (D as f64).sqrt()));
        Ok(Agent {
            params,
            map,
            scorer,
            planner,
            lo,
            hi,
            swarm: None,
            seen_map_version: u64::MAX,
            path: Vec::new(),
            goal: None,
            plan_failures: 0,
            rejected: Vec::new(),
            seed,
            ticks: 0,
            keep_out,
            keep_out_res: res,
            replans: 0,
        })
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

    /// How many times the agent planned a path.
    pub fn replans(&self) -> usize {
        self.replans
    }

    /// Where the sensor and camera should look.
    pub fn look_at(&self) -> Vector<D> {
        self.scorer.default_look_at()
    }

    /// The smallest `G` worth a photo.
    fn min_score(&self) -> f64 {
        self.params.min_score_fraction * self.scorer.target().len() as f64
    }

    fn near_target(&self, p: &Vector<D>) -> bool {
        self.keep_out.contains(&cell_key(p, self.keep_out_res))
    }

    /// Integrates a depth frame taken at `origin`.
    pub fn observe(&mut self, origin: &Vector<D>, beams: &[Beam<D>]) -> Result<(), CoreError> {
        self.map.insert_frame(origin, beams)?;
        Ok(())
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
            self.scorer.set_obstacles(&self.map);
        }
        let previous = self.swarm.take();
        let (swarm, best, best_g) = {
            let this = &*self;
            let feasible = |p: &Vector<D>| this.particle_feasible(p);
            let score = |p: &Vector<D>| this.scorer.score(p, &look).map(|s| s.g).unwrap_or(0.0);
            let mut swarm = match previous {
                Some(mut s) => {
                    if map_changed {
                        s.rescore(&feasible, &score);
                    }
                    s
                }
                None => {
                    let mut s =
                        Swarm::new(this.params.pso, this.lo, this.hi, this.seed ^ this.ticks, &feasible, &score)?;
                    // A fresh swarm (start, or after a photo) gets a full solve.
                    s.solve(&feasible, &score);
                    s
                }
            };
            for _ in 0..this.params.pso_steps_per_tick {
                swarm.step(&feasible, &score);
            }
            let (best, best_g) = swarm.best();
            (swarm, best, best_g)
        };
        self.swarm = Some(swarm);
        let min_score = self.min_score();
        if best_g < min_score {
            return Ok(Decision::Done(format!("no reachable view scores G >= {min_score:.2} (best {best_g:.3})")));
        }
        // Arrived: at the best viewpoint, or at the end of the path to a
        // goal the best has not moved away from.
        let at_path_end = self.goal.is_some_and(|g| (g - best).norm() <= self.params.replan_distance)
            && self.path.last().is_some_and(|end| (end - position).norm() <= self.params.arrive_tolerance);
        if at_path_end || (best - position).norm() <= self.params.arrive_tolerance {
            let predicted = self.scorer.score(position, &look)?;
            if predicted.g >= min_score {
                return Ok(Decision::Capture { look_at: look, predicted });
            }
            // Not worth a photo from here after all: look for another view.
            self.rejected.push(best);
            self.swarm = None;
            self.goal = None;
            self.path.clear();
            return Ok(Decision::Move(vec![*position]));
        }
        // Replan if the goal moved, or the path is now blocked.
        let goal_moved = self.goal.is_none_or(|g| (g - best).norm() > self.params.replan_distance);
        let planned = {
            let keep_out = |p: &Vector<D>| self.near_target(p);
            let check = Collision::new(&self.map, self.params.collision, &keep_out, self.lo, self.hi);
            let blocked = self.path.windows(2).any(|w| !check.segment_free(&w[0], &w[1]));
            (goal_moved || blocked || self.path.is_empty())
                .then(|| self.planner.plan(&check, position, heading, &best, self.seed.wrapping_add(self.ticks)))
        };
        match planned {
            None => {}
            Some(Ok(path)) => {
                self.replans += 1;
                self.path = path;
                self.goal = Some(best);
                self.plan_failures = 0;
            }
            Some(Err(e)) => {
                self.replans += 1;
                self.plan_failures += 1;
                tracing::debug!("planning to {:?} failed: {e}", best.as_slice());
                if self.plan_failures >= self.params.max_plan_failures {
                    // Give this viewpoint up and let the swarm look elsewhere.
                    self.rejected.push(best);
                    self.swarm = None;
                    self.goal = None;
                    self.path.clear();
                    self.plan_failures = 0;
                    if self.rejected.len() > 50 {
                        return Ok(Decision::Done("no reachable viewpoint left".into()));
                    }
                }
                return Ok(Decision::Move(vec![*position]));
            }
        }
        // Follow the path from the waypoint nearest to where we are.
        let nearest = (0..self.path.len())
            .min_by(|&a, &b| (self.path[a] - position).norm().total_cmp(&(self.path[b] - position).norm()))
            .unwrap_or(0);
        let mut ahead = vec![*position];
        ahead.extend_from_slice(&self.path[(nearest + 1).min(self.path.len())..]);
        if ahead.len() == 1 {
            if let Some(end) = self.path.last() {
                ahead.push(*end);
            }
        }
        Ok(Decision::Move(ahead))
    }

    /// Records the photo taken at `position` looking at `look_at`: its
    /// samples enter the coverage belief. Returns them (for the fleet to
    /// share) with the score the view had.
    pub fn capture(&mut self, position: &Vector<D>, look_at: &Vector<D>) -> Result<(Score, Vec<Sample<D>>), CoreError> {
        let score = self.scorer.score(position, look_at)?;
        let view = self.scorer.dense_view(position, look_at, self.params.capture_ray_factor)?;
        self.scorer.capture(&view.samples)?;
        // Coverage changed: a fresh swarm searches for the next view.
        self.swarm = None;
        self.goal = None;
        self.path.clear();
        Ok((score, view.samples))
    }
}
