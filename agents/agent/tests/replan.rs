//! When a new obstacle appears on the robot's path, the agent replans and
//! its new path keeps clear of it.

mod common;

use bestshot_agent::planners::HybridAStarPlanner;
use bestshot_agent::planning::{Agent, Decision};
use bestshot_core::bayes::Beam;
use bestshot_core::occupancy::{CellState, OccupancyQuery};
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
