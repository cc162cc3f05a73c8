//! `mission.travel_discount`: the swarm prefers the nearer of two equally
//! good views, and a far view still worth a photo is never given up for it.

mod common;

use bestshot_agent::planning::{Agent, Decision};
use bestshot_mission::MissionParams;
use nalgebra::Vector2;

/// A 10 m x 1 m wall across y = 30: its two long faces are equally good
/// to photograph, one from below (y < 30), one from above (y > 31).
fn agent(travel_discount: f64, seed: u64) -> Agent<2> {
    let params = MissionParams { travel_discount, ..MissionParams::default() };
    common::agent(common::wall_scorer(), params, Vector2::new(40.0, 60.0), seed)
}

/// Where the agent's first decision from `start` sends it.
fn goal(agent: &mut Agent<2>, start: &Vector2<f64>) -> Vector2<f64> {
    match agent.decide(start, std::f64::consts::FRAC_PI_2).unwrap() {
        Decision::Move(_) => *agent.path().last().expect("a path"),
        other => panic!("expected a move, got {other:?}"),
    }
}

#[test]
fn with_a_travel_discount_the_nearer_of_two_equal_faces_is_chosen_and_without_one_both_are() {
    let start = Vector2::new(20.0, 2.0);
    let (mut near, mut far) = (0, 0);
    for seed in 1..=8 {
        let g = goal(&mut agent(0.05, seed), &start);
        assert!(g.y < 30.0, "seed {seed}: with the discount the goal {g:?} is beyond the wall");
        let g = goal(&mut agent(0.0, seed), &start);
        if g.y < 30.0 {
            near += 1;
        } else {
            far += 1;
        }
    }
    // The paper's G alone does not know which face is nearer: over the
    // seeds its swarm goes to both (the discount is what chose above).
    assert!(near > 0 && far > 0, "without the discount: {near} goals below the wall, {far} above");
}

#[test]
fn a_far_view_worth_a_photo_is_not_given_up_for_the_discount() {
    let mut a = agent(0.5, 1);
    // The near face is photographed (by a peer): only the far face is left.
    common::peer_covers(&mut a, |n| n.y < -0.5);
    // At 0.5 per metre the far face's views are discounted to nothing
    // (e^-15 from 30 m away): only the undiscounted search finds them.
    let g = goal(&mut a, &Vector2::new(20.0, 2.0));
    assert!(g.y > 31.0, "the goal {g:?} is not beyond the wall");
}
