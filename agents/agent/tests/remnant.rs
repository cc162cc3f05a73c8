//! A robot on the whole target whose camera, facing the centre of all
//! that is left, can see none of it well (the patches lie beside that
//! direction, not before it) works on the patches one at a time instead of
//! stopping.

mod common;

use bestshot_agent::planners::HybridAStarPlanner;
use bestshot_agent::planning::{Agent, Decision};
use bestshot_mission::MissionParams;
use nalgebra::Vector2;

/// Two 10 m x 1 m walls across y = 30, 60 m apart (x 15-25 and 75-85),
/// everything but their faces towards -y photographed by a peer.
fn agent() -> Agent<2> {
    let scorer = common::scorer(&[common::wall(15.0), common::wall(75.0)]);
    // The paper's threshold throughout (2 % of the 88 points): a grazing
    // view past a wall's end, facing the centre between the walls, scores
    // about 1.2, under it.
    let params = MissionParams { finish_min_score_fraction: 0.02, ..MissionParams::default() };
    let mut agent = Agent::new(
        params,
        scorer,
        Box::new(HybridAStarPlanner::default()),
        1.0,
        Vector2::zeros(),
        Vector2::new(100.0, 60.0),
        7,
    )
    .unwrap();
    assert_eq!(agent.scorer().target().len(), 88);
    common::peer_covers(&mut agent, |n| n.y > -0.5);
    agent
}

#[test]
fn the_belief_names_each_uncovered_face_as_one_patch() {
    let a = agent();
    let target = a.scorer().target();
    let patches = a.believed_remnants();
    assert_eq!(patches.len(), 2, "{patches:?}");
    for (patch, (from, to)) in patches.iter().zip([(15.0, 25.0), (75.0, 85.0)]) {
        assert!(patch.len() >= 15, "a patch of {} points", patch.len());
        for &j in patch {
            let p = target.points[j];
            assert!((from..=to).contains(&p.x) && p.y < 30.5, "{p:?} is not on the face {from}-{to} towards -y");
        }
    }
}

#[test]
fn a_robot_goes_on_to_a_patch_its_centre_facing_camera_cannot_see() {
    let mut a = agent();
    // Nearer the left wall: its patch is the first one worked on.
    let start = Vector2::new(45.0, 5.0);
    for tick in 0..5 {
        match a.decide(&start, std::f64::consts::FRAC_PI_2).unwrap() {
            Decision::Move(_) if !a.path().is_empty() => {
                let goal = *a.path().last().unwrap();
                assert!(goal.y < 30.0 && (5.0..35.0).contains(&goal.x), "tick {tick}: the goal {goal:?}");
                // The camera looks at the patch, and the view is worth a photo.
                let look = a.look_at();
                assert!((look - Vector2::new(20.0, 30.0)).norm() < 1.0, "looking at {look:?}");
                let g = a.scorer().score(&goal, &look).unwrap().g;
                assert!(g >= 0.02 * 88.0, "G {g} from {goal:?}");
                return;
            }
            Decision::Move(_) => {}
            other => panic!("tick {tick}: {other:?}"),
        }
    }
    panic!("no path to a view of a patch in 5 ticks");
}
