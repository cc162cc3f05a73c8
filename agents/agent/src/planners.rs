//! The planners of the paper, behind the agent's [`PathPlanner`] trait:
//! hybrid A* for 2D ground vehicles, RRT* for 3D flyers.

use bestshot_core::bayes::BayesMap;
use bestshot_core::math::Vector;
use bestshot_core::plan::{hybrid_astar, rrt_star, Collision, HybridAStarParams, PlanError, RrtStarParams};

use crate::planning::PathPlanner;

/// Hybrid A* (2D, heading-constrained).
#[derive(Debug, Clone, Default)]
pub struct HybridAStarPlanner(pub HybridAStarParams);

impl PathPlanner<2> for HybridAStarPlanner {
    fn plan(
        &self,
        check: &Collision<'_, 2, BayesMap<2>>,
        start: &Vector<2>,
        heading: f64,
        goal: &Vector<2>,
        _seed: u64,
    ) -> Result<Vec<Vector<2>>, PlanError> {
        let poses = hybrid_astar(check, &self.0, (*start, heading), *goal)?;
        Ok(poses.into_iter().map(|p| p.0).collect())
    }

    fn repeatable(&self) -> bool {
        true
    }
}

/// RRT* (3D, holonomic).
#[derive(Debug, Clone, Default)]
pub struct RrtStarPlanner(pub RrtStarParams);

impl PathPlanner<3> for RrtStarPlanner {
    fn plan(
        &self,
        check: &Collision<'_, 3, BayesMap<3>>,
        start: &Vector<3>,
        _heading: f64,
        goal: &Vector<3>,
        seed: u64,
    ) -> Result<Vec<Vector<3>>, PlanError> {
        rrt_star(check, &self.0, *start, *goal, seed)
    }
}
