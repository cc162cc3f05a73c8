//! When a new obstacle appears on the robot's path, the agent replans and
//! its new path keeps clear of it; a failed plan is not searched again
//! while nothing it depends on has changed.

mod common;

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use bestshot_agent::planners::HybridAStarPlanner;
use bestshot_agent::planning::{Agent, Decision, PathPlanner, StrategyState};
use bestshot_core::bayes::{BayesMap, Beam};
use bestshot_core::occupancy::{CellState, OccupancyQuery};
use bestshot_core::plan::{Collision, PlanError};
use bestshot_mission::MissionParams;
use nalgebra::Vector2;

#[test]
fn a_newly_seen_obstacle_on_the_path_triggers_a_replan_around_it() {
    // A 10 m wall facing -y at y = 30; the robot starts far below it.
    let scorer = common::wall_scorer();
    let lo = Vector2::new(0.0, 0.0);
    let hi = Vector2::new(40.0, 40.0);
    let mut agent =
        Agent::new(MissionParams::default(), scorer, Box::new(HybridAStarPlanner::default()), 1.0, lo, hi, 3).unwrap();
    let start = Vector2::new(20.0, 2.0);
    let Decision::Move(path) = agent.decide(&start, std::f64::consts::FRAC_PI_2).unwrap() else {
        panic!("expected a move")
    };
    assert!(path.len() > 5, "a path towards the wall: {path:?}");
    let replans = agent.replans();
    // The sensor now sees a wall of obstacle cells across the middle of the path.
    let mid = path[path.len() / 2];
    let beams: Vec<Beam<2>> =
        (-8..=8).map(|k| Beam { end: Vector2::new(mid.x + k as f64 * 0.5, mid.y), hit: true }).collect();
    agent.observe(&start, &beams).unwrap();
    let blocked: Vec<Vector2<f64>> = (-8..=8).map(|k| Vector2::new(mid.x + k as f64 * 0.5, mid.y)).collect();
    assert!(blocked.iter().all(|b| agent.map().state(b) == CellState::Occupied));
    let Decision::Move(new_path) = agent.decide(&start, std::f64::consts::FRAC_PI_2).unwrap() else {
        panic!("expected a move")
    };
    assert!(agent.replans() > replans, "the agent did not replan");
    // No waypoint of the new path comes within the safety margin of the new obstacle.
    for p in agent.path() {
        for b in &blocked {
            assert!((p - b).norm() > 0.5, "waypoint {p:?} touches the obstacle at {b:?}");
        }
    }
    assert!(new_path.len() > 1);
}

/// The hybrid A* planner, counting its searches.
struct Counting(HybridAStarPlanner, Arc<AtomicUsize>);

impl PathPlanner<2> for Counting {
    fn plan(
        &self,
        check: &Collision<'_, 2, BayesMap<2>>,
        start: &Vector2<f64>,
        heading: f64,
        goal: &Vector2<f64>,
        seed: u64,
    ) -> Result<Vec<Vector2<f64>>, PlanError> {
        self.1.fetch_add(1, Ordering::Relaxed);
        self.0.plan(check, start, heading, goal, seed)
    }

    fn repeatable(&self) -> bool {
        self.0.repeatable()
    }
}

#[test]
fn a_failed_plan_is_searched_again_only_when_its_goal_or_the_obstacles_change() {
    let searches = Arc::new(AtomicUsize::new(0));
    let planner = Counting(HybridAStarPlanner::default(), searches.clone());
    let (lo, hi) = (Vector2::new(0.0, 0.0), Vector2::new(40.0, 40.0));
    let params = MissionParams::default();
    let give_up = params.max_plan_failures;
    assert!(give_up >= 2, "the test needs a goal tried more than once");
    let mut agent = Agent::new(params, common::wall_scorer(), Box::new(planner), 1.0, lo, hi, 3)
        .unwrap()
        .with_strategy(StrategyState::orbit(vec![Vector2::new(20.0, 20.0), Vector2::new(10.0, 20.0)]));
    // The robot stands in a ring of obstacles 3 m around it: no goal is
    // reachable.
    let start = Vector2::new(20.0, 8.0);
    let ring: Vec<Beam<2>> = (0..120)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / 120.0;
            Beam { end: start + Vector2::new(a.cos(), a.sin()) * 3.0, hit: true }
        })
        .collect();
    agent.observe(&start, &ring).unwrap();
    let heading = std::f64::consts::FRAC_PI_2;
    let stays = |d: Decision<2>| matches!(d, Decision::Move(p) if p == vec![start]);
    // The first waypoint: searched once, then answered by that failure
    // until the agent gives it up.
    for tick in 0..give_up {
        assert!(stays(agent.decide(&start, heading).unwrap()), "tick {tick}: the robot must stay");
        assert_eq!(searches.load(Ordering::Relaxed), 1, "tick {tick}");
        assert_eq!(agent.repeated_failures(), tick);
    }
    // The next waypoint is a new goal: searched.
    assert!(stays(agent.decide(&start, heading).unwrap()));
    assert_eq!(searches.load(Ordering::Relaxed), 2);
    // An obstacle seen far away (by a beam clear of the ring): the same
    // goal is searched again.
    let far = Vector2::new(35.0, 35.0);
    agent.observe(&far, &[Beam { end: Vector2::new(35.0, 31.0), hit: true }]).unwrap();
    assert!(stays(agent.decide(&start, heading).unwrap()));
    assert_eq!(searches.load(Ordering::Relaxed), 3);
    assert_eq!(agent.repeated_failures(), give_up - 1);
}
