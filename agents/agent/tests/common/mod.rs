//! What the agent's integration tests share.

use bestshot_agent::planners::HybridAStarPlanner;
use bestshot_agent::planning::Agent;
use bestshot_core::camera::CameraParams;
use bestshot_core::gp::GpParams;
use bestshot_core::metric::MetricParams;
use bestshot_core::scorer::{Method, Scorer};
use bestshot_core::target::Target;
use bestshot_mission::MissionParams;
use bestshot_proto::keys::Name;
use bestshot_proto::{CoverageSample, CoverageSamples};
use nalgebra::Vector2;

/// The outline of a 10 m x 1 m wall across y = 30, from x to x + 10.
pub fn wall(x: f64) -> Vec<Vector2<f64>> {
    vec![Vector2::new(x, 30.0), Vector2::new(x + 10.0, 30.0), Vector2::new(x + 10.0, 31.0), Vector2::new(x, 31.0)]
}

/// An agent with hybrid A* and a 1 m map over the box from the origin to
/// `hi`.
#[allow(dead_code)] // not every test binary uses it
pub fn agent(scorer: Scorer<2>, params: MissionParams, hi: Vector2<f64>, seed: u64) -> Agent<2> {
    Agent::new(params, scorer, Box::new(HybridAStarPlanner::default()), 1.0, Vector2::zeros(), hi, seed).unwrap()
}

/// An agent (over 100 m x 60 m, seed 7) before two 10 m x 1 m walls
/// across y = 30, 60 m apart (x 15-25 and 75-85), nothing photographed.
#[allow(dead_code)] // not every test binary uses it
pub fn two_walls(params: MissionParams) -> Agent<2> {
    agent(scorer(&[wall(15.0), wall(75.0)]), params, Vector2::new(100.0, 60.0), 7)
}

/// The scorer of a 10 m x 1 m wall across y = 30 (x from 15 to 25), seen
/// by a 90-degree camera of 25 m range and 64 rays.
#[allow(dead_code)] // not every test binary uses it
pub fn wall_scorer() -> Scorer<2> {
    scorer(&[wall(15.0)])
}

/// The scorer of target outlines at 0.5 m, seen by a 90-degree camera of
/// 25 m range and 64 rays.
pub fn scorer(outlines: &[Vec<Vector2<f64>>]) -> Scorer<2> {
    let target = Target::from_polygons(outlines, 0.5).unwrap();
    let camera = CameraParams {
        fov_deg: vec![90.0],
        range: 25.0,
        rays: vec![64],
        capture_radius: 0.4,
        obstacle_radius: Some(0.75),
    };
    Scorer::new(target, &camera, MetricParams::default(), GpParams::default(), Method::Fast).unwrap()
}

/// A peer's photo of every target point whose outward normal `covered`
/// accepts, merged into `agent`'s coverage belief.
#[allow(dead_code)] // not every test binary uses it
pub fn peer_covers(agent: &mut Agent<2>, covered: impl Fn(&Vector2<f64>) -> bool) {
    let normals = agent.scorer().target().normals.clone();
    peer_covers_points(agent, |j| covered(&normals[j]));
}

/// A peer's photo of every target point (by index) `covered` accepts,
/// merged into `agent`'s coverage belief.
#[allow(dead_code)] // not every test binary uses it
pub fn peer_covers_points(agent: &mut Agent<2>, covered: impl Fn(usize) -> bool) {
    let target = agent.scorer().target().clone();
    let samples = target
        .points
        .iter()
        .enumerate()
        .filter(|(i, _)| covered(*i))
        .map(|(i, p)| CoverageSample { point: [p.x, p.y, 0.0], value: 1.0, site: Some(i as u32) })
        .collect();
    let photo = CoverageSamples { source: Name::new("agent", "peer").unwrap(), photo: 0, dimension: 2, samples };
    assert!(agent.merge_peer_coverage(&photo).unwrap());
}
