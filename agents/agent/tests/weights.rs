//! `mission.fleet_outside_weight`: in a fleet, a robot on a region weighs
//! what a view adds outside its region by it; alone, or on the whole
//! target, it scores with the paper's gain whatever the weight.

mod common;

use bestshot_agent::planning::Agent;
use bestshot_mission::MissionParams;
use nalgebra::Vector2;

/// Two 10 m x 1 m walls across y = 30, 60 m apart (x 15-25 and 75-85),
/// the left one the agent's region.
fn walls(fleet_outside_weight: f64) -> Agent<2> {
    let mut a = common::two_walls(MissionParams { fleet_outside_weight, ..MissionParams::default() });
    let target = a.scorer().target().clone();
    let left: Vec<u32> = (0..target.len()).filter(|&j| target.points[j].x < 50.0).map(|j| j as u32).collect();
    a.set_focus(Some((1, left))).unwrap();
    a
}

/// `G` of the view from 10 m before the wall at `x`, at its middle.
fn g_before(a: &Agent<2>, x: f64) -> f64 {
    a.scorer().score(&Vector2::new(x, 20.0), &Vector2::new(x, 30.0)).unwrap().g
}

#[test]
fn in_a_fleet_a_view_outside_the_region_counts_for_the_weight() {
    let mut paper = walls(1.0);
    let mut half = walls(0.5);
    // Alone (no peer heard yet): the paper's gain, whatever the weight.
    let (own, other) = (g_before(&paper, 20.0), g_before(&paper, 80.0));
    assert!(own > 5.0 && other > 5.0, "G {own} and {other}");
    assert_eq!(g_before(&half, 80.0), other);
    // A peer's photo (of the walls' back faces) makes it one of a fleet.
    for a in [&mut paper, &mut half] {
        common::peer_covers(a, |n| n.y > 0.5);
    }
    let (own, other) = (g_before(&paper, 20.0), g_before(&paper, 80.0));
    assert_eq!(g_before(&half, 20.0), own, "its own region counts in full");
    let weighed = g_before(&half, 80.0);
    assert!((weighed - 0.5 * other).abs() < 1e-9 * other, "G {weighed} outside the region, {other} unweighed");
    // On the whole target every point counts again.
    half.set_focus(None).unwrap();
    assert_eq!(g_before(&half, 80.0), other);
}
