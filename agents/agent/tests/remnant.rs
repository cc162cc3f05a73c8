//! What is left at the end. A robot on the whole target whose camera,
//! facing the centre of all that is left, can see none of it well (the
//! patches lie beside that direction, not before it) works on the patches
//! one at a time instead of stopping; and a robot on a region photographs
//! its small remnants before it calls the region done.

mod common;

use bestshot_agent::planning::{Agent, Decision};
use bestshot_mission::MissionParams;
use nalgebra::Vector2;

/// Two 10 m x 1 m walls across y = 30, 60 m apart (x 15-25 and 75-85).
fn walls(params: MissionParams) -> Agent<2> {
    let agent = common::two_walls(params);
    assert_eq!(agent.scorer().target().len(), 88);
    agent
}

/// The walls with everything but their faces towards -y photographed.
fn agent() -> Agent<2> {
    // The paper's threshold throughout (2 % of the 88 points): a grazing
    // view past a wall's end, facing the centre between the walls, scores
    // about 1.2, under it.
    let mut agent = walls(MissionParams { finish_min_score_fraction: 0.02, ..MissionParams::default() });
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

/// Thresholds for a small target: 5 % of its points (4.4), and 0.5 %
/// (0.44) while it believes less than 99.9 % captured.
fn region_params() -> MissionParams {
    MissionParams { min_score_fraction: 0.05, finish_belief: 0.999, ..MissionParams::default() }
}

/// The same walls, the left one the agent's region, with only `left` of
/// its face towards -y (points from x = 20 on) uncovered.
fn focused_agent(left: usize) -> Agent<2> {
    let mut a = walls(region_params());
    let target = a.scorer().target().clone();
    let region: Vec<u32> = (0..target.len()).filter(|&j| target.points[j].x < 50.0).map(|j| j as u32).collect();
    a.set_focus(Some((1, region))).unwrap();
    let face: Vec<usize> = {
        let mut f: Vec<usize> = (0..target.len())
            .filter(|&j| target.normals[j].y < -0.5 && target.points[j].x < 50.0 && target.points[j].x >= 20.0)
            .collect();
        f.sort_by(|&i, &j| target.points[i].x.total_cmp(&target.points[j].x));
        f
    };
    let keep: Vec<usize> = face[..left].to_vec();
    common::peer_covers_points(&mut a, |j| !keep.contains(&j));
    a
}

#[test]
fn a_small_remnant_of_a_region_is_photographed_before_the_region_is_done() {
    // A few uncovered points of a region: a view of them is worth less
    // than the larger threshold, more than the smaller one that holds
    // while the belief is under `finish_belief`.
    let mut a = focused_agent(6);
    let params = region_params();
    let n = a.scorer().target().len() as f64;
    assert!(a.believed_coverage() < params.finish_belief, "belief {}", a.believed_coverage());
    let look = a.look_at();
    let g = a.scorer().score(&Vector2::new(21.0, 24.0), &look).unwrap().g;
    let (low, high) = (params.finish_min_score_fraction * n, params.min_score_fraction * n);
    assert!((low..high).contains(&g), "G {g} of a view of the remnant, thresholds {low} and {high}");
    match a.decide(&Vector2::new(21.0, 10.0), std::f64::consts::FRAC_PI_2).unwrap() {
        Decision::Move(_) => {}
        other => panic!("{other:?}"),
    }
    assert!(a.finished_regions().is_empty(), "the region was called done with its remnant left");
    let goal = *a.path().last().expect("a path to a view of the remnant");
    assert!(goal.y < 30.0 && (10.0..32.0).contains(&goal.x), "the goal {goal:?}");
}
