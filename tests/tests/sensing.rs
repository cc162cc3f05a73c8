//! The simulated depth sensor sees the true obstacles, and the occupancy map
//! built from its frames marks them, and only them, occupied.

use std::path::Path;

use bestshot_core::bayes::{BayesMap, LogOddsParams};
use bestshot_core::math::Vector;
use bestshot_core::occupancy::{CellState, OccupancyQuery};
use bestshot_core::rng::Rng;
use bestshot_core::scorer::Method;
use bestshot_sim::sensor::DepthSensor;
use bestshot_sim::{AnyWorld, World};

fn near_truth<const D: usize>(world: &World<D>, p: &Vector<D>, res: f64) -> bool {
    // Within one map cell of a true occupied cell or of a target point.
    let mut near = false;
    for o in world.truth.occupied_centers() {
        if (o - p).norm() <= 1.5 * res * (D as f64).sqrt() {
            near = true;
        }
    }
    near || world.mission.target.points.iter().any(|t| (t - p).norm() <= 1.5 * res * (D as f64).sqrt())
}

#[test]
fn frames_build_a_map_of_what_is_really_there() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios");
    let AnyWorld::D2(w) = AnyWorld::load(&dir.join("paper-2d.toml")).unwrap() else { panic!() };
    let sensor = DepthSensor::<2>::new(&[90.0], 25.0, &[181], 0.0).unwrap();
    let mut map = BayesMap::<2>::new(w.truth.resolution(), LogOddsParams::default()).unwrap();
    let mut rng = Rng::new(1);
    // Walk around the building, looking at it.
    let centre = w.mission.target.centroid();
    for k in 0..24 {
        let a = k as f64 / 24.0 * std::f64::consts::TAU;
        let p = centre + Vector::<2>::new(a.cos(), a.sin()) * 24.0;
        let beams = sensor.frame(&w, &p, &(centre - p), &mut rng);
        assert_eq!(beams.len(), 181);
        map.insert_frame(&p, &beams).unwrap();
    }
    let occupied = map.occupied_centers();
    assert!(occupied.len() > 50, "{} occupied cells", occupied.len());
    let res = map.resolution();
    for c in &occupied {
        assert!(near_truth(&w, c, res), "occupied cell {c:?} far from any true surface");
    }
    // The silo before the east side and the wall before the south side were seen.
    for (name, probe) in [("silo", Vector::<2>::new(71.0, 52.0)), ("wall", Vector::<2>::new(48.0, 33.5))] {
        let seen = occupied.iter().any(|c| (c - probe).norm() < 2.0);
        assert!(seen, "the {name} was not mapped");
    }
    // Free space in front of the west face is known free, far corners unknown.
    assert_eq!(map.state(&Vector::<2>::new(30.0, 50.0)), CellState::Free);
    assert_eq!(map.state(&Vector::<2>::new(1.0, 1.0)), CellState::Unknown);

    // The scorer sees the mapped obstacles as the true ones: the view
    // through the south wall loses gain against both alike.
    let mut on_map = w.scorer(Method::Fast).unwrap();
    let mut on_truth = w.scorer(Method::Fast).unwrap();
    on_map.set_obstacles(&map);
    on_truth.set_obstacles(&w.truth);
    let look = on_map.default_look_at();
    let behind_wall = Vector::<2>::new(48.0, 25.0);
    let (a, b) = (on_map.score(&behind_wall, &look).unwrap(), on_truth.score(&behind_wall, &look).unwrap());
    assert!((a.gain - b.gain).abs() < 0.25 * b.gain.max(1.0), "map {a:?} vs truth {b:?}");
}

#[test]
fn noisy_3d_frames_hit_the_obstacle_and_the_ground() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios");
    let AnyWorld::D3(w) = AnyWorld::load(&dir.join("paper-3d.toml")).unwrap() else { panic!() };
    let sensor = DepthSensor::<3>::new(&[90.0, 60.0], 25.0, &[48, 32], 0.02).unwrap();
    let mut map = BayesMap::<3>::new(0.5, LogOddsParams::default()).unwrap();
    let mut rng = Rng::new(2);
    let p = Vector::<3>::new(13.0, 5.0, 3.0);
    let beams = sensor.frame(&w, &p, &Vector::<3>::new(0.0, 1.0, 0.0), &mut rng);
    assert!(beams.iter().filter(|b| b.hit).count() > 500);
    map.insert_frame(&p, &beams).unwrap();
    // The obstacle box [11,15] x [14,15] x [0,6] faces the sensor at y = 14.
    assert_eq!(map.state(&Vector::<3>::new(13.0, 14.2, 3.0)), CellState::Occupied);
    assert_eq!(map.state(&Vector::<3>::new(13.0, 10.0, 3.0)), CellState::Free);
    assert!(DepthSensor::<3>::new(&[0.0, 60.0], 25.0, &[48, 32], 0.0)
        .unwrap_err()
        .to_string()
        .contains("sensor.fov_deg[0]"));
}

#[test]
fn photos_show_the_target_when_the_camera_faces_it() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios");
    for name in ["paper-2d.toml", "paper-3d.toml"] {
        let world = AnyWorld::load(&dir.join(name)).unwrap();
        let (facing, away) = match &world {
            AnyWorld::D2(w) => {
                let c = w.mission.target.centroid();
                let p = c + Vector::<2>::new(-30.0, 0.0);
                let f = bestshot_sim::photo::render(w, &p, &c, &[90.0], 160, 90);
                let a = bestshot_sim::photo::render(w, &p, &(p * 2.0 - c), &[90.0], 160, 90);
                (f, a)
            }
            AnyWorld::D3(w) => {
                let c = w.mission.target.centroid();
                let p = c + Vector::<3>::new(0.0, 9.0, 0.0);
                let f = bestshot_sim::photo::render(w, &p, &c, &[90.0, 70.0], 160, 120);
                let a = bestshot_sim::photo::render(w, &p, &(p * 2.0 - c), &[90.0, 70.0], 160, 120);
                (f, a)
            }
        };
        assert_eq!(facing.rgb.len(), 3 * facing.width * facing.height);
        let share = facing.target_pixels as f64 / (facing.width * facing.height) as f64;
        assert!(share > 0.15, "{name}: the target fills only {share} of the photo");
        assert_eq!(away.target_pixels, 0, "{name}: target seen while looking away");
        // The centre pixel of the facing photo is the target's brick red.
        let i = 3 * (facing.height / 2 * facing.width + facing.width / 2);
        let (r, g) = (facing.rgb[i], facing.rgb[i + 1]);
        assert!(r > g + 60, "{name}: centre pixel {:?}", &facing.rgb[i..i + 3]);
    }
}
