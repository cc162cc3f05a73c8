//! Which strategy chooses the photos, and the agent built for a mission.
//!
//! One name from the command line (`--strategy`) through the types to the
//! report (`"strategy"`): [`Strategy::Bestshot`] is the paper's method,
//! [`Strategy::Orbit`] and [`Strategy::Frontier`] are its baselines. The
//! path planner (hybrid A*, RRT*) is another thing: [`crate::planners`].

use bestshot_core::baselines;
use bestshot_core::scorer::Method;
use bestshot_mission::{Mission, SpecError};

use crate::planners::{HybridAStarPlanner, RrtStarPlanner};
use crate::planning::{Agent, PathPlanner, StrategyState};

/// How an agent chooses where to take photos.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Strategy {
    /// The paper's method: PSO over `G`, photos only at the best viewpoints.
    #[default]
    Bestshot,
    /// Baseline: a predetermined orbit around the target, a photo at each
    /// of 12 waypoints.
    Orbit,
    /// Baseline: sampling-based frontier next-best-view exploration, a
    /// photo at every step.
    Frontier,
}

impl Strategy {
    /// Every strategy.
    pub const ALL: [Strategy; 3] = [Strategy::Bestshot, Strategy::Orbit, Strategy::Frontier];

    /// Its name in reports and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Strategy::Bestshot => "bestshot",
            Strategy::Orbit => "orbit",
            Strategy::Frontier => "frontier",
        }
    }
}

impl std::fmt::Display for Strategy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Strategy {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Strategy::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| format!("{s:?} is not one of \"bestshot\", \"orbit\", \"frontier\""))
    }
}

/// The orbit baseline's state for `mission` ([`baselines::orbit_around`]).
fn orbit_for<const D: usize>(mission: &Mission<D>) -> StrategyState<D> {
    let spec = &mission.spec;
    StrategyState::orbit(baselines::orbit_around(
        &mission.target,
        spec.metric.beta,
        spec.camera.fov_deg[0].to_radians(),
    ))
}

/// The agent for `mission`: its `[mission]` parameters, the fast scorer,
/// the mission box (in 3D from 0.5 m to 30 m above the ground), `planner`,
/// and the state of `strategy`. The frontier explorer's view radius is the
/// camera's range, at most 15 m.
pub fn build_agent_with<const D: usize>(
    mission: &Mission<D>,
    planner: Box<dyn PathPlanner<D>>,
    strategy: Strategy,
    seed: u64,
) -> Result<Agent<D>, SpecError> {
    let scorer = mission.scorer(Method::Fast)?;
    let (mut lo, mut hi) = (mission.lo, mission.hi);
    if D == 3 {
        lo[2] = mission.lo[2] + 0.5;
        hi[2] = mission.hi[2].min(mission.lo[2] + 30.0);
    }
    let state = match strategy {
        Strategy::Bestshot => StrategyState::Bestshot,
        Strategy::Frontier => {
            let region = match orbit_for(mission) {
                StrategyState::Orbit { waypoints, .. } => (waypoints[0] - mission.target.centroid()).norm() * 1.5,
                _ => unreachable!("orbit_for builds an orbit"),
            };
            StrategyState::Frontier {
                view_radius: mission.spec.camera.range.min(15.0),
                centre: mission.target.centroid(),
                region,
            }
        }
        Strategy::Orbit => orbit_for(mission),
    };
    let spec = &mission.spec;
    Agent::new(spec.mission.clone(), scorer, planner, spec.world.map_resolution, lo, hi, seed)
        .map_err(|e| SpecError::from_core(&mission.path, e))
        .map(|a| a.with_strategy(state))
}

/// An agent of either dimension with the mission's own path planner.
pub trait BuildAgent<const D: usize> {
    /// [`build_agent_with`] and the `[planner]` of the mission (hybrid A*
    /// in 2D, RRT* in 3D).
    fn build_agent(&self, strategy: Strategy, seed: u64) -> Result<Agent<D>, SpecError>;
}

impl BuildAgent<2> for Mission<2> {
    fn build_agent(&self, strategy: Strategy, seed: u64) -> Result<Agent<2>, SpecError> {
        build_agent_with(self, Box::new(HybridAStarPlanner(self.hybrid_astar()?)), strategy, seed)
    }
}

impl BuildAgent<3> for Mission<3> {
    fn build_agent(&self, strategy: Strategy, seed: u64) -> Result<Agent<3>, SpecError> {
        build_agent_with(self, Box::new(RrtStarPlanner(self.rrt_star()?)), strategy, seed)
    }
}
