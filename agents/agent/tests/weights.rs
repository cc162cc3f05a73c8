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

/// With `mission.fleet_outside_reach`, the points outside the region near
/// where the robot starts its search count fully (a view across a corner
/// serves two regions); only the farther ones count for the weight.
#[test]
fn points_outside_the_region_within_reach_count_fully() {
    let make = |fleet_outside_weight, fleet_outside_reach| {
        let params = MissionParams { fleet_outside_weight, fleet_outside_reach, ..MissionParams::default() };
        let mut a = common::two_walls(params);
        let target = a.scorer().target().clone();
        // The region: the left wall's left half. Its right half is outside
        // the region, within 12 m of the robot; the right wall 55 m away.
        let region: Vec<u32> = (0..target.len()).filter(|&j| target.points[j].x < 20.0).map(|j| j as u32).collect();
        a.set_focus(Some((1, region))).unwrap();
        common::peer_covers(&mut a, |n| n.y > 0.5);
        // The search starts from where the robot stands.
        a.decide(&Vector2::new(20.0, 20.0), 0.0).unwrap();
        a
    };
    let (paper, near, everywhere) = (make(1.0, 0.0), make(0.0, 25.0), make(0.0, 0.0));
    let whole = g_before(&paper, 20.0);
    assert!(whole > 5.0, "G {whole}");
    assert_eq!(g_before(&near, 20.0), whole, "the wall's other half lies within reach");
    let own = g_before(&everywhere, 20.0);
    assert!(own < 0.7 * whole, "without a reach only the region counts: G {own} against {whole}");
    assert!(g_before(&paper, 80.0) > 5.0);
    assert_eq!(g_before(&near, 80.0), 0.0, "the far wall lies beyond reach");
}
